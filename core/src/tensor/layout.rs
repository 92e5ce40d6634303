//! Ops that move data without arithmetic: reshape, permute, concat, slice, index-select,
//! gather, and the scatter-adds their gradients need.

use super::Tensor;
use crate::shape::{self, numel, split_at_axis, strides};

impl Tensor {
    /// The same data with another shape of equal size (no copy).
    pub fn reshape(&self, shape: &[usize]) -> Tensor {
        assert_eq!(
            numel(shape),
            self.numel(),
            "reshape of {:?} to {shape:?}",
            self.shape()
        );
        Tensor::from_storage(self.storage().clone(), shape)
    }

    /// Reorders axes: output axis `i` is input axis `perm[i]` (copies into row-major order).
    pub fn permute(&self, perm: &[usize]) -> Tensor {
        let rank = self.rank();
        assert_eq!(perm.len(), rank, "permute {perm:?} of a rank-{rank} tensor");
        let mut seen = vec![false; rank];
        perm.iter().for_each(|&p| seen[p] = true);
        assert!(
            seen.iter().all(|&s| s),
            "permute {perm:?} is not a permutation"
        );
        let out_shape: Vec<usize> = perm.iter().map(|&p| self.shape()[p]).collect();
        let in_strides = strides(self.shape());
        let src_strides: Vec<usize> = perm.iter().map(|&p| in_strides[p]).collect();
        let x = self.data();
        let n = self.numel();
        let mut out = Vec::with_capacity(n);
        let mut idx = vec![0usize; rank];
        let mut off = 0usize;
        for _ in 0..n {
            out.push(x[off]);
            // Odometer increment over the output index, tracking the source offset.
            for ax in (0..rank).rev() {
                idx[ax] += 1;
                off += src_strides[ax];
                if idx[ax] < out_shape[ax] {
                    break;
                }
                off -= src_strides[ax] * out_shape[ax];
                idx[ax] = 0;
            }
        }
        Tensor::from_vec(out, &out_shape)
    }

    /// Swaps two axes.
    pub fn transpose(&self, a: isize, b: isize) -> Tensor {
        let (a, b) = (shape::axis(a, self.rank()), shape::axis(b, self.rank()));
        let mut perm: Vec<usize> = (0..self.rank()).collect();
        perm.swap(a, b);
        self.permute(&perm)
    }

    /// Concatenates tensors along `axis`; all other axes must agree.
    pub fn concat(tensors: &[&Tensor], axis: isize) -> Tensor {
        assert!(!tensors.is_empty(), "concat of no tensors");
        let first = tensors[0];
        let ax = shape::axis(axis, first.rank());
        for t in tensors {
            assert!(
                t.rank() == first.rank()
                    && t.shape()
                        .iter()
                        .zip(first.shape())
                        .enumerate()
                        .all(|(i, (a, b))| i == ax || a == b),
                "concat along axis {ax} of shapes {:?} and {:?}",
                first.shape(),
                t.shape()
            );
        }
        let total: usize = tensors.iter().map(|t| t.shape()[ax]).sum();
        let mut out_shape = first.shape().to_vec();
        out_shape[ax] = total;
        let (outer, _, inner) = split_at_axis(&out_shape, ax);
        let mut out = Vec::with_capacity(numel(&out_shape));
        for o in 0..outer {
            for t in tensors {
                let block = t.shape()[ax] * inner;
                out.extend_from_slice(&t.data()[o * block..(o + 1) * block]);
            }
        }
        Tensor::from_vec(out, &out_shape)
    }

    /// Elements `start..end` along `axis`.
    pub fn slice(&self, axis: isize, start: usize, end: usize) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        let (outer, len, inner) = split_at_axis(self.shape(), ax);
        assert!(
            start <= end && end <= len,
            "slice {start}..{end} of axis {ax} with size {len}"
        );
        let x = self.data();
        let mut out = Vec::with_capacity(outer * (end - start) * inner);
        for o in 0..outer {
            out.extend_from_slice(&x[(o * len + start) * inner..(o * len + end) * inner]);
        }
        let mut s = self.shape().to_vec();
        s[ax] = end - start;
        Tensor::from_vec(out, &s)
    }

    /// A tensor of `full_shape`, zero but for `self` placed at `start..` along `axis`
    /// (the gradient of [`Tensor::slice`]).
    pub fn pad_slice(&self, full_shape: &[usize], axis: usize, start: usize) -> Tensor {
        let (outer, len, inner) = split_at_axis(full_shape, axis);
        let part = self.shape()[axis];
        let mut out = vec![0.0; numel(full_shape)];
        let g = self.data();
        for o in 0..outer {
            let dst = (o * len + start) * inner;
            out[dst..dst + part * inner]
                .copy_from_slice(&g[o * part * inner..(o + 1) * part * inner]);
        }
        Tensor::from_vec(out, full_shape)
    }

    /// Selects slices `indices` along `axis` (indices may repeat).
    pub fn index_select(&self, axis: isize, indices: &[usize]) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        let (outer, len, inner) = split_at_axis(self.shape(), ax);
        let x = self.data();
        let mut out = Vec::with_capacity(outer * indices.len() * inner);
        for o in 0..outer {
            for &i in indices {
                assert!(
                    i < len,
                    "index_select index {i} out of range for axis {ax} of size {len}"
                );
                out.extend_from_slice(&x[(o * len + i) * inner..(o * len + i + 1) * inner]);
            }
        }
        let mut s = self.shape().to_vec();
        s[ax] = indices.len();
        Tensor::from_vec(out, &s)
    }

    /// Adds the slices of `self` into a zero tensor of `full_shape` at `indices` along `axis`
    /// (the gradient of [`Tensor::index_select`]; repeated indices accumulate).
    pub fn index_add(&self, full_shape: &[usize], axis: usize, indices: &[usize]) -> Tensor {
        let (outer, len, inner) = split_at_axis(full_shape, axis);
        let mut out = vec![0.0; numel(full_shape)];
        let g = self.data();
        for o in 0..outer {
            for (k, &i) in indices.iter().enumerate() {
                let src = &g[(o * indices.len() + k) * inner..(o * indices.len() + k + 1) * inner];
                let dst = &mut out[(o * len + i) * inner..(o * len + i + 1) * inner];
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
            }
        }
        Tensor::from_vec(out, full_shape)
    }

    /// `out[.., j, ..] = self[.., index[.., j, ..], ..]` along `axis`, as `torch.gather`:
    /// `index` has the output's shape (row-major, given as `index_shape`), equal to `self`'s
    /// except along `axis`.
    pub fn gather(&self, axis: isize, index: &[usize], index_shape: &[usize]) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        check_gather_shapes(self.shape(), index, index_shape, ax);
        let (outer, len, inner) = split_at_axis(self.shape(), ax);
        let k = index_shape[ax];
        let x = self.data();
        let mut out = vec![0.0; index.len()];
        for o in 0..outer {
            for j in 0..k {
                for i in 0..inner {
                    let p = (o * k + j) * inner + i;
                    let src = index[p];
                    assert!(
                        src < len,
                        "gather index {src} out of range for axis {ax} of size {len}"
                    );
                    out[p] = x[(o * len + src) * inner + i];
                }
            }
        }
        Tensor::from_vec(out, index_shape)
    }

    /// Adds `self` (shaped like `index`) into zeros of `full_shape` at `index` along `axis`
    /// (the gradient of [`Tensor::gather`]).
    pub fn scatter_add(&self, full_shape: &[usize], axis: usize, index: &[usize]) -> Tensor {
        let (outer, len, inner) = split_at_axis(full_shape, axis);
        let k = self.shape()[axis];
        let g = self.data();
        let mut out = vec![0.0; numel(full_shape)];
        for o in 0..outer {
            for j in 0..k {
                for i in 0..inner {
                    let p = (o * k + j) * inner + i;
                    out[(o * len + index[p]) * inner + i] += g[p];
                }
            }
        }
        Tensor::from_vec(out, full_shape)
    }

    /// `self` repeated to `shape` along axes of size 1 (and new leading axes), materialised.
    pub fn broadcast_to(&self, shape: &[usize]) -> Tensor {
        Tensor::zeros(shape).add(self)
    }
}

fn check_gather_shapes(shape: &[usize], index: &[usize], index_shape: &[usize], ax: usize) {
    assert_eq!(
        index.len(),
        numel(index_shape),
        "gather: {} indices for index shape {index_shape:?}",
        index.len()
    );
    assert!(
        index_shape.len() == shape.len()
            && index_shape
                .iter()
                .zip(shape)
                .enumerate()
                .all(|(i, (a, b))| i == ax || a == b),
        "gather along axis {ax}: index shape {index_shape:?} does not fit input shape {shape:?}"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(shape: &[usize]) -> Tensor {
        Tensor::from_vec((0..numel(shape)).map(|i| i as f32).collect(), shape)
    }

    #[test]
    fn permute_moves_axes() {
        let x = t(&[2, 3, 4]);
        let p = x.permute(&[2, 0, 1]);
        assert_eq!(p.shape(), &[4, 2, 3]);
        // p[k, i, j] == x[i, j, k]
        assert_eq!(p.data()[1 * 6 + 1 * 3 + 2], x.data()[1 * 12 + 2 * 4 + 1]);
        assert_eq!(x.transpose(0, 2).transpose(0, 2).data(), x.data());
    }

    #[test]
    fn concat_slice_round_trip() {
        let a = t(&[2, 3]);
        let b = t(&[2, 2]);
        let c = Tensor::concat(&[&a, &b], 1);
        assert_eq!(c.shape(), &[2, 5]);
        assert_eq!(c.slice(1, 0, 3).data(), a.data());
        assert_eq!(c.slice(1, 3, 5).data(), b.data());
    }

    #[test]
    fn gather_and_index_select() {
        let x = t(&[2, 3]);
        assert_eq!(
            x.gather(1, &[2, 0, 1, 1], &[2, 2]).data(),
            &[2., 0., 4., 4.]
        );
        assert_eq!(
            x.index_select(0, &[1, 1, 0]).data(),
            &[3., 4., 5., 3., 4., 5., 0., 1., 2.]
        );
        let g = Tensor::ones(&[3, 3]).index_add(&[2, 3], 0, &[1, 1, 0]);
        assert_eq!(g.data(), &[1., 1., 1., 2., 2., 2.]);
    }
}
