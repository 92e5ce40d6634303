//! Devices by name, as the Python API and the command line give them: `"cpu"` or `"wgpu"`
//! (the GPU wgpu picks, or lavapipe on a machine without one; `WGPU_ADAPTER_NAME` chooses).

use std::sync::OnceLock;

use pyo3::prelude::*;
use snerl_core::backend::wgpu::WgpuDevice;
use snerl_core::Device;

use crate::errors::InputError;

/// The names [`parse`] accepts.
pub const DEVICES: &str = "cpu, wgpu";

/// The device called `name`. One wgpu device per process, opened on first use: tensors of
/// separately opened devices cannot be mixed.
pub fn parse(name: &str) -> PyResult<Device> {
    static WGPU: OnceLock<Result<WgpuDevice, String>> = OnceLock::new();
    match name {
        "cpu" => Ok(Device::Cpu),
        "wgpu" => WGPU
            .get_or_init(|| WgpuDevice::new().map_err(|e| e.to_string()))
            .clone()
            .map(Device::Wgpu)
            .map_err(|e| InputError::new_err(format!("device \"wgpu\": {e}"))),
        other => Err(InputError::new_err(format!(
            "device {other:?}: expected one of {DEVICES}"
        ))),
    }
}

/// The name of `device` as [`parse`] takes it.
pub fn name(device: &Device) -> &'static str {
    match device {
        Device::Cpu => "cpu",
        Device::Wgpu(_) => "wgpu",
    }
}

/// What `device` ("cpu" or "wgpu") is: `{"device", "adapter", "software"}` (`software`: a
/// CPU implementation such as lavapipe, whose timings measure correctness, not speed).
#[pyfunction]
fn device_info(device: &str) -> PyResult<std::collections::BTreeMap<String, String>> {
    let d = parse(device)?;
    let (adapter, software) = match &d {
        Device::Cpu => ("host CPU".to_string(), false),
        Device::Wgpu(w) => (w.adapter_name(), w.is_software()),
    };
    Ok([
        ("device".to_string(), name(&d).to_string()),
        ("adapter".to_string(), adapter),
        ("software".to_string(), software.to_string()),
    ]
    .into())
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(device_info, m)?)
}
