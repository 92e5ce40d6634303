//! Integration tests of the dataset reader, validation and ray sampler on generated datasets.
//! `cargo test -p snerl-core --test data` runs them.

mod content;
mod open;
mod rays;
mod sampler;
mod structural;
mod support;
