//! Reductions.

use crate::autograd::Var;
use crate::shape;
use crate::tensor::Tensor;

/// Expands a reduced gradient back over the reduced axis (as if keepdim) and broadcasts it.
fn expand_over_axis(g: &Tensor, full: &[usize], axis: usize) -> Tensor {
    let mut keep = full.to_vec();
    keep[axis] = 1;
    g.reshape(&keep).broadcast_to(full)
}

impl Var {
    /// Sum over `axis` (kept with size 1 when `keepdim`).
    pub fn sum_axis(&self, axis: isize, keepdim: bool) -> Var {
        let full = self.shape().to_vec();
        let ax = shape::axis(axis, full.len());
        self.graph
            .record(self.value.sum_axis(axis, keepdim), &[self], move |g, _| {
                vec![Some(expand_over_axis(g, &full, ax))]
            })
    }

    /// Mean over `axis`.
    pub fn mean_axis(&self, axis: isize, keepdim: bool) -> Var {
        let n = self.value.dim(axis) as f32;
        self.sum_axis(axis, keepdim).mul_scalar(1.0 / n)
    }

    /// Maximum over `axis`; the gradient goes to the first maximal element of each slice.
    pub fn max_axis(&self, axis: isize, keepdim: bool) -> Var {
        let full = self.shape().to_vec();
        let ax = shape::axis(axis, full.len());
        let (y, arg) = self.value.max_axis(axis, keepdim);
        self.graph.record(y, &[self], move |g, _| {
            let mut idx_shape = full.clone();
            idx_shape[ax] = 1;
            vec![Some(g.reshape(&idx_shape).scatter_add(&full, ax, &arg))]
        })
    }

    /// Sum of all elements (a scalar).
    pub fn sum(&self) -> Var {
        let full = self.shape().to_vec();
        self.graph
            .record(self.value.sum_all(), &[self], move |g, _| {
                // On the gradient's device: no read back of the scalar.
                vec![Some(g.reshape(&vec![1; full.len()]).broadcast_to(&full))]
            })
    }

    /// Mean of all elements (a scalar).
    pub fn mean(&self) -> Var {
        let n = self.value.numel() as f32;
        self.sum().mul_scalar(1.0 / n)
    }
}
