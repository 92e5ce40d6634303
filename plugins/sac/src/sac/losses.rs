//! SAC's losses, as the reference code computes them (`curl_sac.py`).

use snerl_core::Var;
use snerl_core::{Graph, Param, Tensor};

use super::networks::minimum;

/// The soft TD target `r + not_done * discount * (min(Q1', Q2') - alpha log_pi')` [B, 1], as
/// data (no gradient): `q_next` the target critics at the next observation and the sampled
/// next action, `log_pi_next` that action's log-probability.
pub fn td_target(
    (q1_next, q2_next): (&Var, &Var),
    log_pi_next: &Var,
    alpha: f32,
    reward: &Tensor,
    not_done: &Tensor,
    discount: f32,
) -> Tensor {
    let g = q1_next.graph();
    let alpha = g.constant(Tensor::scalar(alpha).to_device(&reward.device()));
    let target_v = minimum(q1_next, q2_next).sub(&alpha.mul(log_pi_next));
    let not_done = g.constant(not_done.clone());
    g.constant(reward.clone())
        .add(&not_done.mul(&target_v).mul_scalar(discount))
        .value()
        .clone()
}

/// The critic loss `mse(Q1, target) + mse(Q2, target)`.
pub fn critic_loss(q1: &Var, q2: &Var, target: &Tensor) -> Var {
    let t = q1.graph().constant(target.clone());
    q1.mse(&t).add(&q2.mse(&t))
}

/// The actor loss `mean(alpha log_pi - min(Q1, Q2))`, the critics' values at the policy's
/// action (held fixed by the caller).
pub fn actor_loss(alpha: f32, log_pi: &Var, (q1, q2): (&Var, &Var)) -> Var {
    let alpha = log_pi
        .graph()
        .constant(Tensor::scalar(alpha).to_device(&log_pi.value().device()));
    alpha.mul(log_pi).sub(&minimum(q1, q2)).mean()
}

/// The temperature loss `mean(exp(log_alpha) (-log_pi - target_entropy))`; `log_pi` [B, 1]
/// is data.
pub fn alpha_loss(g: &Graph, log_alpha: &Param, log_pi: &Tensor, target_entropy: f32) -> Var {
    let weight = g.constant(log_pi.neg().add_scalar(-target_entropy));
    g.param(log_alpha).exp().mul(&weight).mean()
}
