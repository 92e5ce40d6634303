//! The `snerl._snerl` extension module: the Rust engine as seen from Python.
//! Each submodule registers its own classes and functions.

use pyo3::prelude::*;

mod agents;
mod bench;
mod data;
mod device;
mod errors;
mod plugins;
mod pretrain;
mod scene_source;
mod teacher;

/// Version of the Rust core linked into this extension.
#[pyfunction]
fn core_version() -> &'static str {
    snerl_core::VERSION
}

/// Number of threads the engine's kernels use (set `RAYON_NUM_THREADS` before import).
#[pyfunction]
fn num_threads() -> usize {
    snerl_core::num_threads()
}

#[pymodule]
fn _snerl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Training reallocates the same large buffers every step: keep freed blocks for reuse
    // (see snerl_core::alloc). SNERL_MALLOC_DEFAULTS=1 keeps the C library's defaults.
    if std::env::var_os("SNERL_MALLOC_DEFAULTS").is_none() {
        snerl_core::alloc::retain_freed_memory();
    }
    m.add_function(wrap_pyfunction!(core_version, m)?)?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    errors::register(m)?;
    bench::register(m)?;
    data::register(m)?;
    device::register(m)?;
    teacher::register(m)?;
    plugins::register(m)?;
    pretrain::register(m)?;
    agents::register(m)?;
    Ok(())
}
