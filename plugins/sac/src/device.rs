//! The device an agent computes on, from its config's `"device"` entry: `"cpu"` (default)
//! or `"wgpu"` (`snerl_core::Device::by_name`; docs/backends.md). A creation option, not a
//! setting of the algorithm: it is not part of the agent's config, so a checkpoint loads on
//! either device. The plugin opens its own wgpu device (tensors cross the plugin boundary in
//! host memory).

use snerl_core::{Device, Error, Result};

/// Removes `"device"` from `config` (a JSON object) and opens that device.
pub fn take(config: &mut serde_json::Value, source: &str) -> Result<Device> {
    let entry = config.as_object_mut().and_then(|o| o.remove("device"));
    let name = match entry {
        None | Some(serde_json::Value::Null) => return Ok(Device::Cpu),
        Some(serde_json::Value::String(name)) => name,
        Some(other) => other.to_string(),
    };
    Device::by_name(&name).map_err(|e| Error::invalid(source, "device", e.to_string()))
}
