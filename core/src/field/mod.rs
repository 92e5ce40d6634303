//! NeRF fields. [`trunk`] is the latent-conditioned MLP that every field head reads from.

pub mod trunk;

pub use trunk::{Trunk, TrunkConfig};
pub mod nerf;

pub use nerf::{FieldConfig, NerfField};
