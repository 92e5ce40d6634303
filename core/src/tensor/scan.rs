//! Cumulative sums and products along an axis (volume rendering's transmittance is an
//! exclusive cumulative product), with the kernels their gradients need.

use super::{GpuLineOp, Tensor};
use crate::shape::{self, split_at_axis};

/// Runs `f` over every 1-D slice along `axis`: `f(src_slice_iter_positions)`, where a slice is
/// `len` elements spaced `inner` apart.
fn for_each_line(shape: &[usize], axis: usize, mut f: impl FnMut(&dyn Fn(usize) -> usize, usize)) {
    let (outer, len, inner) = split_at_axis(shape, axis);
    for o in 0..outer {
        for i in 0..inner {
            let base = o * len * inner + i;
            f(&|l| base + l * inner, len);
        }
    }
}

impl Tensor {
    /// Inclusive cumulative sum along `axis`.
    pub fn cumsum(&self, axis: isize) -> Tensor {
        self.scan(axis, GpuLineOp::Cumsum, false, 0.0, |acc, v| acc + v)
    }

    /// Inclusive cumulative sum along `axis`, from the end (the gradient of [`Tensor::cumsum`]).
    pub fn cumsum_reverse(&self, axis: isize) -> Tensor {
        self.scan(axis, GpuLineOp::CumsumReverse, true, 0.0, |acc, v| acc + v)
    }

    /// Inclusive cumulative product along `axis`.
    pub fn cumprod(&self, axis: isize) -> Tensor {
        self.scan(axis, GpuLineOp::Cumprod, false, 1.0, |acc, v| acc * v)
    }

    /// The scan `op` from `init` along `axis` (`gpu_op`: the same on the GPU).
    fn scan(
        &self,
        axis: isize,
        gpu_op: GpuLineOp,
        reverse: bool,
        init: f32,
        op: impl Fn(f32, f32) -> f32,
    ) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        if let Some(t) = self.on_gpu_along(gpu_op, ax, None, self.shape()) {
            return t;
        }
        let x = self.data();
        let mut out = vec![0.0; x.len()];
        for_each_line(self.shape(), ax, |at, len| {
            let mut acc = init;
            for k in 0..len {
                let l = if reverse { len - 1 - k } else { k };
                acc = op(acc, x[at(l)]);
                out[at(l)] = acc;
            }
        });
        Tensor::from_vec(out, self.shape())
    }

    /// Gradient of `y = self.cumprod(axis)` given `grad` (of `y`): exact also where elements
    /// are zero, by recomputing products that skip element `i` instead of dividing by it.
    pub fn cumprod_backward(&self, axis: isize, grad: &Tensor) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        let op = GpuLineOp::CumprodBackward;
        if let Some(t) = self.on_gpu_along(op, ax, Some(grad), self.shape()) {
            return t;
        }
        let (x, g) = (self.data(), grad.data());
        let mut out = vec![0.0; x.len()];
        for_each_line(self.shape(), ax, |at, len| {
            // d y_j / d x_i = prod_{k<=j, k!=i} x_k for j >= i.
            // prefix(i) = prod_{k<i} x_k; then walk j from i on, multiplying x_k for k > i.
            let mut prefix = 1.0f32;
            for i in 0..len {
                let mut run = prefix;
                let mut total = g[at(i)] * run;
                for j in i + 1..len {
                    run *= x[at(j)];
                    total += g[at(j)] * run;
                }
                out[at(i)] = total;
                prefix *= x[at(i)];
            }
        });
        Tensor::from_vec(out, self.shape())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scans_along_axes() {
        let t = Tensor::from_vec(vec![1., 2., 3., 4., 5., 6.], &[2, 3]);
        assert_eq!(t.cumsum(1).data(), &[1., 3., 6., 4., 9., 15.]);
        assert_eq!(t.cumsum(0).data(), &[1., 2., 3., 5., 7., 9.]);
        assert_eq!(t.cumprod(1).data(), &[1., 2., 6., 4., 20., 120.]);
        assert_eq!(t.cumsum_reverse(1).data(), &[6., 5., 3., 15., 11., 6.]);
    }

    #[test]
    fn cumprod_gradient_with_a_zero() {
        let x = Tensor::from_vec(vec![2., 0., 3.], &[3]);
        let g = Tensor::ones(&[3]);
        // y = [2, 0, 0]; dy/dx0 = 1 + 0 + 0, dy/dx1 = 2 + 2*3, dy/dx2 = 0
        assert_eq!(x.cumprod_backward(0, &g).data(), &[1., 8., 0.]);
    }
}
