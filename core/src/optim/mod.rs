//! Optimisers, learning-rate schedules, gradient clipping and target-network averaging.

mod adam;
mod clip;
mod schedule;
mod target;

pub use adam::{Adam, AdamConfig, ParamGroup};
pub use clip::clip_grad_norm;
pub use schedule::ExponentialDecay;
pub use target::polyak;
