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

impl Device {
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
