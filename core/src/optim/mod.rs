//! Optimisers, learning-rate schedules and gradient clipping.

mod adam;
mod clip;
mod schedule;

pub use adam::{Adam, AdamConfig, ParamGroup};
pub use clip::clip_grad_norm;
pub use schedule::ExponentialDecay;
