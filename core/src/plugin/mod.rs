//! Dynamic plugins: one shared library per plugin, speaking the small versioned C ABI of
//! [`abi`]. [`host`] loads libraries and wraps their components as [`crate::components`]
//! traits; [`sdk`] and [`crate::export_plugin!`] build a plugin from native implementations.
//!
//! Rules the boundary keeps (each learnt the hard way, see docs/decisions.md):
//! - only `#[repr(C)]` data, function pointers and f32 buffers cross it; never `Box<dyn _>`;
//! - the ABI version is checked before anything else;
//! - every panic is caught inside the plugin and returned as an error status with its message;
//! - libraries are never unloaded (objects and plugin-side threads may outlive a handle).

pub mod abi;
pub mod host;
pub mod sdk;

pub use host::{
    device_copy_bytes, find_libraries, load, plugin_path, LoadedPlugin, PluginAuxLoss, PluginHead,
    PluginLoadReport, PLUGIN_PATH_ENV,
};
