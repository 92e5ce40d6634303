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
use snerl_core::checkpoint::{self, Checkpoint};
use snerl_core::components::Agent;
use snerl_core::nn::{Init, Mlp, MlpConfig, Module};
use snerl_core::optim::{Adam, AdamConfig};
use snerl_core::tensor::Activation;
use snerl_core::{Error, Graph, Param, Result, Rng, Tensor, Var};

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
    /// Times the environment loop repeats each action (reference: 5). Applied by the
    /// environment loop (`snerl.rl`), not the agent: the agent sees one transition per action.
    pub action_repeat: usize,
    /// Seed of every random draw of the agent (initial weights, exploration, sampling).
    pub seed: u64,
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
            action_repeat: 5,
            seed: 0,
        }
    }
}

impl SacConfig {
    /// Parses a JSON object (unknown fields are an error naming them); `source` names where
    /// it came from in errors.
    pub fn from_json(json: &str, source: &str) -> Result<SacConfig> {
        let c: SacConfig = serde_json::from_str(json).map_err(|e| Error::invalid(source, "sac config", e.to_string()))?;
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
            ("critic_target_update_every", self.critic_target_update_every),
            ("actor_update_every", self.actor_update_every),
            ("action_repeat", self.action_repeat),
        ];
        for (field, v) in positive {
            if v == 0 {
                return bad(field, "expected >= 1, got 0".into());
            }
        }
        if self.hidden.contains(&0) {
            return bad("hidden", format!("expected widths >= 1, got {:?}", self.hidden));
        }
        if !(self.log_std_min < self.log_std_max) {
            return bad("log_std_min", format!("expected log_std_min < log_std_max, got {} and {}", self.log_std_min, self.log_std_max));
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau", format!("expected 0 <= tau <= 1, got {}", self.tau));
        }
        if !(0.0..=1.0).contains(&self.discount) {
            return bad("discount", format!("expected 0 <= discount <= 1, got {}", self.discount));
        }
        if !(self.init_temperature > 0.0) {
            return bad("init_temperature", format!("expected > 0, got {}", self.init_temperature));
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
        self.q1.params().into_iter().chain(self.q2.params()).collect()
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
    pub replay: ReplayBuffer,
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
    let enter = |p: &Param| if trainable { g.param(p) } else { g.constant(p.value()) };
    let last = mlp.layers.len() - 1;
    mlp.layers.iter().enumerate().fold(x.clone(), |h, (i, layer)| {
        let w = enter(&layer.weight);
        let b = layer.bias.as_ref().map(enter);
        let act = if i == last { Activation::Identity } else { Activation::Relu };
        Var::linear(&[&h], &[&w], b.as_ref(), act)
    })
}

/// Elementwise `min(a, b)` with torch's gradient (all of it to the smaller input). The
/// selection mask is a constant, so the value is exactly the smaller one.
fn minimum(a: &Var, b: &Var) -> Var {
    let g = a.graph();
    let take_a = a.value().zip_with(b.value(), |x, y| if x <= y { 1.0 } else { 0.0 });
    let take_b = take_a.map(|m| 1.0 - m);
    a.mul(&g.constant(take_a)).add(&b.mul(&g.constant(take_b)))
}

impl SacAgent {
    /// A fresh agent: orthogonally initialised networks (biases zero, as the reference's
    /// `weight_init`), targets copied from the critics, `log_alpha = ln(init_temperature)`.
    pub fn new(config: SacConfig) -> Result<SacAgent> {
        config.validate("sac config")?;
        let (o, a) = (config.obs_dim(), config.action_dim);
        let mut rng = Rng::new(config.seed).fork(STREAM_INIT);
        let orth = Init::Orthogonal { gain: 1.0 };
        let sizes = |d_in: usize, d_out: usize| -> Vec<usize> {
            std::iter::once(d_in).chain(config.hidden.iter().copied()).chain(std::iter::once(d_out)).collect()
        };
        let actor = MlpConfig::new(&sizes(o, 2 * a)).with_init(orth, orth).init("actor.trunk", &mut rng);
        let q = MlpConfig::new(&sizes(o + a, 1)).with_init(orth, orth);
        let critic = Critic { q1: q.init("critic.q1", &mut rng), q2: q.init("critic.q2", &mut rng) };
        let copy = |m: &Mlp, name: &str| -> Mlp {
            let mut t = m.clone();
            for (i, layer) in t.layers.iter_mut().enumerate() {
                layer.weight = Param::new(format!("critic_target.{name}.layers.{i}.weight"), layer.weight.value());
                layer.bias = layer.bias.as_ref().map(|b| Param::new(format!("critic_target.{name}.layers.{i}.bias"), b.value()));
            }
            t
        };
        let critic_target = Critic { q1: copy(&critic.q1, "q1"), q2: copy(&critic.q2, "q2") };
        let log_alpha = Param::new("log_alpha", Tensor::from_vec(vec![config.init_temperature.ln()], &[1]));
        let adam = |lr: f32, beta1: f32| AdamConfig::adam(lr).with_betas(beta1, 0.999);
        let actor_opt = Adam::new(actor.params(), adam(config.actor_lr, config.actor_beta1));
        let critic_opt = Adam::new(critic.params(), adam(config.critic_lr, config.critic_beta1));
        let alpha_opt = Adam::new(vec![log_alpha.clone()], adam(config.alpha_lr, config.alpha_beta1));
        let replay = ReplayBuffer::new(config.replay_capacity, config.frame_stack, config.frame_dim, a);
        Ok(SacAgent { config, actor, critic, critic_target, log_alpha, actor_opt, critic_opt, alpha_opt, replay, acts: 0, updates: 0, observed: 0 })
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
        let log_std = out.slice(1, a, 2 * a).tanh().add_scalar(1.0).mul_scalar(0.5 * (c.log_std_max - c.log_std_min)).add_scalar(c.log_std_min);
        let noise = noise.cloned().unwrap_or_else(|| Tensor::zeros(mu.shape()));
        let pi = mu.add(&g.constant(noise.clone()).mul(&log_std.exp()));
        // Gaussian log-density of pi: sum(-eps^2 / 2 - log_std) - (A/2) log(2 pi).
        let half_sq = g.constant(noise.map(|e| -0.5 * e * e));
        let log_2pi = (2.0 * std::f64::consts::PI).ln() as f32;
        let log_pi = half_sq.sub(&log_std).sum_axis(-1, true).add_scalar(-0.5 * log_2pi * a as f32);
        let (mu, pi) = (mu.tanh(), pi.tanh());
        let correction = pi.pow(2.0).rsub_scalar(1.0).relu().add_scalar(1e-6).log().sum_axis(-1, true);
        PolicyOutput { mu, pi, log_pi: log_pi.sub(&correction), log_std }
    }

    /// (Q1, Q2) [B, 1] of a critic at obs [B, O] and action [B, A].
    pub fn q_values(g: &Graph, critic: &Critic, obs: &Var, action: &Var, trainable: bool) -> (Var, Var) {
        let x = Var::concat(&[obs, action], 1);
        (mlp_forward(g, &critic.q1, &x, trainable), mlp_forward(g, &critic.q2, &x, trainable))
    }

    /// The critic's regression target [B, 1], without gradient; `noise_next` [B, A] samples
    /// the next action.
    pub fn critic_target_values(&self, batch: &Batch, noise_next: &Tensor) -> Tensor {
        let g = Graph::no_grad();
        let next_obs = g.constant(batch.next_obs.clone());
        let p = self.policy(&g, &next_obs, Some(noise_next));
        let (t1, t2) = Self::q_values(&g, &self.critic_target, &next_obs, &p.pi, false);
        let alpha = g.constant(Tensor::scalar(self.alpha()));
        let target_v = minimum(&t1, &t2).sub(&alpha.mul(&p.log_pi));
        let not_done = g.constant(batch.not_done.clone());
        g.constant(batch.reward.clone()).add(&not_done.mul(&target_v).mul_scalar(self.config.discount)).value().clone()
    }

    /// The critic loss (a scalar) and Q1 [B, 1] on `g`, against `target_q` [B, 1].
    pub fn critic_loss(&self, g: &Graph, batch: &Batch, target_q: &Tensor) -> (Var, Var) {
        let (obs, action) = (g.constant(batch.obs.clone()), g.constant(batch.action.clone()));
        let (q1, q2) = Self::q_values(g, &self.critic, &obs, &action, true);
        let t = g.constant(target_q.clone());
        (q1.mse(&t).add(&q2.mse(&t)), q1)
    }

    /// The actor loss (a scalar) on `g` with the critics held fixed, and the policy output
    /// (its `log_pi` feeds the temperature loss); `noise` [B, A].
    pub fn actor_loss(&self, g: &Graph, obs: &Tensor, noise: &Tensor) -> (Var, PolicyOutput) {
        let obs = g.constant(obs.clone());
        let p = self.policy(g, &obs, Some(noise));
        let (q1, q2) = Self::q_values(g, &self.critic, &obs, &p.pi, false);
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

    /// `target <- tau critic + (1 - tau) target`, every parameter.
    pub fn soft_update_targets(&self) {
        let tau = self.config.tau;
        let keep = (1.0 - tau as f64) as f32;
        for (p, t) in self.critic.params().iter().zip(self.critic_target.params()) {
            let new = p.value().zip_with(&t.value(), |p, t| tau * p + keep * t);
            t.set_value(new);
        }
    }

    /// One update on a given batch and noise (the deterministic core of [`SacAgent::update`]).
    // `%` rather than `is_multiple_of`: the workspace's MSRV (1.85) predates it.
    #[allow(clippy::manual_is_multiple_of)]
    pub fn update_with(&mut self, batch: &Batch, noise_next: &Tensor, noise: &Tensor) -> BTreeMap<String, f32> {
        let mut m = BTreeMap::new();
        let target_q = self.critic_target_values(batch, noise_next);
        let g = Graph::new();
        let (loss, q1) = self.critic_loss(&g, batch, &target_q);
        self.critic_opt.zero_grad();
        g.backward(&loss);
        self.critic_opt.step();
        m.insert("critic_loss".into(), loss.item());
        m.insert("q1".into(), q1.value().mean_all().item());
        m.insert("batch_reward".into(), batch.reward.mean_all().item());

        if self.updates % self.config.actor_update_every as u64 == 0 {
            let g = Graph::new();
            let (loss, p) = self.actor_loss(&g, &batch.obs, noise);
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
            let entropy = 0.5 * a * (1.0 + (2.0 * std::f32::consts::PI).ln()) + p.log_std.value().sum_axis(-1, false).mean_all().item();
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

    /// Every tensor of the agent's state, by checkpoint name (parameters, targets, optimiser
    /// moments, replay contents), and the metadata that completes it (counters, config).
    pub fn state(&self) -> (Vec<(String, Tensor)>, HashMap<String, String>) {
        let params: Vec<Param> = self.all_params();
        let mut tensors: Vec<(String, Tensor)> = params.iter().map(|p| (p.name().to_string(), p.value())).collect();
        tensors.extend(self.actor_opt.state_tensors("optim.actor."));
        tensors.extend(self.critic_opt.state_tensors("optim.critic."));
        tensors.extend(self.alpha_opt.state_tensors("optim.alpha."));
        let (replay, mut meta) = self.replay.state("replay.");
        tensors.extend(replay);
        meta.insert("format".into(), "snerl-sac-v1".into());
        meta.insert("sac.config".into(), serde_json::to_string(&self.config).expect("config serialises"));
        meta.insert("sac.acts".into(), self.acts.to_string());
        meta.insert("sac.updates".into(), self.updates.to_string());
        meta.insert("sac.observed".into(), self.observed.to_string());
        (tensors, meta)
    }

    /// Actor, critics, target critics and log alpha.
    pub fn all_params(&self) -> Vec<Param> {
        let mut p = self.actor.params();
        p.extend(self.critic.params());
        p.extend(self.critic_target.params());
        p.push(self.log_alpha.clone());
        p
    }

    /// Sets the networks' weights from a checkpoint-like file (names as [`SacAgent::all_params`]).
    pub fn load_weights(&self, ck: &Checkpoint) -> Result<()> {
        ck.load_params(&self.all_params())
    }
}

impl Agent for SacAgent {
    fn name(&self) -> &str {
        "sac"
    }

    /// observation [B, O] -> action [B, A] in [-1, 1]: uniformly random during the initial
    /// random steps, else `tanh(mu)` (deterministic) or a sample of the policy.
    fn act(&mut self, observation: &Tensor, deterministic: bool) -> Tensor {
        let (o, a) = (self.config.obs_dim(), self.config.action_dim);
        assert!(observation.rank() == 2 && observation.shape()[1] == o, "sac act: observation of shape {:?}, expected [B, {o}] (frame_stack x frame_dim)", observation.shape());
        let b = observation.shape()[0];
        if deterministic {
            let g = Graph::no_grad();
            return self.policy(&g, &g.constant(observation.clone()), None).mu.value().clone();
        }
        let mut rng = self.rng(STREAM_ACT, self.acts);
        self.acts += 1;
        if self.observed < self.config.initial_random_steps as u64 {
            return rng.uniform_tensor(&[b, a], -1.0, 1.0);
        }
        let noise = rng.normal_tensor(&[b, a], 0.0, 1.0);
        let g = Graph::no_grad();
        self.policy(&g, &g.constant(observation.clone()), Some(&noise)).pi.value().clone()
    }

    fn observe(&mut self, observation: &Tensor, action: &Tensor, reward: f32, next_observation: &Tensor, terminal: bool) {
        self.replay.add(observation.data(), action.data(), reward, next_observation.data(), terminal);
        self.observed += 1;
    }

    fn update(&mut self) -> BTreeMap<String, f32> {
        let (b, a) = (self.config.batch_size, self.config.action_dim);
        let mut rng = self.rng(STREAM_UPDATE, self.updates);
        let batch = self.replay.sample(b, &mut rng);
        let noise_next = rng.normal_tensor(&[b, a], 0.0, 1.0);
        let noise = rng.normal_tensor(&[b, a], 0.0, 1.0);
        self.update_with(&batch, &noise_next, &noise)
    }

    fn save(&self, path: &Path) -> Result<()> {
        let (tensors, meta) = self.state();
        checkpoint::save(path, &tensors, &meta)
    }

    fn load(&mut self, path: &Path) -> Result<()> {
        let ck = Checkpoint::load(path)?;
        let meta = ck.metadata();
        let get = |key: &str| meta.get(key).ok_or_else(|| Error::invalid(path, key, "missing metadata (not a snerl SAC checkpoint?)"));
        let format = get("format")?;
        if format != "snerl-sac-v1" {
            return Err(Error::invalid(path, "format", format!("{format:?}, expected \"snerl-sac-v1\"")));
        }
        let saved: SacConfig = serde_json::from_str(get("sac.config")?).map_err(|e| Error::invalid(path, "sac.config", e.to_string()))?;
        if saved != self.config {
            // Name the first differing field: resuming under other settings is not a resume.
            let (s, c) = (serde_json::to_value(&saved).unwrap(), serde_json::to_value(&self.config).unwrap());
            let field = c.as_object().unwrap().iter().find(|(k, v)| s.get(k.as_str()) != Some(v)).map(|(k, v)| format!("{k}: checkpoint has {}, this agent {v}", s[k.as_str()]));
            return Err(Error::invalid(path, "sac.config", field.unwrap_or_else(|| "differs".into())));
        }
        let counter = |key: &str| -> Result<u64> {
            let v = get(key)?;
            v.parse().map_err(|_| Error::invalid(path, key, format!("{v:?} is not a non-negative integer")))
        };
        let (acts, updates, observed) = (counter("sac.acts")?, counter("sac.updates")?, counter("sac.observed")?);
        self.load_weights(&ck)?;
        self.actor_opt.load_state("optim.actor.", |n| ck.get(n), path)?;
        self.critic_opt.load_state("optim.critic.", |n| ck.get(n), path)?;
        self.alpha_opt.load_state("optim.alpha.", |n| ck.get(n), path)?;
        self.replay.load_state("replay.", &ck)?;
        (self.acts, self.updates, self.observed) = (acts, updates, observed);
        Ok(())
    }
}
