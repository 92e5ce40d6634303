//! The engine's errors as Python exceptions, one mapping for every binding.
//!
//! Every [`snerl_core::Error`] is a refusal of bad input (a file, a field, a config, a plugin)
//! whose message names what was wrong and what was expected, so each becomes an
//! [`InputError`] (a `ValueError`): [`DatasetError`] for dataset files, [`PluginError`] for
//! plugins. The command line prints these as one line and exits with status 2.

use pyo3::prelude::*;
use pyo3::PyErr;
use snerl_core::Error;

pyo3::create_exception!(
    snerl._snerl,
    InputError,
    pyo3::exceptions::PyValueError,
    "Bad input refused: the message names the file, the field and the expected value."
);

pyo3::create_exception!(
    snerl._snerl,
    DatasetError,
    InputError,
    "A dataset does not follow the format: the message names the file, the tensor or field, the index and what was expected."
);

pyo3::create_exception!(
    snerl._snerl,
    PluginError,
    InputError,
    "A plugin is missing, failed to load, or reported an error (its message names the plugin)."
);

/// An engine error as the Python exception of its kind.
pub fn to_py(e: Error) -> PyErr {
    match e {
        Error::Plugin { .. } => PluginError::new_err(e.to_string()),
        other => InputError::new_err(other.to_string()),
    }
}

/// An error of reading a dataset ([`DatasetError`] unless a plugin failed).
pub fn dataset_to_py(e: Error) -> PyErr {
    match e {
        Error::Invalid { .. } | Error::Io { .. } => DatasetError::new_err(e.to_string()),
        other => to_py(other),
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    m.add("PluginError", py.get_type::<PluginError>())?;
    Ok(())
}
