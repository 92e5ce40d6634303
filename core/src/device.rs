//! Where a tensor's data lives. The device is part of every tensor's value, so a backend adds
//! kernels behind the same op API: an op dispatches on its operands' storage.

use std::fmt;

/// A compute device.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum Device {
    /// Host memory; kernels use faer (GEMM) and rayon (elementwise, reductions).
    #[default]
    Cpu,
    /// A wgpu adapter (Vulkan; lavapipe on machines without a GPU).
    #[cfg(feature = "wgpu")]
    Wgpu(crate::backend::wgpu::WgpuDevice),
}

/// The names [`Device::by_name`] takes.
pub const DEVICE_NAMES: &str = "cpu, wgpu";

impl Device {
    /// The device called `name`: `"cpu"`, or `"wgpu"` (the adapter wgpu picks: a GPU, or
    /// lavapipe on a machine without one; `WGPU_ADAPTER_NAME` chooses). The wgpu device is
    /// opened once per process (per copy of this library: a plugin has its own), since tensors
    /// of separately opened devices cannot be mixed.
    pub fn by_name(name: &str) -> crate::Result<Device> {
        match name {
            "cpu" => Ok(Device::Cpu),
            "wgpu" => Self::shared_wgpu(),
            other => Err(crate::Error::invalid(
                "<device>",
                "device",
                format!("{other:?}, expected one of {DEVICE_NAMES}"),
            )),
        }
    }

    #[cfg(feature = "wgpu")]
    fn shared_wgpu() -> crate::Result<Device> {
        use crate::backend::wgpu::WgpuDevice;
        static WGPU: std::sync::OnceLock<Result<WgpuDevice, String>> = std::sync::OnceLock::new();
        WGPU.get_or_init(|| WgpuDevice::new().map_err(|e| e.to_string()))
            .clone()
            .map(Device::Wgpu)
            .map_err(crate::Error::Unsupported)
    }

    #[cfg(not(feature = "wgpu"))]
    fn shared_wgpu() -> crate::Result<Device> {
        Err(crate::Error::Unsupported(
            "device \"wgpu\": this build has no wgpu backend (cargo feature `wgpu`)".into(),
        ))
    }

    /// The name [`Device::by_name`] takes for this device.
    pub fn name(&self) -> &'static str {
        match self {
            Device::Cpu => "cpu",
            #[cfg(feature = "wgpu")]
            Device::Wgpu(_) => "wgpu",
        }
    }

    /// Waits for the work submitted to the device (on the CPU an op's work is done when it
    /// returns).
    pub fn synchronize(&self) {
        match self {
            Device::Cpu => {}
            #[cfg(feature = "wgpu")]
            Device::Wgpu(d) => d.wait(),
        }
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Device::Cpu => write!(f, "cpu"),
            #[cfg(feature = "wgpu")]
            Device::Wgpu(d) => write!(f, "wgpu:{}", d.adapter_name()),
        }
    }
}
