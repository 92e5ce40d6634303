//! Soft Actor-Critic (Haarnoja et al. 2018) as SNeRL's downstream agent: [`config`] (every
//! setting, with its source), [`networks`] (critics, policy), [`losses`], and the agent
//! ([`SacAgent`]: acting, the update top to bottom, checkpoints).
//!
//! It follows the reference code (SNeRL's `curl_sac.py`, itself SAC-AE / CURL's SAC):
//! - actor: MLP obs -> (hidden..) -> [mu, log_std]; `log_std = min + 0.5 (max - min)
//!   (tanh(x) + 1)`; `pi = tanh(mu + eps * exp(log_std))`, `eps ~ N(0, 1)`; `log_pi` is the
//!   Gaussian log-density minus `sum log(relu(1 - pi^2) + 1e-6)` (the tanh correction);
//! - twin critics Q1, Q2: MLP [obs, action] -> (hidden..) -> 1, and their Polyak-averaged
//!   targets;
//! - temperature `alpha = exp(log_alpha)`, tuned so the policy's entropy tracks `-|A|`.
//!
//! One [`SacAgent::update`]:
//! 1. sample a batch; `target_Q = r + not_done * gamma * (min(Q1', Q2')(s', a') - alpha log_pi(a'|s'))`,
//!    `a' ~ pi(s')`, no gradient;
//! 2. critic step on `mse(Q1(s, a), target_Q) + mse(Q2(s, a), target_Q)`;
//! 3. every `actor_update_every` updates: actor step on `mean(alpha log_pi(a~|s) - min(Q1, Q2)(s, a~))`
//!    with the (just updated) critics held fixed, then temperature step on
//!    `mean(alpha * (-log_pi - target_entropy))` with `log_pi` held fixed;
//! 4. every `critic_target_update_every` updates: `target <- tau critic + (1 - tau) target`;
//! 5. with `curl`: a step of CURL's contrastive loss on two random crops of the batch's
//!    observations ([`curl`]).
//!
//! Observations are vectors: Meta-World's state, or an encoder's z computed once per step
//! (the `frozen` encoder mode), stacked over `frame_stack` frames by the environment loop (`snerl.rl.stacked`: gymnasium's `FrameStackObservation`). See
//! docs/sac.md for the encoder modes.
//!
//! Randomness: the core's [`Rng`] exposes no state to save, so every random draw comes from a
//! generator derived from `(seed, stream, counter)` (the counters are the number of `act` and
//! `update` calls). Saving the counters saves the random state, and a resumed run draws
//! exactly the numbers the uninterrupted one would have.

mod agent;
mod config;
pub mod curl;
pub mod losses;
pub mod networks;

pub use agent::{Replay, SacAgent};
pub use config::SacConfig;
pub use networks::{Critic, PolicyOutput};
