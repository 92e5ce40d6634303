//! DrQ-v2 (Yarats et al. 2021, "Mastering Visual Continuous Control: Improved
//! Data-Augmented Reinforcement Learning"), one of SNeRL's baselines (docs/experiments.md).
//!
//! DDPG on pixels: a convolutional [`networks::Encoder`] over channel-stacked frames trained
//! by the critic alone, a deterministic actor with scheduled Gaussian exploration noise,
//! twin critics with n-step TD targets, random shift augmentation ([`shift`]). It follows
//! the authors' `drqv2.py`: [`config`] holds every setting with its source, [`networks`]
//! the modules, [`agent`] the update top to bottom. Frames are stored once in
//! [`crate::PixelReplay`], which samples the n-step windows. The plugin exports the agent
//! as `drqv2` ([`crate::plugin`]).

pub mod agent;
pub mod config;
pub mod networks;
pub mod shift;

pub use agent::{DrqV2Agent, UpdateDraws};
pub use config::{DrqV2Config, StdSchedule};
