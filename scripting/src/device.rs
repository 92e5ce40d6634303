//! Devices by name, as the Python API and the command line give them: `"cpu"` or `"wgpu"`
//! (`snerl_core::Device::by_name`).

use pyo3::prelude::*;
use snerl_core::Device;

use crate::errors::InputError;

/// The device called `name`, or an `InputError` saying which names there are.
pub fn parse(name: &str) -> PyResult<Device> {
    Device::by_name(name).map_err(|e| InputError::new_err(format!("device {name:?}: {e}")))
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
        ("device".to_string(), d.name().to_string()),
        ("adapter".to_string(), adapter),
        ("software".to_string(), software.to_string()),
    ]
    .into())
}

/// Bytes the plugin ops of this process have copied between the host and a GPU so far
/// (their C ABI passes host memory); 0 on CPU runs.
#[pyfunction]
fn plugin_copy_bytes() -> u64 {
    snerl_core::plugin::device_copy_bytes()
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(device_info, m)?)?;
    m.add_function(wrap_pyfunction!(plugin_copy_bytes, m)?)
}
