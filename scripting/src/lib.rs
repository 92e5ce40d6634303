//! The `snerl._snerl` extension module: the Rust engine as seen from Python.
//! Each submodule registers its own classes and functions.

use pyo3::prelude::*;

mod data;

/// Version of the Rust core linked into this extension.
#[pyfunction]
fn core_version() -> &'static str {
    snerl_core::VERSION
}

#[pymodule]
fn _snerl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(core_version, m)?)?;
    data::register(m)?;
    Ok(())
}
