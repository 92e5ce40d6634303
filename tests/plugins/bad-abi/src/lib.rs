//! A plugin from a future snerl: its ABI version is 999. The host must refuse it before
//! touching anything else (its function table is deliberately unusable).

#[no_mangle]
pub extern "C" fn snerl_plugin_abi_version() -> u32 {
    999
}

#[no_mangle]
pub extern "C" fn snerl_plugin_vtable() -> *const u8 {
    std::ptr::null()
}
