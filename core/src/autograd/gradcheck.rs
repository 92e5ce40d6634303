//! Gradient checking against central finite differences.

use super::{Graph, Var};
use crate::tensor::Tensor;

/// Outcome of [`check_gradients`]: the worst error seen, relative to `atol + rtol * |fd|`.
#[derive(Debug)]
pub struct GradCheck {
    /// The largest `|analytic - numeric| / (atol + rtol * |numeric|)`; passing means <= 1.
    pub worst_ratio: f64,
    /// Where it occurred: (input index, element index, analytic, numeric).
    pub worst_at: (usize, usize, f64, f64),
}

/// Compares the gradients of `f(inputs)` (any shape) with central differences of step
/// `eps`. The output is reduced as `sum(out * w)` with fixed pseudo-random weights `w`, so every
/// output element is checked, not just their sum. Loss evaluations are accumulated in f64.
pub fn check_gradients(
    f: impl Fn(&Graph, &[Var]) -> Var,
    inputs: &[Tensor],
    eps: f32,
    atol: f64,
    rtol: f64,
) -> GradCheck {
    let weights_for = |shape: &[usize]| {
        let n: usize = shape.iter().product();
        Tensor::from_vec(
            (0..n)
                .map(|i| 0.5 + ((i * 7919 + 13) % 101) as f32 / 101.0)
                .collect(),
            shape,
        )
    };
    let eval = |values: &[Tensor]| -> f64 {
        let g = Graph::no_grad();
        let vars: Vec<Var> = values.iter().map(|t| g.constant(t.clone())).collect();
        let out = f(&g, &vars);
        let w = weights_for(out.shape());
        out.value()
            .data()
            .iter()
            .zip(w.data())
            .map(|(&o, &w)| o as f64 * w as f64)
            .sum()
    };
    let g = Graph::new();
    let vars: Vec<Var> = inputs.iter().map(|t| g.input(t.clone())).collect();
    let out = f(&g, &vars);
    let w = weights_for(out.shape());
    let grads = g.backward_with(&out, w);
    let mut result = GradCheck {
        worst_ratio: 0.0,
        worst_at: (0, 0, 0.0, 0.0),
    };
    for (i, input) in inputs.iter().enumerate() {
        let analytic = grads
            .get(&vars[i])
            .map(|t| t.to_vec())
            .unwrap_or_else(|| vec![0.0; input.numel()]);
        for e in 0..input.numel() {
            let shifted = |delta: f32| {
                let mut values = inputs.to_vec();
                let mut data = input.to_vec();
                data[e] += delta;
                values[i] = Tensor::from_vec(data, input.shape());
                eval(&values)
            };
            let numeric = (shifted(eps) - shifted(-eps)) / (2.0 * eps as f64);
            let a = analytic[e] as f64;
            let ratio = (a - numeric).abs() / (atol + rtol * numeric.abs());
            if ratio > result.worst_ratio {
                result = GradCheck {
                    worst_ratio: ratio,
                    worst_at: (i, e, a, numeric),
                };
            }
        }
    }
    result
}

/// Panics with the worst mismatch unless [`check_gradients`] passes.
#[track_caller]
pub fn assert_gradients(name: &str, f: impl Fn(&Graph, &[Var]) -> Var, inputs: &[Tensor]) {
    let r = check_gradients(f, inputs, 1e-2, 2e-3, 2e-2);
    assert!(
        r.worst_ratio <= 1.0,
        "{name}: gradient mismatch at input {} element {}: analytic {} vs finite difference {} (ratio {:.2})",
        r.worst_at.0,
        r.worst_at.1,
        r.worst_at.2,
        r.worst_at.3,
        r.worst_ratio
    );
}
