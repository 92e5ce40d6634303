//! Ops that move data without arithmetic: reshape, permute, concat, slice, index-select,
//! gather, and the scatter-adds their gradients need.

use super::Tensor;
#[cfg(feature = "wgpu")]
use crate::backend::wgpu::StridedCopy;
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
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            return gpu_strided(b, &out_shape, 0, &src_strides);
        }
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
        #[cfg(feature = "wgpu")]
        if let Some(b) = first.gpu_buffer() {
            tensors
                .iter()
                .for_each(|t| first.assert_same_device(t, "concat"));
            let out_strides = strides(&out_shape);
            let in_strides: Vec<Vec<usize>> = tensors.iter().map(|t| strides(t.shape())).collect();
            let mut start = 0;
            let copies: Vec<StridedCopy> = tensors
                .iter()
                .zip(&in_strides)
                .map(|(t, st)| {
                    let copy = StridedCopy {
                        src: t.expect_gpu("concat"),
                        shape: t.shape(),
                        src_offset: 0,
                        src_strides: st,
                        dst_offset: start * out_strides[ax],
                        dst_strides: &out_strides,
                    };
                    start += t.shape()[ax];
                    copy
                })
                .collect();
            let out = b.device().assemble(numel(&out_shape), &copies);
            return Tensor::from_gpu(out, &out_shape);
        }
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
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            let mut s = self.shape().to_vec();
            s[ax] = end - start;
            let in_strides = strides(self.shape());
            return gpu_strided(b, &s, start * in_strides[ax], &in_strides);
        }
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
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            let full_strides = strides(full_shape);
            let copy = StridedCopy {
                src: b,
                shape: self.shape(),
                src_offset: 0,
                src_strides: &strides(self.shape()),
                dst_offset: start * full_strides[axis],
                dst_strides: &full_strides,
            };
            let out = b.device().assemble(numel(full_shape), &[copy]);
            return Tensor::from_gpu(out, full_shape);
        }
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
        let mut s = self.shape().to_vec();
        s[ax] = indices.len();
        if let Some(&i) = indices.iter().find(|&&i| i >= len) {
            panic!("index_select index {i} out of range for axis {ax} of size {len}");
        }
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            let map = selected_positions(indices, (outer, len, inner));
            return Tensor::from_gpu(b.gather_map(&map), &s);
        }
        let x = self.data();
        let mut out = Vec::with_capacity(outer * indices.len() * inner);
        for o in 0..outer {
            for &i in indices {
                out.extend_from_slice(&x[(o * len + i) * inner..(o * len + i + 1) * inner]);
            }
        }
        Tensor::from_vec(out, &s)
    }

    /// Adds the slices of `self` into a zero tensor of `full_shape` at `indices` along `axis`
    /// (the gradient of [`Tensor::index_select`]; repeated indices accumulate).
    pub fn index_add(&self, full_shape: &[usize], axis: usize, indices: &[usize]) -> Tensor {
        let (outer, len, inner) = split_at_axis(full_shape, axis);
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            let targets = selected_positions(indices, (outer, len, inner));
            let (offsets, sources) = segments(&targets, numel(full_shape));
            return Tensor::from_gpu(b.segment_sum(&offsets, &sources), full_shape);
        }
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
        if let Some(&src) = index.iter().find(|&&src| src >= len) {
            panic!("gather index {src} out of range for axis {ax} of size {len}");
        }
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            let map = indexed_positions(index, k, (len, inner));
            return Tensor::from_gpu(b.gather_map(&map), index_shape);
        }
        let x = self.data();
        let mut out = vec![0.0; index.len()];
        for o in 0..outer {
            for j in 0..k {
                for i in 0..inner {
                    let p = (o * k + j) * inner + i;
                    let src = index[p];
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
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            let targets = indexed_positions(index, k, (len, inner));
            let (offsets, sources) = segments(&targets, numel(full_shape));
            return Tensor::from_gpu(b.segment_sum(&offsets, &sources), full_shape);
        }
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
        #[cfg(feature = "wgpu")]
        if let Some(b) = self.gpu_buffer() {
            return gpu_strided(b, shape, 0, &shape::broadcast_strides(self.shape(), shape));
        }
        Tensor::zeros(shape).add(self)
    }
}

/// A new contiguous GPU tensor of `shape`, element `idx` read from `src` at
/// `offset + idx . strides` (permute, slice, broadcast).
#[cfg(feature = "wgpu")]
fn gpu_strided(
    src: &crate::backend::wgpu::GpuBuffer,
    shape: &[usize],
    offset: usize,
    src_strides: &[usize],
) -> Tensor {
    let copy = StridedCopy {
        src,
        shape,
        src_offset: offset,
        src_strides,
        dst_offset: 0,
        dst_strides: &strides(shape),
    };
    Tensor::from_gpu(src.device().assemble(numel(shape), &[copy]), shape)
}

/// The flat positions, in a tensor seen as `[outer, len, inner]`, of the slices `indices`
/// picks along its middle axis, in output order: `index_select`'s sources, `index_add`'s
/// targets.
#[cfg(feature = "wgpu")]
fn selected_positions(indices: &[usize], (outer, len, inner): (usize, usize, usize)) -> Vec<usize> {
    (0..outer)
        .flat_map(|o| {
            indices
                .iter()
                .flat_map(move |&l| (0..inner).map(move |i| (o * len + l) * inner + i))
        })
        .collect()
}

/// The flat positions, in a tensor seen as `[outer, len, inner]`, that `index` (shaped
/// `[outer, k, inner]`) points at along the middle axis, in `index`'s order: `gather`'s
/// sources, `scatter_add`'s targets.
#[cfg(feature = "wgpu")]
fn indexed_positions(index: &[usize], k: usize, (len, inner): (usize, usize)) -> Vec<usize> {
    index
        .iter()
        .enumerate()
        .map(|(p, &l)| (p / (k * inner) * len + l) * inner + p % inner)
        .collect()
}

/// The sources of each of `n` outputs when source `p` adds into output `targets[p]`, as
/// (offsets `[n + 1]`, sources grouped by output): a stable counting sort, so each output's
/// sources keep ascending order, the order the CPU loops add them in.
#[cfg(feature = "wgpu")]
fn segments(targets: &[usize], n: usize) -> (Vec<usize>, Vec<usize>) {
    let mut offsets = vec![0usize; n + 1];
    targets.iter().for_each(|&t| offsets[t + 1] += 1);
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    let mut next = offsets[..n].to_vec();
    let mut sources = vec![0usize; targets.len()];
    for (p, &t) in targets.iter().enumerate() {
        sources[next[t]] = p;
        next[t] += 1;
    }
    (offsets, sources)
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
