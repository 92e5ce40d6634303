//! Target networks that trail their source (SAC's critic targets, CURL's and DrQ's momentum
//! encoders).

use crate::autograd::Param;

/// `target <- tau source + (1 - tau) target`, parameter by parameter (a Polyak average).
pub fn polyak(source: &[Param], target: &[Param], tau: f32) {
    let keep = (1.0 - tau as f64) as f32;
    for (p, t) in source.iter().zip(target) {
        t.set_value(p.value().mul_scalar(tau).add(&t.value().mul_scalar(keep)));
    }
}
