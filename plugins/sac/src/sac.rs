//! Soft Actor-Critic (Haarnoja et al. 2018) as SNeRL's downstream agent, top to bottom.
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
//! 4. every `critic_target_update_every` updates: `target <- tau critic + (1 - tau) target`.
//!
//! Observations are vectors: Meta-World's state, or an encoder's z computed once per step
//! (the `frozen` encoder mode), stacked over `frame_stack` frames by [`FrameStack`]. See
//! docs/sac.md for the encoder modes.
//!
//! Randomness: the core's [`Rng`] exposes no state to save, so every random draw comes from a
//! generator derived from `(seed, stream, counter)` (the counters are the number of `act` and
//! `update` calls). Saving the counters saves the random state, and a resumed run draws
//! exactly the numbers the uninterrupted one would have.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use serde::{Deserialize, Serialize};
use snerl_core::checkpoint::{self, ByteTensor, Checkpoint};
use snerl_core::components::{Agent, Frames, Observation, Transition};
use snerl_core::model::ConvEncoder;
use snerl_core::nn::{Init, Mlp, MlpConfig, Module};
use snerl_core::optim::{polyak, Adam, AdamConfig};
use snerl_core::tensor::Activation;
use snerl_core::{Error, Graph, Param, Result, Rng, Tensor, Var};

use crate::conv_cache::CachePrecision;
use crate::encoders::{self, EncoderMode, Encoders, Reader};
use crate::pixel_replay::{self, ConvBatch, FrameShape, PixelBatch, PixelReplay};
pub use crate::replay::{Batch, FrameStack, ReplayBuffer};

/// Every setting of SAC. Defaults are the paper's (SNeRL table 3, appendix A.1) and the
/// reference code's; `frame_dim` and `action_dim` describe the problem and have no default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Width of one observation frame: 39 for Meta-World's state, the encoder's latent width
    /// for z.
    pub frame_dim: usize,
    /// Frames stacked into one observation (paper: 2, the z of the last two frames).
    pub frame_stack: usize,
    /// Width `A` of an action (4 in Meta-World); actions lie in [-1, 1].
    pub action_dim: usize,
    /// Hidden layer widths of the actor and of each critic (paper: 1024, 1024).
    pub hidden: Vec<usize>,
    /// Transitions the replay buffer holds (paper: 100,000).
    pub replay_capacity: usize,
    /// Environment steps with uniformly random actions before the policy acts and updates
    /// start (paper: 1,000).
    pub initial_random_steps: usize,
    /// Transitions per update (paper: 128).
    pub batch_size: usize,
    /// Updates per environment step once updates have started (reference: 1).
    pub updates_per_step: usize,
    /// Actor learning rate (paper: 1e-3).
    pub actor_lr: f32,
    /// Adam beta1 of the actor (reference: 0.9; beta2 is 0.999 everywhere).
    pub actor_beta1: f32,
    /// Critic learning rate (paper: 1e-3).
    pub critic_lr: f32,
    /// Adam beta1 of the critics (reference: 0.9).
    pub critic_beta1: f32,
    /// Temperature learning rate (paper: 1e-4).
    pub alpha_lr: f32,
    /// Adam beta1 of the temperature (paper: 0.5).
    pub alpha_beta1: f32,
    /// Initial temperature alpha (paper: 0.1).
    pub init_temperature: f32,
    /// Entropy the temperature tuning aims for; `None` means `-action_dim` (paper: -|A|).
    pub target_entropy: Option<f32>,
    /// Discount gamma (paper: 0.99).
    pub discount: f32,
    /// Polyak rate of the target critics (paper: 0.01).
    pub tau: f32,
    /// Target critics are updated every this many updates (paper: 2).
    pub critic_target_update_every: usize,
    /// The actor and temperature are updated every this many updates (paper: 2).
    pub actor_update_every: usize,
    /// Lower bound of the actor's log standard deviation (paper: -10).
    pub log_std_min: f32,
    /// Upper bound of the actor's log standard deviation (paper: 2).
    pub log_std_max: f32,
    /// Times the environment loop repeats each action (reference: 1 in effect: its
    /// `--action_repeat 5` reaches the env wrapper as `frame_skip`, which it never uses; the
    /// paper states none). Applied by the environment loop (`snerl.rl`), not the agent: the
    /// agent sees one transition per action.
    pub action_repeat: usize,
    /// Seed of every random draw of the agent (initial weights, exploration, sampling).
    pub seed: u64,
    /// How the agent sees observations: `none` (vectors: the state, or z of a frozen encoder
    /// computed outside the agent), `reference` or `finetune` (frames through the agent's own
    /// copies of a pretrained encoder; see [`crate::encoders`]). Pixel modes need
    /// [`SacAgent::with_encoder`].
    pub encoder_mode: EncoderMode,
    /// Polyak rate of the target critic's encoder (reference `train.py`: 0.05).
    pub encoder_tau: f32,
    /// Camera views per frame in the pixel modes (SNeRL: 3).
    pub views: usize,
    /// `reference` mode: keep each stored frame's (frozen) convolution features, computed
    /// once when the frame enters the buffer, instead of running the convolutions on every
    /// update's images: `f32` (the same values), `f16` (half the memory) or `none` (the
    /// reference code's way). Ignored in the other modes.
    pub conv_cache: CachePrecision,
    /// Pixel modes: every episode has at least this many transitions, which bounds the frame
    /// slots the buffer needs (`capacity + capacity / L + frame_stack + 1`); a shorter
    /// episode is an error. 1 accepts any episodes (twice the slots).
    pub min_episode_steps: usize,
    /// Pixel modes: memory the replay buffer may take, in GB (1e9 bytes); `None`: the
    /// memory available when the agent is built less 4 GB for the rest of training. A
    /// `replay_capacity` that needs more is an error naming the capacity that fits.
    pub replay_memory_gb: Option<f64>,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig {
            frame_dim: 0,
            frame_stack: 2,
            action_dim: 0,
            hidden: vec![1024, 1024],
            replay_capacity: 100_000,
            initial_random_steps: 1_000,
            batch_size: 128,
            updates_per_step: 1,
            actor_lr: 1e-3,
            actor_beta1: 0.9,
            critic_lr: 1e-3,
            critic_beta1: 0.9,
            alpha_lr: 1e-4,
            alpha_beta1: 0.5,
            init_temperature: 0.1,
            target_entropy: None,
            discount: 0.99,
            tau: 0.01,
            critic_target_update_every: 2,
            actor_update_every: 2,
            log_std_min: -10.0,
            log_std_max: 2.0,
            action_repeat: 1,
            seed: 0,
            encoder_mode: EncoderMode::None,
            encoder_tau: 0.05,
            views: 3,
            conv_cache: CachePrecision::F32,
            min_episode_steps: 1,
            replay_memory_gb: None,
        }
    }
}

impl SacConfig {
    /// Parses a JSON object (unknown fields are an error naming them); `source` names where
    /// it came from in errors.
    pub fn from_json(json: &str, source: &str) -> Result<SacConfig> {
        let c: SacConfig = serde_json::from_str(json)
            .map_err(|e| Error::invalid(source, "sac config", e.to_string()))?;
        c.validate(source)?;
        Ok(c)
    }

    /// Checks every field that has a constraint; the error names the field and what it needs.
    // Negated comparisons on purpose: NaN fails them.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn validate(&self, source: &str) -> Result<()> {
        let bad = |field: &str, msg: String| Err(Error::invalid(source, field, msg));
        let positive = [
            ("frame_dim", self.frame_dim),
            ("frame_stack", self.frame_stack),
            ("action_dim", self.action_dim),
            ("replay_capacity", self.replay_capacity),
            ("batch_size", self.batch_size),
            (
                "critic_target_update_every",
                self.critic_target_update_every,
            ),
            ("actor_update_every", self.actor_update_every),
            ("action_repeat", self.action_repeat),
            ("views", self.views),
            ("min_episode_steps", self.min_episode_steps),
        ];
        for (field, v) in positive {
            if v == 0 {
                return bad(field, "expected >= 1, got 0".into());
            }
        }
        if self.hidden.contains(&0) {
            return bad(
                "hidden",
                format!("expected widths >= 1, got {:?}", self.hidden),
            );
        }
        if !(self.log_std_min < self.log_std_max) {
            return bad(
                "log_std_min",
                format!(
                    "expected log_std_min < log_std_max, got {} and {}",
                    self.log_std_min, self.log_std_max
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau", format!("expected 0 <= tau <= 1, got {}", self.tau));
        }
        if !(0.0..=1.0).contains(&self.encoder_tau) {
            return bad(
                "encoder_tau",
                format!("expected 0 <= encoder_tau <= 1, got {}", self.encoder_tau),
            );
        }
        if !(0.0..=1.0).contains(&self.discount) {
            return bad(
                "discount",
                format!("expected 0 <= discount <= 1, got {}", self.discount),
            );
        }
        if !(self.init_temperature > 0.0) {
            return bad(
                "init_temperature",
                format!("expected > 0, got {}", self.init_temperature),
            );
        }
        Ok(())
    }

    /// The configuration as a JSON object (every field, defaults filled in).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a SacConfig serialises")
    }

    /// Width of the agent's (stacked) observation.
    pub fn obs_dim(&self) -> usize {
        self.frame_stack * self.frame_dim
    }

    /// The convolution cache the pixel replay keeps: `conv_cache` in `reference` mode, none
    /// otherwise (the other modes' convolutions train or are not the agent's).
    pub fn cache_precision(&self) -> CachePrecision {
        match self.encoder_mode {
            EncoderMode::Reference => self.conv_cache,
            _ => CachePrecision::None,
        }
    }

    /// The entropy target (`-action_dim` unless set).
    pub fn target_entropy(&self) -> f32 {
        self.target_entropy.unwrap_or(-(self.action_dim as f32))
    }
}

/// Random streams: each consumer derives its generator from the seed and its own counter.
const STREAM_INIT: u64 = 1;
const STREAM_ACT: u64 = 2;
const STREAM_UPDATE: u64 = 3;

/// Twin Q-functions.
#[derive(Clone, Debug)]
pub struct Critic {
    pub q1: Mlp,
    pub q2: Mlp,
}

impl Module for Critic {
    fn params(&self) -> Vec<Param> {
        self.q1
            .params()
            .into_iter()
            .chain(self.q2.params())
            .collect()
    }
}

/// What the actor computes for a batch of observations.
pub struct PolicyOutput {
    /// `tanh(mu)` [B, A]: the deterministic action.
    pub mu: Var,
    /// `tanh(mu + eps std)` [B, A]: the sampled action.
    pub pi: Var,
    /// `log pi(a|s)` with the tanh correction, [B, 1].
    pub log_pi: Var,
    /// [B, A], in [log_std_min, log_std_max].
    pub log_std: Var,
}

/// Where the agent keeps its transitions.
#[derive(Clone, Debug)]
pub enum Replay {
    /// Stacked vectors (encoder mode `none`).
    Vectors(ReplayBuffer),
    /// Frames (the pixel encoder modes).
    Frames(PixelReplay),
}

impl Replay {
    pub fn len(&self) -> usize {
        match self {
            Replay::Vectors(r) => r.len(),
            Replay::Frames(r) => r.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A batch of frames as the encoders read it: the convolution features of the observation's
/// and the next observation's frames (cached, or computed from the images at the start of
/// the update; in `reference` mode every encoder's convolutions are these) and, in
/// `finetune` mode, their images, which the trainable convolutions read again.
struct FrameBatch {
    conv: ConvBatch,
    /// (observation, next observation) images [B * K * V, 3, H, W] (`finetune` only).
    images: Option<(Tensor, Tensor)>,
    /// (B, V)
    dims: (usize, usize),
}

/// The batch an update trains on.
enum UpdateBatch<'a> {
    Vectors(&'a Batch),
    Frames(FrameBatch),
}

impl UpdateBatch<'_> {
    fn action(&self) -> &Tensor {
        match self {
            UpdateBatch::Vectors(b) => &b.action,
            UpdateBatch::Frames(f) => &f.conv.action,
        }
    }
    fn reward(&self) -> &Tensor {
        match self {
            UpdateBatch::Vectors(b) => &b.reward,
            UpdateBatch::Frames(f) => &f.conv.reward,
        }
    }
    fn not_done(&self) -> &Tensor {
        match self {
            UpdateBatch::Vectors(b) => &b.not_done,
            UpdateBatch::Frames(f) => &f.conv.not_done,
        }
    }
}

/// The SAC agent: networks, optimisers, temperature, replay buffer and counters.
pub struct SacAgent {
    pub config: SacConfig,
    /// obs [B, O] -> [B, 2A] (means, then pre-squash log-stds).
    pub actor: Mlp,
    pub critic: Critic,
    pub critic_target: Critic,
    /// log alpha, [1].
    pub log_alpha: Param,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    /// The agent's encoders in the pixel modes.
    pub encoders: Option<Encoders>,
    pub replay: Replay,
    /// `act` calls that drew random numbers (the exploration stream's counter).
    acts: u64,
    /// Updates done (the update stream's counter; also decides actor and target updates).
    updates: u64,
    /// Transitions observed.
    observed: u64,
}

/// An MLP forward whose weights are either parameters (gradients flow into them) or
/// constants (held fixed: the critics inside the actor loss, the target critics).
fn mlp_forward(g: &Graph, mlp: &Mlp, x: &Var, trainable: bool) -> Var {
    let enter = |p: &Param| {
        if trainable {
            g.param(p)
        } else {
            g.constant(p.value())
        }
    };
    let last = mlp.layers.len() - 1;
    mlp.layers
        .iter()
        .enumerate()
        .fold(x.clone(), |h, (i, layer)| {
            let w = enter(&layer.weight);
            let b = layer.bias.as_ref().map(enter);
            let act = if i == last {
                Activation::Identity
            } else {
                Activation::Relu
            };
            Var::linear(&[&h], &[&w], b.as_ref(), act)
        })
}

/// Elementwise `min(a, b)` with torch's gradient (all of it to the smaller input). The
/// selection mask is a constant, so the value is exactly the smaller one.
fn minimum(a: &Var, b: &Var) -> Var {
    let g = a.graph();
    let take_a = a
        .value()
        .zip_with(b.value(), |x, y| if x <= y { 1.0 } else { 0.0 });
    let take_b = take_a.map(|m| 1.0 - m);
    a.mul(&g.constant(take_a)).add(&b.mul(&g.constant(take_b)))
}

impl SacAgent {
    /// A fresh agent on vector observations (encoder mode `none`): orthogonally initialised
    /// networks (biases zero, as the reference's `weight_init`), targets copied from the
    /// critics, `log_alpha = ln(init_temperature)`.
    pub fn new(config: SacConfig) -> Result<SacAgent> {
        if config.encoder_mode != EncoderMode::None {
            return Err(Error::invalid("sac config", "encoder_mode", format!("{:?} reads frames through a pretrained encoder: build the agent with SacAgent::with_encoder", config.encoder_mode)));
        }
        Self::build(config, None)
    }

    /// A fresh agent on frames (encoder mode `reference` or `finetune`) whose critic, target
    /// critic and actor start from copies of `pretrained`; `frame_dim` must be its latent
    /// width.
    pub fn with_encoder(config: SacConfig, pretrained: &ConvEncoder) -> Result<SacAgent> {
        if config.encoder_mode == EncoderMode::None {
            return Err(Error::invalid(
                "sac config",
                "encoder_mode",
                "none: an agent on vectors has no encoder (use SacAgent::new)",
            ));
        }
        let d = pretrained.config.latent_dim;
        if config.frame_dim != d {
            return Err(Error::invalid(
                "sac config",
                "frame_dim",
                format!(
                    "{}, expected the encoder's latent width {d}",
                    config.frame_dim
                ),
            ));
        }
        let encoders = Encoders::new(pretrained, config.encoder_mode);
        Self::build(config, Some(encoders))
    }

    fn build(config: SacConfig, encoders: Option<Encoders>) -> Result<SacAgent> {
        config.validate("sac config")?;
        let (o, a) = (config.obs_dim(), config.action_dim);
        let mut rng = Rng::new(config.seed).fork(STREAM_INIT);
        let orth = Init::Orthogonal { gain: 1.0 };
        let sizes = |d_in: usize, d_out: usize| -> Vec<usize> {
            std::iter::once(d_in)
                .chain(config.hidden.iter().copied())
                .chain(std::iter::once(d_out))
                .collect()
        };
        let actor = MlpConfig::new(&sizes(o, 2 * a))
            .with_init(orth, orth)
            .init("actor.trunk", &mut rng);
        let q = MlpConfig::new(&sizes(o + a, 1)).with_init(orth, orth);
        let critic = Critic {
            q1: q.init("critic.q1", &mut rng),
            q2: q.init("critic.q2", &mut rng),
        };
        let copy = |m: &Mlp, name: &str| -> Mlp {
            let mut t = m.clone();
            for (i, layer) in t.layers.iter_mut().enumerate() {
                layer.weight = Param::new(
                    format!("critic_target.{name}.layers.{i}.weight"),
                    layer.weight.value(),
                );
                layer.bias = layer.bias.as_ref().map(|b| {
                    Param::new(format!("critic_target.{name}.layers.{i}.bias"), b.value())
                });
            }
            t
        };
        let critic_target = Critic {
            q1: copy(&critic.q1, "q1"),
            q2: copy(&critic.q2, "q2"),
        };
        let log_alpha = Param::new(
            "log_alpha",
            Tensor::from_vec(vec![config.init_temperature.ln()], &[1]),
        );
        let adam = |lr: f32, beta1: f32| AdamConfig::adam(lr).with_betas(beta1, 0.999);
        let (mut actor_params, mut critic_params) = (actor.params(), critic.params());
        if let Some(e) = &encoders {
            actor_params.extend(e.actor_trainable());
            critic_params.extend(e.critic_trainable());
        }
        let actor_opt = Adam::new(actor_params, adam(config.actor_lr, config.actor_beta1));
        let critic_opt = Adam::new(critic_params, adam(config.critic_lr, config.critic_beta1));
        let alpha_opt = Adam::new(
            vec![log_alpha.clone()],
            adam(config.alpha_lr, config.alpha_beta1),
        );
        let replay = match &encoders {
            None => Replay::Vectors(ReplayBuffer::new(
                config.replay_capacity,
                config.frame_stack,
                config.frame_dim,
                a,
            )),
            Some(e) => {
                let [height, width] = e.critic.config.image_size;
                let replay = PixelReplay::with_min_episode_steps(
                    config.replay_capacity,
                    config.frame_stack,
                    a,
                    FrameShape {
                        views: config.views,
                        height,
                        width,
                    },
                    config.min_episode_steps,
                );
                check_replay_memory(&config, &replay, &e.critic)?;
                Replay::Frames(replay.with_conv_cache(&e.critic, config.cache_precision()))
            }
        };
        Ok(SacAgent {
            config,
            actor,
            critic,
            critic_target,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            encoders,
            replay,
            acts: 0,
            updates: 0,
            observed: 0,
        })
    }

    /// The generator of `stream` at `counter`.
    fn rng(&self, stream: u64, counter: u64) -> Rng {
        Rng::new(self.config.seed).fork(stream).fork(counter)
    }

    /// The temperature alpha.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.value().item().exp()
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }

    pub fn observed(&self) -> u64 {
        self.observed
    }

    /// How many updates the environment loop should run before its next environment step
    /// (0 during the initial random steps, as the reference).
    pub fn updates_due(&self) -> usize {
        if self.observed >= self.config.initial_random_steps as u64 && !self.replay.is_empty() {
            self.config.updates_per_step
        } else {
            0
        }
    }

    /// The policy on observations [B, O]; `noise` [B, A] is the reparameterisation's eps
    /// (`None`: deterministic, `pi = mu`, `log_pi` of eps = 0).
    pub fn policy(&self, g: &Graph, obs: &Var, noise: Option<&Tensor>) -> PolicyOutput {
        let (a, c) = (self.config.action_dim, &self.config);
        let out = mlp_forward(g, &self.actor, obs, true);
        let mu = out.slice(1, 0, a);
        let log_std = out
            .slice(1, a, 2 * a)
            .tanh()
            .add_scalar(1.0)
            .mul_scalar(0.5 * (c.log_std_max - c.log_std_min))
            .add_scalar(c.log_std_min);
        let noise = noise.cloned().unwrap_or_else(|| Tensor::zeros(mu.shape()));
        let pi = mu.add(&g.constant(noise.clone()).mul(&log_std.exp()));
        // Gaussian log-density of pi: sum(-eps^2 / 2 - log_std) - (A/2) log(2 pi).
        let half_sq = g.constant(noise.map(|e| -0.5 * e * e));
        let log_2pi = (2.0 * std::f64::consts::PI).ln() as f32;
        let log_pi = half_sq
            .sub(&log_std)
            .sum_axis(-1, true)
            .add_scalar(-0.5 * log_2pi * a as f32);
        let (mu, pi) = (mu.tanh(), pi.tanh());
        let correction = pi
            .pow(2.0)
            .rsub_scalar(1.0)
            .relu()
            .add_scalar(1e-6)
            .log()
            .sum_axis(-1, true);
        PolicyOutput {
            mu,
            pi,
            log_pi: log_pi.sub(&correction),
            log_std,
        }
    }

    /// (Q1, Q2) [B, 1] of a critic at obs [B, O] and action [B, A].
    pub fn q_values(
        g: &Graph,
        critic: &Critic,
        obs: &Var,
        action: &Var,
        trainable: bool,
    ) -> (Var, Var) {
        let x = Var::concat(&[obs, action], 1);
        (
            mlp_forward(g, &critic.q1, &x, trainable),
            mlp_forward(g, &critic.q2, &x, trainable),
        )
    }

    /// The critic's regression target [B, 1], without gradient; `noise_next` [B, A] samples
    /// the next action.
    pub fn critic_target_values(&self, batch: &Batch, noise_next: &Tensor) -> Tensor {
        self.target_values(
            &batch.next_obs,
            &batch.next_obs,
            &batch.reward,
            &batch.not_done,
            noise_next,
        )
    }

    /// The target from the next observation as the actor sees it (`next_actor` [B, O]) and as
    /// the target critic does (`next_target` [B, O]; the same vectors unless the agent has
    /// encoders).
    fn target_values(
        &self,
        next_actor: &Tensor,
        next_target: &Tensor,
        reward: &Tensor,
        not_done: &Tensor,
        noise_next: &Tensor,
    ) -> Tensor {
        let g = Graph::no_grad();
        let p = self.policy(&g, &g.constant(next_actor.clone()), Some(noise_next));
        let (t1, t2) = Self::q_values(
            &g,
            &self.critic_target,
            &g.constant(next_target.clone()),
            &p.pi,
            false,
        );
        let alpha = g.constant(Tensor::scalar(self.alpha()));
        let target_v = minimum(&t1, &t2).sub(&alpha.mul(&p.log_pi));
        let not_done = g.constant(not_done.clone());
        g.constant(reward.clone())
            .add(&not_done.mul(&target_v).mul_scalar(self.config.discount))
            .value()
            .clone()
    }

    /// The critic loss (a scalar) and Q1 [B, 1] on `g`, against `target_q` [B, 1].
    pub fn critic_loss(&self, g: &Graph, batch: &Batch, target_q: &Tensor) -> (Var, Var) {
        self.critic_loss_on(g, &g.constant(batch.obs.clone()), &batch.action, target_q)
    }

    fn critic_loss_on(
        &self,
        g: &Graph,
        obs: &Var,
        action: &Tensor,
        target_q: &Tensor,
    ) -> (Var, Var) {
        let (q1, q2) = Self::q_values(g, &self.critic, obs, &g.constant(action.clone()), true);
        let t = g.constant(target_q.clone());
        (q1.mse(&t).add(&q2.mse(&t)), q1)
    }

    /// The actor loss (a scalar) on `g` with the critics held fixed, and the policy output
    /// (its `log_pi` feeds the temperature loss); `noise` [B, A].
    pub fn actor_loss(&self, g: &Graph, obs: &Tensor, noise: &Tensor) -> (Var, PolicyOutput) {
        let obs = g.constant(obs.clone());
        self.actor_loss_on(g, &obs, &obs, noise)
    }

    /// The actor loss on the observation as the actor sees it (`actor_obs`, through its
    /// encoder when it has one) and as the critic does (`critic_obs`, a constant).
    fn actor_loss_on(
        &self,
        g: &Graph,
        actor_obs: &Var,
        critic_obs: &Var,
        noise: &Tensor,
    ) -> (Var, PolicyOutput) {
        let p = self.policy(g, actor_obs, Some(noise));
        let (q1, q2) = Self::q_values(g, &self.critic, critic_obs, &p.pi, false);
        let alpha = g.constant(Tensor::scalar(self.alpha()));
        (alpha.mul(&p.log_pi).sub(&minimum(&q1, &q2)).mean(), p)
    }

    /// The temperature loss `mean(alpha (-log_pi - target_entropy))` on `g`; `log_pi` [B, 1]
    /// is data here.
    pub fn alpha_loss(&self, g: &Graph, log_pi: &Tensor) -> Var {
        let h = self.config.target_entropy();
        let weight = g.constant(log_pi.map(|l| -l - h));
        g.param(&self.log_alpha).exp().mul(&weight).mean()
    }

    /// `target <- tau critic + (1 - tau) target`, every parameter; the target's encoder
    /// with `encoder_tau`.
    pub fn soft_update_targets(&self) {
        polyak(
            &self.critic.params(),
            &self.critic_target.params(),
            self.config.tau,
        );
        if let Some(e) = &self.encoders {
            e.soft_update_target(self.config.encoder_tau);
        }
    }

    fn encoders(&self) -> &Encoders {
        self.encoders
            .as_ref()
            .expect("a frame batch implies encoders")
    }

    /// The next observation as the actor and as the target critic see it, [B, O] each.
    fn next_views(&self, batch: &UpdateBatch<'_>) -> (Tensor, Tensor) {
        let f = match batch {
            UpdateBatch::Vectors(b) => return (b.next_obs.clone(), b.next_obs.clone()),
            UpdateBatch::Frames(f) => f,
        };
        let (e, (b, v)) = (self.encoders(), f.dims);
        let target_conv = match &f.images {
            Some((_, next_images)) => {
                encoders::view_mean(&encoders::conv_features(&e.critic_target, next_images), v)
            }
            None => f.conv.next_conv.clone(),
        };
        let g = Graph::no_grad();
        let poses = &f.conv.next_poses;
        let view = |enc: &ConvEncoder, conv: Tensor, reader| {
            encoders::stack(
                &encoders::latents(&g, enc, &g.constant(conv), poses, reader),
                b,
            )
            .value()
            .clone()
        };
        (
            view(&e.actor, f.conv.next_conv.clone(), Reader::Actor),
            view(&e.critic_target, target_conv, Reader::Critic),
        )
    }

    /// The observation as the critic sees it, on `g`: its encoder's trainable layers enter
    /// as parameters.
    fn critic_view(&self, g: &Graph, batch: &UpdateBatch<'_>) -> Var {
        let f = match batch {
            UpdateBatch::Vectors(b) => return g.constant(b.obs.clone()),
            UpdateBatch::Frames(f) => f,
        };
        let (e, (b, v)) = (self.encoders(), f.dims);
        let conv = match &f.images {
            Some((obs_images, _)) => encoders::view_mean_var(
                &e.critic.conv_features(g, &g.constant(obs_images.clone())),
                v,
            ),
            None => g.constant(f.conv.obs_conv.clone()),
        };
        let poses = &f.conv.obs_poses;
        encoders::stack(
            &encoders::latents(g, &e.critic, &conv, poses, Reader::Critic),
            b,
        )
    }

    /// The observation as the actor sees it (its encoder's layers after the convolutions
    /// trainable) and as the critic sees it (a constant), after the critic step.
    fn actor_views(&self, g: &Graph, batch: &UpdateBatch<'_>) -> (Var, Var) {
        let f = match batch {
            UpdateBatch::Vectors(b) => {
                let obs = g.constant(b.obs.clone());
                return (obs.clone(), obs);
            }
            UpdateBatch::Frames(f) => f,
        };
        let (e, (b, v)) = (self.encoders(), f.dims);
        let conv = match &f.images {
            // The critic step changed the (tied) convolutions.
            Some((obs_images, _)) => {
                encoders::view_mean(&encoders::conv_features(&e.critic, obs_images), v)
            }
            None => f.conv.obs_conv.clone(),
        };
        let poses = &f.conv.obs_poses;
        let actor = encoders::stack(
            &encoders::latents(g, &e.actor, &g.constant(conv.clone()), poses, Reader::Actor),
            b,
        );
        let ng = Graph::no_grad();
        let critic = encoders::stack(
            &encoders::latents(&ng, &e.critic, &ng.constant(conv), poses, Reader::Critic),
            b,
        );
        (actor, g.constant(critic.value().clone()))
    }

    /// One update on a given batch and noise (the deterministic core of [`SacAgent::update`]).
    pub fn update_with(
        &mut self,
        batch: &Batch,
        noise_next: &Tensor,
        noise: &Tensor,
    ) -> BTreeMap<String, f32> {
        self.update_on(&UpdateBatch::Vectors(batch), noise_next, noise)
    }

    /// One update on a batch of frames (the pixel modes): the convolutions run on its
    /// images.
    pub fn update_with_frames(
        &mut self,
        batch: &PixelBatch,
        noise_next: &Tensor,
        noise: &Tensor,
    ) -> BTreeMap<String, f32> {
        let (k, v, n) = (
            self.config.frame_stack,
            self.config.views,
            batch.action.shape()[0],
        );
        let rows = |offset: usize| -> Vec<usize> {
            (0..n)
                .flat_map(|i| (0..k * v).map(move |j| i * (k + 1) * v + offset + j))
                .collect()
        };
        let (obs_rows, next_rows) = (rows(0), rows(v));
        let e = self.encoders();
        let conv = encoders::conv_features(&e.critic, &batch.images);
        let images = (e.mode == EncoderMode::Finetune).then(|| {
            (
                batch.images.index_select(0, &obs_rows),
                batch.images.index_select(0, &next_rows),
            )
        });
        let means = |x: &Tensor, rows: &[usize]| encoders::view_mean(&x.index_select(0, rows), v);
        let conv = ConvBatch {
            obs_conv: means(&conv, &obs_rows),
            next_conv: means(&conv, &next_rows),
            obs_poses: means(&batch.poses, &obs_rows),
            next_poses: means(&batch.poses, &next_rows),
            action: batch.action.clone(),
            reward: batch.reward.clone(),
            not_done: batch.not_done.clone(),
        };
        let frames = FrameBatch {
            conv,
            images,
            dims: (n, v),
        };
        self.update_on(&UpdateBatch::Frames(frames), noise_next, noise)
    }

    /// One update on a batch of cached convolution features (`reference` mode with a
    /// conv cache): the same computation as [`SacAgent::update_with_frames`] on the frames
    /// the features came from.
    pub fn update_with_conv(
        &mut self,
        batch: ConvBatch,
        noise_next: &Tensor,
        noise: &Tensor,
    ) -> Result<BTreeMap<String, f32>> {
        if self.encoders.as_ref().map(|e| e.mode) != Some(EncoderMode::Reference) {
            return Err(Error::invalid(
                "sac update",
                "encoder_mode",
                format!(
                    "{:?}: cached convolution features stand for frozen convolutions (reference mode only)",
                    self.config.encoder_mode
                ),
            ));
        }
        let (v, n) = (self.config.views, batch.action.shape()[0]);
        let frames = FrameBatch {
            conv: batch,
            images: None,
            dims: (n, v),
        };
        Ok(self.update_on(&UpdateBatch::Frames(frames), noise_next, noise))
    }

    // `%` rather than `is_multiple_of`: the workspace's MSRV (1.85) predates it.
    #[allow(clippy::manual_is_multiple_of)]
    fn update_on(
        &mut self,
        batch: &UpdateBatch<'_>,
        noise_next: &Tensor,
        noise: &Tensor,
    ) -> BTreeMap<String, f32> {
        let mut m = BTreeMap::new();
        let (next_actor, next_target) = self.next_views(batch);
        let target_q = self.target_values(
            &next_actor,
            &next_target,
            batch.reward(),
            batch.not_done(),
            noise_next,
        );
        let g = Graph::new();
        let obs = self.critic_view(&g, batch);
        let (loss, q1) = self.critic_loss_on(&g, &obs, batch.action(), &target_q);
        self.critic_opt.zero_grad();
        g.backward(&loss);
        self.critic_opt.step();
        m.insert("critic_loss".into(), loss.item());
        m.insert("q1".into(), q1.value().mean_all().item());
        m.insert("batch_reward".into(), batch.reward().mean_all().item());

        if self.updates % self.config.actor_update_every as u64 == 0 {
            let g = Graph::new();
            let (actor_obs, critic_obs) = self.actor_views(&g, batch);
            let (loss, p) = self.actor_loss_on(&g, &actor_obs, &critic_obs, noise);
            self.actor_opt.zero_grad();
            g.backward(&loss);
            self.actor_opt.step();
            let log_pi = p.log_pi.value().clone();
            let g = Graph::new();
            let alpha_loss = self.alpha_loss(&g, &log_pi);
            self.alpha_opt.zero_grad();
            g.backward(&alpha_loss);
            self.alpha_opt.step();
            // Entropy of the pre-squash Gaussian, as the reference logs it.
            let a = self.config.action_dim as f32;
            let entropy = 0.5 * a * (1.0 + (2.0 * std::f32::consts::PI).ln())
                + p.log_std.value().sum_axis(-1, false).mean_all().item();
            m.insert("actor_loss".into(), loss.item());
            m.insert("alpha_loss".into(), alpha_loss.item());
            m.insert("entropy".into(), entropy);
        }
        if self.updates % self.config.critic_target_update_every as u64 == 0 {
            self.soft_update_targets();
        }
        m.insert("alpha".into(), self.alpha());
        self.updates += 1;
        m
    }

    /// Stacked latents [B, K * D] of frames as the actor sees them (no gradient).
    fn actor_features(&self, frames: &Frames<'_>) -> Result<Tensor> {
        let e = self.encoders.as_ref().ok_or_else(|| Error::invalid("sac act", "observation", "frames, but this agent (encoder_mode none) takes vectors [B, frame_stack x frame_dim]"))?;
        let [b, k, v, h, w] = frames.shape;
        let [eh, ew] = e.actor.config.image_size;
        let want = [b, self.config.frame_stack, self.config.views, eh, ew];
        if frames.shape != want {
            return Err(Error::invalid("sac act", "observation frames", format!("shape [B, K, V, H, W] = {:?}, expected {want:?} (frame_stack, views, the encoder's image size)", frames.shape)));
        }
        check_frames(frames, "sac act")?;
        let mut images = Vec::with_capacity(b * k * v * 3 * h * w);
        pixel_replay::push_chw(frames.images, h * w, &mut images);
        let images = Tensor::from_vec(images, &[b * k * v, 3, h, w]);
        let poses = Tensor::from_slice(frames.poses, &[b * k * v, 16]);
        let z = encoders::latents_no_grad(&e.actor, &images, &poses, v, Reader::Actor);
        Ok(z.reshape(&[b, k * self.config.frame_dim]))
    }

    /// Every tensor of the agent's state, by checkpoint name (parameters, targets, optimiser
    /// moments, replay contents), and the metadata that completes it (counters, config).
    /// A pixel replay's frames are u8 tensors, the third element.
    pub fn state(
        &self,
    ) -> (
        Vec<(String, Tensor)>,
        HashMap<String, String>,
        Vec<ByteTensor<'_>>,
    ) {
        let params: Vec<Param> = self.all_params();
        let mut tensors: Vec<(String, Tensor)> = params
            .iter()
            .map(|p| (p.name().to_string(), p.value()))
            .collect();
        tensors.extend(self.actor_opt.state_tensors("optim.actor."));
        tensors.extend(self.critic_opt.state_tensors("optim.critic."));
        tensors.extend(self.alpha_opt.state_tensors("optim.alpha."));
        let (replay, mut meta, bytes) = match &self.replay {
            Replay::Vectors(r) => {
                let (t, m) = r.state("replay.");
                (t, m, Vec::new())
            }
            Replay::Frames(r) => {
                let (t, b, m) = r.state("replay.");
                (t, m, b)
            }
        };
        tensors.extend(replay);
        meta.insert("format".into(), "snerl-sac-v1".into());
        meta.insert(
            "sac.config".into(),
            serde_json::to_string(&self.config).expect("config serialises"),
        );
        meta.insert("sac.acts".into(), self.acts.to_string());
        meta.insert("sac.updates".into(), self.updates.to_string());
        meta.insert("sac.observed".into(), self.observed.to_string());
        (tensors, meta, bytes)
    }

    /// The replay buffer's memory: `{"bytes_per_frame", "frame_slots", "bytes_full",
    /// "conv_cache", "conv_bytes_held"}` for frames, `{}` for vectors.
    pub fn replay_info(&self) -> serde_json::Value {
        match &self.replay {
            Replay::Vectors(_) => serde_json::json!({}),
            Replay::Frames(r) => serde_json::json!({
                "bytes_per_frame": r.bytes_per_frame(),
                "frame_slots": r.slots(),
                "bytes_full": r.bytes_per_frame() * r.slots(),
                "conv_cache": r.has_conv_cache(),
                "conv_bytes_held": r.conv_bytes_held(),
            }),
        }
    }

    /// Actor, critics, target critics and log alpha.
    pub fn all_params(&self) -> Vec<Param> {
        let mut p = self.actor.params();
        p.extend(self.critic.params());
        p.extend(self.critic_target.params());
        p.push(self.log_alpha.clone());
        if let Some(e) = &self.encoders {
            p.extend(e.all_params());
        }
        p
    }

    /// Sets the networks' weights from a checkpoint-like file (names as [`SacAgent::all_params`]).
    pub fn load_weights(&self, ck: &Checkpoint) -> Result<()> {
        ck.load_params(&self.all_params())
    }
}

/// Bytes of memory the system has available now (`MemAvailable`), where the platform says.
fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Refuses a pixel replay whose full size exceeds its memory budget (`replay_memory_gb`, or
/// the memory available less 4 GB), naming the capacity that fits; a platform that does not
/// report its available memory is not checked without `replay_memory_gb`.
fn check_replay_memory(
    config: &SacConfig,
    replay: &PixelReplay,
    encoder: &ConvEncoder,
) -> Result<()> {
    const RESERVE: u64 = 4_000_000_000;
    let budget = match config.replay_memory_gb {
        Some(gb) => (gb * 1e9) as u64,
        None => match available_memory() {
            Some(bytes) => bytes.saturating_sub(RESERVE),
            None => return Ok(()),
        },
    };
    let precision = config.cache_precision();
    let (k, l) = (config.frame_stack, config.min_episode_steps);
    let per_frame = |p: CachePrecision| {
        pixel_replay::frame_bytes(replay.shape(), encoder.config.conv_feature_width(), p)
    };
    let needed = |capacity: usize, p: CachePrecision| -> u64 {
        (pixel_replay::slots_needed(capacity, k, l) * per_frame(p)) as u64
    };
    if needed(config.replay_capacity, precision) <= budget {
        return Ok(());
    }
    // The largest capacity that fits (needed grows with the capacity).
    let fits = |p: CachePrecision| -> usize {
        let (mut lo, mut hi) = (0usize, config.replay_capacity);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if needed(mid, p) <= budget {
                lo = mid
            } else {
                hi = mid - 1
            }
        }
        lo
    };
    let gb = |b: u64| b as f64 / 1e9;
    let mut msg = format!(
        "{} transitions need {:.2} GB ({} frame slots x {:.3} MB: images, poses{}) but {:.2} GB is available for the replay buffer (replay_memory_gb, else the available memory less 4 GB): a replay_capacity of at most {} fits",
        config.replay_capacity,
        gb(needed(config.replay_capacity, precision)),
        pixel_replay::slots_needed(config.replay_capacity, k, l),
        per_frame(precision) as f64 / 1e6,
        match precision {
            CachePrecision::None => String::new(),
            p => format!(", {p:?} convolution features").to_lowercase(),
        },
        gb(budget),
        fits(precision),
    );
    if precision == CachePrecision::F32 {
        msg += &format!(" ({} with conv_cache f16)", fits(CachePrecision::F16));
    }
    if l == 1 {
        msg += "; set min_episode_steps to the episode length to need fewer frame slots";
    }
    Err(Error::invalid("sac config", "replay_capacity", msg))
}

/// Errors for frames whose buffers do not match their shape.
fn check_frames(frames: &Frames<'_>, what: &str) -> Result<()> {
    let [b, k, v, h, w] = frames.shape;
    if frames.images.len() != b * k * v * h * w * 3 {
        return Err(Error::invalid(
            what,
            "observation images",
            format!(
                "{} bytes, expected B*K*V*H*W*3 = {}",
                frames.images.len(),
                b * k * v * h * w * 3
            ),
        ));
    }
    if frames.poses.len() != b * k * v * 16 {
        return Err(Error::invalid(
            what,
            "observation poses",
            format!(
                "{} values, expected B*K*V*16 = {}",
                frames.poses.len(),
                b * k * v * 16
            ),
        ));
    }
    Ok(())
}

impl Agent for SacAgent {
    fn name(&self) -> &str {
        "sac"
    }

    /// observation [B, O] (or frames [B, K, V, H, W] in the pixel modes) -> action [B, A] in
    /// [-1, 1]: uniformly random during the initial random steps, else `tanh(mu)`
    /// (deterministic) or a sample of the policy.
    fn act(&mut self, observation: &Observation<'_>, deterministic: bool) -> Result<Tensor> {
        let (o, a) = (self.config.obs_dim(), self.config.action_dim);
        let obs = match observation {
            Observation::Vector(t) => {
                if self.encoders.is_some() {
                    return Err(Error::invalid(
                        "sac act",
                        "observation",
                        format!(
                            "vectors, but this agent (encoder_mode {:?}) takes frames",
                            self.config.encoder_mode
                        ),
                    ));
                }
                if t.rank() != 2 || t.shape()[1] != o {
                    return Err(Error::invalid(
                        "sac act",
                        "observation",
                        format!(
                            "shape {:?}, expected [B, {o}] (frame_stack x frame_dim)",
                            t.shape()
                        ),
                    ));
                }
                (*t).clone()
            }
            Observation::Frames(f) => self.actor_features(f)?,
        };
        let b = obs.shape()[0];
        if deterministic {
            let g = Graph::no_grad();
            return Ok(self.policy(&g, &g.constant(obs), None).mu.value().clone());
        }
        let mut rng = self.rng(STREAM_ACT, self.acts);
        self.acts += 1;
        if self.observed < self.config.initial_random_steps as u64 {
            return Ok(rng.uniform_tensor(&[b, a], -1.0, 1.0));
        }
        let noise = rng.normal_tensor(&[b, a], 0.0, 1.0);
        let g = Graph::no_grad();
        Ok(self
            .policy(&g, &g.constant(obs), Some(&noise))
            .pi
            .value()
            .clone())
    }

    fn observe(&mut self, t: &Transition<'_>) -> Result<()> {
        let (o, a) = (self.config.obs_dim(), self.config.action_dim);
        if t.action.len() != a {
            return Err(Error::invalid(
                "sac observe",
                "action",
                format!("width {}, expected {a}", t.action.len()),
            ));
        }
        match (&mut self.replay, &t.observation, &t.next_observation) {
            (Replay::Vectors(r), Observation::Vector(obs), Observation::Vector(next)) => {
                for (what, x) in [("observation", obs), ("next_observation", next)] {
                    if x.shape() != [1, o] && x.shape() != [o] {
                        return Err(Error::invalid(
                            "sac observe",
                            what,
                            format!(
                                "shape {:?}, expected [{o}] (frame_stack x frame_dim)",
                                x.shape()
                            ),
                        ));
                    }
                }
                let (obs, next, d) = (obs.data(), next.data(), self.config.frame_dim);
                if obs[d..] != next[..o - d] {
                    return Err(Error::invalid(
                        "sac observe",
                        "next_observation",
                        "not the observation shifted by one frame (stack frames with FrameStack)",
                    ));
                }
                r.add(obs, t.action, t.reward, next, t.terminal);
            }
            (Replay::Frames(r), Observation::Frames(obs), Observation::Frames(next)) => {
                let s = r.shape();
                let want = [1, self.config.frame_stack, s.views, s.height, s.width];
                for (what, f) in [("observation", obs), ("next_observation", next)] {
                    if f.shape != want {
                        return Err(Error::invalid(
                            "sac observe",
                            what,
                            format!("frames of shape {:?}, expected {want:?}", f.shape),
                        ));
                    }
                    check_frames(f, "sac observe")?;
                }
                r.add(
                    obs.images,
                    obs.poses,
                    t.action,
                    t.reward,
                    next.images,
                    next.poses,
                    t.terminal,
                )?;
            }
            _ => {
                let want = if self.encoders.is_some() {
                    "frames"
                } else {
                    "vectors"
                };
                return Err(Error::invalid(
                    "sac observe",
                    "observation",
                    format!(
                        "expected {want} (encoder_mode {:?}) for both observations",
                        self.config.encoder_mode
                    ),
                ));
            }
        }
        self.observed += 1;
        Ok(())
    }

    fn updates_due(&self) -> usize {
        SacAgent::updates_due(self)
    }

    /// `{"config": SacConfig, "alpha", "updates", "observed", "replay_len"}`.
    fn info(&self) -> serde_json::Value {
        serde_json::json!({
            // Through the text form: f32 fields keep their shortest decimal form (0.001, not
            // 0.0010000000474974513 as an f64 value would).
            "config": serde_json::from_str::<serde_json::Value>(&self.config.to_json()).expect("config serialises"),
            "alpha": self.alpha(), "updates": self.updates, "observed": self.observed, "replay_len": self.replay.len(),
            "replay": self.replay_info(),
        })
    }

    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        self.state().0
    }

    fn update(&mut self) -> Result<BTreeMap<String, f32>> {
        if self.replay.is_empty() {
            return Err(Error::invalid(
                "sac update",
                "replay buffer",
                "empty: observe transitions first",
            ));
        }
        let (b, a) = (self.config.batch_size, self.config.action_dim);
        let mut rng = self.rng(STREAM_UPDATE, self.updates);
        enum Sampled {
            Vectors(Batch),
            Frames(PixelBatch),
            Conv(ConvBatch),
        }
        // The same draws in the same order for every buffer: the batch, then the noise.
        let batch = match &self.replay {
            Replay::Vectors(r) => Sampled::Vectors(r.sample(b, &mut rng)),
            Replay::Frames(r) => {
                let indices = r.sample_indices(b, &mut rng);
                match r.gather_conv(&indices) {
                    Some(c) => Sampled::Conv(c),
                    None => Sampled::Frames(r.gather(&indices)),
                }
            }
        };
        let noise_next = rng.normal_tensor(&[b, a], 0.0, 1.0);
        let noise = rng.normal_tensor(&[b, a], 0.0, 1.0);
        match batch {
            Sampled::Vectors(v) => Ok(self.update_with(&v, &noise_next, &noise)),
            Sampled::Frames(f) => Ok(self.update_with_frames(&f, &noise_next, &noise)),
            Sampled::Conv(c) => self.update_with_conv(c, &noise_next, &noise),
        }
    }

    fn save(&self, path: &Path) -> Result<()> {
        let (tensors, meta, bytes) = self.state();
        checkpoint::save_with_bytes(path, &tensors, &bytes, &meta)
    }

    fn load(&mut self, path: &Path) -> Result<()> {
        let ck = Checkpoint::load(path)?;
        let meta = ck.metadata();
        let get = |key: &str| {
            meta.get(key).ok_or_else(|| {
                Error::invalid(path, key, "missing metadata (not a snerl SAC checkpoint?)")
            })
        };
        let format = get("format")?;
        if format != "snerl-sac-v1" {
            return Err(Error::invalid(
                path,
                "format",
                format!("{format:?}, expected \"snerl-sac-v1\""),
            ));
        }
        let saved: SacConfig = serde_json::from_str(get("sac.config")?)
            .map_err(|e| Error::invalid(path, "sac.config", e.to_string()))?;
        if saved != self.config {
            // Name the first differing field: resuming under other settings is not a resume.
            let (s, c) = (
                serde_json::to_value(&saved).unwrap(),
                serde_json::to_value(&self.config).unwrap(),
            );
            let field = c
                .as_object()
                .unwrap()
                .iter()
                .find(|(k, v)| s.get(k.as_str()) != Some(v))
                .map(|(k, v)| format!("{k}: checkpoint has {}, this agent {v}", s[k.as_str()]));
            return Err(Error::invalid(
                path,
                "sac.config",
                field.unwrap_or_else(|| "differs".into()),
            ));
        }
        let counter = |key: &str| -> Result<u64> {
            let v = get(key)?;
            v.parse().map_err(|_| {
                Error::invalid(path, key, format!("{v:?} is not a non-negative integer"))
            })
        };
        let (acts, updates, observed) = (
            counter("sac.acts")?,
            counter("sac.updates")?,
            counter("sac.observed")?,
        );
        self.load_weights(&ck)?;
        self.actor_opt
            .load_state("optim.actor.", |n| ck.get(n), path)?;
        self.critic_opt
            .load_state("optim.critic.", |n| ck.get(n), path)?;
        self.alpha_opt
            .load_state("optim.alpha.", |n| ck.get(n), path)?;
        match &mut self.replay {
            Replay::Vectors(r) => r.load_state("replay.", &ck)?,
            Replay::Frames(r) => r.load_state("replay.", &ck)?,
        }
        (self.acts, self.updates, self.observed) = (acts, updates, observed);
        Ok(())
    }
}
