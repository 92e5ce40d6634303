//! Reductions over an axis, and summing a broadcast gradient back to an operand's shape.

use rayon::prelude::*;

use super::{GpuLineOp, Tensor, PARALLEL_THRESHOLD};
use crate::shape::{self, split_at_axis};

impl Tensor {
    /// Sum over `axis`; the axis is kept with size 1 when `keepdim`.
    pub fn sum_axis(&self, axis: isize, keepdim: bool) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        let out_shape = reduced_shape(self.shape(), ax, keepdim);
        if let Some(t) = self.on_gpu_along(GpuLineOp::Sum, ax, None, &out_shape) {
            return t;
        }
        let (outer, len, inner) = split_at_axis(self.shape(), ax);
        let x = self.data();
        let mut out = vec![0.0f32; outer * inner];
        let reduce_block = |o: usize, dst: &mut [f32]| {
            let base = o * len * inner;
            for l in 0..len {
                let row = &x[base + l * inner..base + (l + 1) * inner];
                dst.iter_mut().zip(row).for_each(|(d, &v)| *d += v);
            }
        };
        if self.numel() >= PARALLEL_THRESHOLD && outer > 1 {
            out.par_chunks_mut(inner)
                .enumerate()
                .for_each(|(o, d)| reduce_block(o, d));
        } else {
            out.chunks_mut(inner)
                .enumerate()
                .for_each(|(o, d)| reduce_block(o, d));
        }
        Tensor::from_vec(out, &out_shape)
    }

    /// Mean over `axis`.
    pub fn mean_axis(&self, axis: isize, keepdim: bool) -> Tensor {
        let n = self.dim(axis) as f32;
        self.sum_axis(axis, keepdim).mul_scalar(1.0 / n)
    }

    /// Maximum over `axis`, and the index of the (first) maximum of each slice.
    pub fn max_axis(&self, axis: isize, keepdim: bool) -> (Tensor, Vec<usize>) {
        let ax = shape::axis(axis, self.rank());
        let out_shape = reduced_shape(self.shape(), ax, keepdim);
        if let Some(max) = self.on_gpu_along(GpuLineOp::Max, ax, None, &out_shape) {
            // The indices are the gradient's scatter targets, which the host builds.
            let arg = self.on_gpu_along(GpuLineOp::Argmax, ax, None, &out_shape);
            let arg = arg.expect("on the gpu").to_vec();
            return (max, arg.iter().map(|&a| a as usize).collect());
        }
        let (outer, len, inner) = split_at_axis(self.shape(), ax);
        let x = self.data();
        let mut out = vec![f32::NEG_INFINITY; outer * inner];
        let mut arg = vec![0usize; outer * inner];
        for o in 0..outer {
            for l in 0..len {
                for i in 0..inner {
                    let v = x[(o * len + l) * inner + i];
                    let k = o * inner + i;
                    if v > out[k] || (l == 0) {
                        out[k] = v;
                        arg[k] = l;
                    }
                }
            }
        }
        (Tensor::from_vec(out, &out_shape), arg)
    }

    /// Sum of all elements, as a scalar (accumulated in f64 so large sums stay accurate; on
    /// a GPU in f32, in blocks of [`SUM_BLOCK`] whose sums are then added).
    pub fn sum_all(&self) -> Tensor {
        if self.device() != crate::Device::Cpu {
            let blocks = self.numel().div_ceil(SUM_BLOCK).max(1);
            let padded = self
                .reshape(&[self.numel()])
                .pad_slice(&[blocks * SUM_BLOCK], 0, 0);
            let partials = padded.reshape(&[blocks, SUM_BLOCK]).sum_axis(1, false);
            return partials.sum_axis(0, false);
        }
        let x = self.data();
        let s: f64 = if x.len() >= PARALLEL_THRESHOLD {
            // Partial sums in chunk order: the same result whatever the thread scheduling.
            let partials: Vec<f64> = x
                .par_chunks(1 << 14)
                .map(|c| c.iter().map(|&v| v as f64).sum::<f64>())
                .collect();
            partials.iter().sum()
        } else {
            x.iter().map(|&v| v as f64).sum()
        };
        Tensor::scalar(s as f32)
    }

    /// Mean of all elements, as a scalar.
    pub fn mean_all(&self) -> Tensor {
        self.sum_all().mul_scalar(1.0 / self.numel() as f32)
    }

    /// Sums a tensor of a broadcast shape back to `target` (the rule for gradients of
    /// broadcasting ops). `target` must broadcast to `self.shape()`.
    pub fn sum_to_shape(&self, target: &[usize]) -> Tensor {
        if self.shape() == target {
            return self.clone();
        }
        let mut t = self.clone();
        // Leading axes that `target` lacks are summed away.
        while t.rank() > target.len() {
            t = t.sum_axis(0, false);
        }
        for (ax, &d) in target.iter().enumerate() {
            if d == 1 && t.shape()[ax] != 1 {
                t = t.sum_axis(ax as isize, true);
            }
        }
        assert_eq!(
            t.shape(),
            target,
            "cannot sum shape {:?} to {target:?}",
            self.shape()
        );
        t
    }
}

/// Elements a GPU thread sums in [`Tensor::sum_all`]'s first pass.
const SUM_BLOCK: usize = 4096;

/// `shape` with `axis` removed, or set to 1 when `keepdim`.
pub(crate) fn reduced_shape(shape: &[usize], axis: usize, keepdim: bool) -> Vec<usize> {
    let mut s = shape.to_vec();
    if keepdim {
        s[axis] = 1;
    } else {
        s.remove(axis);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reductions_over_each_axis() {
        let t = Tensor::from_vec((0..6).map(|i| i as f32).collect(), &[2, 3]);
        assert_eq!(t.sum_axis(0, false).data(), &[3., 5., 7.]);
        assert_eq!(t.sum_axis(1, true).shape(), &[2, 1]);
        assert_eq!(t.sum_axis(-1, false).data(), &[3., 12.]);
        let (m, arg) = t.max_axis(1, false);
        assert_eq!((m.data(), arg), (&[2., 5.][..], vec![2, 2]));
        assert_eq!(t.sum_all().item(), 15.0);
    }

    #[test]
    fn sum_to_shape_undoes_broadcast() {
        let g = Tensor::ones(&[4, 2, 3]);
        assert_eq!(g.sum_to_shape(&[3]).data(), &[8., 8., 8.]);
        assert_eq!(g.sum_to_shape(&[2, 1]).data(), &[12., 12.]);
    }
}
