//! Shape and indexing ops.

use crate::autograd::Var;
use crate::shape;
use crate::tensor::Tensor;

impl Var {
    /// Same data, another shape.
    pub fn reshape(&self, shape: &[usize]) -> Var {
        let orig = self.shape().to_vec();
        self.graph
            .record(self.value.reshape(shape), &[self], move |g, _| {
                vec![Some(g.reshape(&orig))]
            })
    }

    /// Reorders axes (output axis `i` is input axis `perm[i]`).
    pub fn permute(&self, perm: &[usize]) -> Var {
        let mut inverse = vec![0; perm.len()];
        perm.iter().enumerate().for_each(|(i, &p)| inverse[p] = i);
        self.graph
            .record(self.value.permute(perm), &[self], move |g, _| {
                vec![Some(g.permute(&inverse))]
            })
    }

    /// Swaps two axes.
    pub fn transpose(&self, a: isize, b: isize) -> Var {
        let (a, b) = (
            shape::axis(a, self.value.rank()),
            shape::axis(b, self.value.rank()),
        );
        let mut perm: Vec<usize> = (0..self.value.rank()).collect();
        perm.swap(a, b);
        self.permute(&perm)
    }

    /// Concatenation along `axis`.
    pub fn concat(vars: &[&Var], axis: isize) -> Var {
        let values: Vec<&Tensor> = vars.iter().map(|v| &v.value).collect();
        let y = Tensor::concat(&values, axis);
        let ax = shape::axis(axis, y.rank());
        let sizes: Vec<usize> = vars.iter().map(|v| v.shape()[ax]).collect();
        vars[0].graph.record(y, vars, move |g, needs| {
            let mut start = 0;
            sizes
                .iter()
                .zip(needs)
                .map(|(&s, &need)| {
                    let part = need.then(|| g.slice(ax as isize, start, start + s));
                    start += s;
                    part
                })
                .collect()
        })
    }

    /// Elements `start..end` along `axis`.
    pub fn slice(&self, axis: isize, start: usize, end: usize) -> Var {
        let full = self.shape().to_vec();
        let ax = shape::axis(axis, full.len());
        self.graph
            .record(self.value.slice(axis, start, end), &[self], move |g, _| {
                vec![Some(g.pad_slice(&full, ax, start))]
            })
    }

    /// Slices `indices` along `axis` (repeats allowed; their gradients add).
    pub fn index_select(&self, axis: isize, indices: &[usize]) -> Var {
        let full = self.shape().to_vec();
        let ax = shape::axis(axis, full.len());
        let idx = indices.to_vec();
        self.graph.record(
            self.value.index_select(axis, indices),
            &[self],
            move |g, _| vec![Some(g.index_add(&full, ax, &idx))],
        )
    }

    /// `torch.gather` along `axis` with `index` of shape `index_shape`.
    pub fn gather(&self, axis: isize, index: &[usize], index_shape: &[usize]) -> Var {
        let full = self.shape().to_vec();
        let ax = shape::axis(axis, full.len());
        let idx = index.to_vec();
        self.graph.record(
            self.value.gather(axis, index, index_shape),
            &[self],
            move |g, _| vec![Some(g.scatter_add(&full, ax, &idx))],
        )
    }

    /// Broadcast to `shape` (materialised).
    pub fn broadcast_to(&self, shape: &[usize]) -> Var {
        let orig = self.shape().to_vec();
        self.graph
            .record(self.value.broadcast_to(shape), &[self], move |g, _| {
                vec![Some(g.sum_to_shape(&orig))]
            })
    }

    /// Inclusive cumulative sum along `axis`.
    pub fn cumsum(&self, axis: isize) -> Var {
        self.graph
            .record(self.value.cumsum(axis), &[self], move |g, _| {
                vec![Some(g.cumsum_reverse(axis))]
            })
    }

    /// Inclusive cumulative product along `axis` (gradient exact also at zeros).
    pub fn cumprod(&self, axis: isize) -> Var {
        let x = self.value.clone();
        self.graph.record(x.cumprod(axis), &[self], move |g, _| {
            vec![Some(x.cumprod_backward(axis, g))]
        })
    }
}
