//! Custom ops: a public way to record a node whose backward rule is supplied by the caller.
//!
//! The plugin host uses this to wrap a dynamic plugin's forward/backward (which run in the
//! plugin's own copy of the engine) as one node of the host's graph.

use super::graph::{Graph, Var};
use crate::tensor::Tensor;

/// A custom backward rule: `(output gradient, which parents need a gradient)` -> one gradient
/// per parent, in parent order (`None` where not needed or not defined). Each returned
/// gradient must have its parent's shape.
pub type CustomBackward = Box<dyn FnOnce(&Tensor, &[bool]) -> Vec<Option<Tensor>>>;

impl Graph {
    /// Records `value` as the result of an op on `parents` with the given backward rule.
    /// Nothing is recorded (and `backward` is dropped unused) when the graph does not record
    /// or no parent is tracked: the result is then a constant.
    pub fn custom(
        &self,
        parents: &[&Var],
        value: Tensor,
        backward: impl FnOnce(&Tensor, &[bool]) -> Vec<Option<Tensor>> + 'static,
    ) -> Var {
        let parent_shapes: Vec<Vec<usize>> = parents.iter().map(|p| p.shape().to_vec()).collect();
        // Check the caller's gradients here: a wrong shape would otherwise surface far away.
        self.record(value, parents, move |g, needs| {
            let grads = backward(g, needs);
            assert_eq!(
                grads.len(),
                parent_shapes.len(),
                "custom op backward returned {} gradients for {} parents",
                grads.len(),
                parent_shapes.len()
            );
            for (i, (gr, shape)) in grads.iter().zip(&parent_shapes).enumerate() {
                if let Some(gr) = gr {
                    assert_eq!(
                        gr.shape(),
                        shape.as_slice(),
                        "custom op backward: gradient of parent {i} has the wrong shape"
                    );
                }
            }
            grads
        })
    }
}

impl Var {
    /// [`Graph::custom`] on the graph of the first parent (`parents` must not be empty).
    pub fn custom(
        parents: &[&Var],
        value: Tensor,
        backward: impl FnOnce(&Tensor, &[bool]) -> Vec<Option<Tensor>> + 'static,
    ) -> Var {
        let first = parents
            .first()
            .expect("Var::custom needs at least one parent");
        first.graph().clone().custom(parents, value, backward)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn custom_op_gradient_reaches_parents() {
        let g = Graph::new();
        let x = g.input(Tensor::from_vec(vec![1.0, 2.0], &[2]));
        let xv = x.value().clone();
        // y = 3x, written as a custom op.
        let y = Var::custom(&[&x], xv.mul_scalar(3.0), |gr, _| {
            vec![Some(gr.mul_scalar(3.0))]
        });
        let grads = g.backward(&y.sum());
        assert_eq!(grads.get(&x).unwrap().data(), &[3.0, 3.0]);
    }

    #[test]
    fn custom_op_on_constants_records_nothing() {
        let g = Graph::new();
        let c = g.constant(Tensor::ones(&[1]));
        let y = g.custom(&[&c], Tensor::ones(&[1]), |_, _| unreachable!());
        assert!(!y.is_tracked());
    }
}
