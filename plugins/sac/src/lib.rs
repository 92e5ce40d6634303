//! snerl-sac: Soft Actor-Critic for SNeRL's downstream RL (see docs/sac.md).
//!
//! [`sac`] holds the algorithm, readable top to bottom; [`replay`] the replay buffer and the
//! frame stack. The agent implements [`snerl_core::components::Agent`]. Built as an rlib
//! (linked into the Python extension) and a cdylib (the dynamic-plugin form, once the plugin
//! ABI in `snerl_core::plugin` exists).

pub mod replay;
pub mod sac;

pub use replay::{Batch, FrameStack, ReplayBuffer};
pub use sac::{Critic, PolicyOutput, SacAgent, SacConfig};
