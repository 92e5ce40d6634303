//! What the agents' configs check alike: parsing a JSON object (unknown fields refused),
//! counts that must be at least 1, and layer widths.

use serde::de::DeserializeOwned;
use snerl_core::{Error, Result};

/// Parses `json` as the config `what`; `source` names where it came from in errors.
pub fn parse<T: DeserializeOwned>(json: &str, source: &str, what: &str) -> Result<T> {
    serde_json::from_str(json).map_err(|e| Error::invalid(source, what, e.to_string()))
}

/// Every `(field, count)` is at least 1, else an error naming the first that is not.
pub fn positive(source: &str, counts: &[(&str, usize)]) -> Result<()> {
    match counts.iter().find(|(_, v)| *v == 0) {
        Some((field, _)) => Err(Error::invalid(source, *field, "expected >= 1, got 0")),
        None => Ok(()),
    }
}

/// Hidden layer widths (`field`) are at least 1; `allow_empty`: no hidden layer is fine.
pub fn widths(source: &str, field: &str, hidden: &[usize], allow_empty: bool) -> Result<()> {
    if hidden.contains(&0) || (!allow_empty && hidden.is_empty()) {
        return Err(Error::invalid(
            source,
            field,
            format!("expected widths >= 1, got {hidden:?}"),
        ));
    }
    Ok(())
}
