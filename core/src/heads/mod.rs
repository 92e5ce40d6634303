//! Field heads shipped with the core. [`declarative`]: heads described by data (name, layer
//! sizes, activation, loss), registered at run time, e.g. from Python.

pub mod declarative;
