//! Field heads shipped with the core, found by name through the registry like plugin heads:
//! [`rgb`], the view-dependent colour head every model has; [`declarative`], heads described
//! by data (name, layer sizes, activation, loss), registered at run time, e.g. from Python.

pub mod declarative;
pub mod rgb;

use crate::autograd::{Graph, Var};
use crate::nn::Linear;
use crate::tensor::{Activation, Tensor};

/// A head's linear layers applied after compositing: for each layer in turn `W h + b acc`,
/// from composited hidden activations `h` [R, H] and summed weights `acc` [R, 1] (see
/// [`crate::components::FieldHead::linear_tail`]): `sum_i w_i (W x_i + b) = W sum_i w_i x_i
/// + b acc`, so a chain of affine layers composites exactly.
pub fn project(g: &Graph, layers: &[Linear], hidden: &Var, acc: &Tensor) -> Var {
    let acc = g.constant(acc.clone());
    layers.iter().fold(hidden.clone(), |h, layer| {
        let y = Var::linear(
            &[&h],
            &[&g.param(&layer.weight)],
            None,
            Activation::Identity,
        );
        match &layer.bias {
            Some(b) => y.add(&acc.mul(&g.param(b))),
            None => y,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::declarative::DeclarativeHeadSpec;
    use crate::autograd::Graph;
    use crate::components::FieldHead;
    use crate::rng::Rng;

    /// Compositing the output (`sum_s w_s out_s`) and projecting the composited hidden
    /// activation give the same values and parameter gradients.
    fn tail_matches_per_sample_output(head: &dyn FieldHead) {
        let (r, s, width) = (3, 5, 8);
        let mut rng = Rng::new(4);
        let feature = rng.uniform_tensor(&[r * s, width], -1.0, 1.0);
        let w = rng.uniform_tensor(&[r, s], 0.0, 0.3);
        let composite = |x: &crate::autograd::Var, g: &Graph| {
            let c = x.shape()[1];
            x.reshape(&[r, s, c])
                .mul(&g.constant(w.reshape(&[r, s, 1])))
                .sum_axis(1, false)
        };
        let run = |tail: bool| {
            head.params().iter().for_each(|p| p.zero_grad());
            let g = Graph::new();
            let f = g.constant(feature.clone());
            let out = if tail {
                let acc = w.sum_axis(1, true);
                head.project(
                    &g,
                    &composite(&head.forward_hidden(&g, &f, None).unwrap(), &g),
                    &acc,
                )
                .unwrap()
            } else {
                composite(&head.forward(&g, &f, None).unwrap(), &g)
            };
            let loss = out.mul(&out).sum();
            g.backward(&loss);
            (
                out.value().to_vec(),
                head.params()
                    .iter()
                    .map(|p| p.grad().unwrap().to_vec())
                    .collect::<Vec<_>>(),
            )
        };
        let ((a, ga), (b, gb)) = (run(false), run(true));
        let close = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + x.abs()))
        };
        assert!(close(&a, &b), "{a:?} vs {b:?}");
        for (x, y) in ga.iter().zip(&gb) {
            assert!(close(x, y), "{x:?} vs {y:?}");
        }
    }

    #[test]
    fn linear_tails_are_exact() {
        let mut rng = Rng::new(1);
        let spec = DeclarativeHeadSpec {
            hidden: vec![6],
            input_dim: 8,
            ..DeclarativeHeadSpec::new("t", 4)
        };
        let decl = spec.build(&mut rng).unwrap();
        assert_eq!(
            decl.linear_tail(),
            Some(6),
            "ReLU hidden layer: the output layer runs per ray"
        );
        assert!(!decl.tail_is_input());
        tail_matches_per_sample_output(&decl);
        // Affine throughout (two hidden layers, no activation): every layer runs per ray.
        let affine = DeclarativeHeadSpec {
            hidden: vec![6, 5],
            input_dim: 8,
            activation: super::declarative::HeadActivation::None,
            ..DeclarativeHeadSpec::new("a", 4)
        };
        let affine = affine.build(&mut rng).unwrap();
        assert_eq!(
            (affine.linear_tail(), affine.tail_is_input()),
            (Some(8), true)
        );
        tail_matches_per_sample_output(&affine);
        // An output activation is not linear: no tail.
        let sig = DeclarativeHeadSpec {
            hidden: vec![6],
            input_dim: 8,
            output_activation: super::declarative::HeadActivation::Sigmoid,
            ..DeclarativeHeadSpec::new("s", 3)
        };
        assert_eq!(sig.build(&mut rng).unwrap().linear_tail(), None);
    }
}
