//! Matrix products on faer's GEMM. Transposed operands are read through strided views, so no
//! op (forward or backward) copies a matrix to transpose it.

use faer::linalg::matmul::matmul as faer_matmul;
use std::mem::MaybeUninit;

use faer::{Accum, MatMut, MatRef, Par};

use super::{Storage, Tensor};
use crate::ops::Transpose;
use crate::shape::numel;

/// A row-major `rows x cols` view of `data`, transposed when asked.
fn view(data: &[f32], rows: usize, cols: usize, t: Transpose) -> MatRef<'_, f32> {
    let m = MatRef::from_row_major_slice(data, rows, cols);
    match t {
        Transpose::No => m,
        Transpose::Yes => m.transpose(),
    }
}

/// The views `op(a)`, `op(b)` of a product, checked to conform.
fn operands<'a>(
    a: &'a [f32],
    (a_rows, a_cols): (usize, usize),
    ta: Transpose,
    b: &'a [f32],
    (b_rows, b_cols): (usize, usize),
    tb: Transpose,
) -> (MatRef<'a, f32>, MatRef<'a, f32>) {
    let (av, bv) = (view(a, a_rows, a_cols, ta), view(b, b_rows, b_cols, tb));
    assert_eq!(
        av.ncols(),
        bv.nrows(),
        "matmul of {}x{} by {}x{}",
        av.nrows(),
        av.ncols(),
        bv.nrows(),
        bv.ncols()
    );
    (av, bv)
}

/// `dst (m x n) = op(a) op(b)` (or `+=` when `accumulate`), all row-major slices; `a` is stored
/// as `a_rows x a_cols`, `b` as `b_rows x b_cols`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    dst: &mut [f32],
    accumulate: bool,
    a: &[f32],
    (a_rows, a_cols): (usize, usize),
    ta: Transpose,
    b: &[f32],
    (b_rows, b_cols): (usize, usize),
    tb: Transpose,
    par: Par,
) {
    let (av, bv) = operands(a, (a_rows, a_cols), ta, b, (b_rows, b_cols), tb);
    let d = MatMut::from_row_major_slice_mut(dst, av.nrows(), bv.ncols());
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    faer_gemm(d, beta, av, bv, 1.0, par);
}

/// `dst = a b` (row-major `a` [m, k], `b` [k, n]) into an `m x n` block of a row-major
/// matrix whose rows lie `row_stride` floats apart, starting at `dst`, sequentially. The
/// block's old values are neither read nor needed (faer's `Accum::Replace`), so it may be
/// memory that holds no values yet.
///
/// # Safety
/// `dst` must be valid for writes of `(m - 1) * row_stride + n` floats, and no other
/// reference may touch the block while this runs.
pub(crate) unsafe fn gemm_into_block(
    dst: *mut f32,
    row_stride: usize,
    a: &[f32],
    (m, k): (usize, usize),
    b: &[f32],
    n: usize,
) {
    let (av, bv) = operands(a, (m, k), Transpose::No, b, (k, n), Transpose::No);
    let d = MatMut::from_raw_parts_mut(dst, m, n, row_stride as isize, 1);
    faer_gemm(d, Accum::Replace, av, bv, 1.0, Par::Seq);
}

/// `dst (m x n) = op(a) op(b)` into memory that holds no values yet (an output a kernel
/// fills entirely: no zero-fill pass); returns `dst` as initialised floats.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_init<'d>(
    dst: &'d mut [MaybeUninit<f32>],
    a: &[f32],
    (a_rows, a_cols): (usize, usize),
    ta: Transpose,
    b: &[f32],
    (b_rows, b_cols): (usize, usize),
    tb: Transpose,
    par: Par,
) -> &'d mut [f32] {
    let (av, bv) = operands(a, (a_rows, a_cols), ta, b, (b_rows, b_cols), tb);
    let (m, n) = (av.nrows(), bv.ncols());
    assert_eq!(
        dst.len(),
        m * n,
        "matmul output of {} values for {m}x{n}",
        dst.len()
    );
    // SAFETY: `dst` holds m * n elements, a row-major m x n matrix; with `Accum::Replace`
    // faer writes every element and reads none ("the preexisting values in acc are not
    // read", faer's matmul docs; k = 0 fills zeros), so all are initialised afterwards.
    unsafe {
        let d = MatMut::from_raw_parts_mut(dst.as_mut_ptr() as *mut f32, m, n, n as isize, 1);
        faer_gemm(d, Accum::Replace, av, bv, 1.0, par);
        &mut *(dst as *mut [MaybeUninit<f32>] as *mut [f32])
    }
}

/// faer's `matmul` (`dst = alpha a b` or `dst += alpha a b`), then the vector registers' upper halves
/// cleared on every thread that ran it. Every product here goes through this function.
///
/// faer's x86 kernels use AVX-512 and return without `vzeroupper`. Until the upper halves
/// are cleared, each legacy-SSE instruction on that thread (all of this crate's own code, built
/// for baseline x86-64) pays a merge with the dirty register state: measured here, the
/// positional encoding of 65,536 points took 310 ms after any faer product (even a
/// sequential 16x16) instead of 20 ms, and the same slowdown hit every elementwise pass,
/// compositing and Adam. Clearing costs one instruction per product on the calling thread,
/// and one broadcast to the rayon threads after a parallel product.
pub(crate) fn faer_gemm(
    dst: MatMut<'_, f32>,
    accum: Accum,
    a: MatRef<'_, f32>,
    b: MatRef<'_, f32>,
    alpha: f32,
    par: Par,
) {
    faer_matmul(dst, accum, a, b, alpha, par);
    upper_vector_state::clear();
    if !matches!(par, Par::Seq) {
        rayon::broadcast(|_| upper_vector_state::clear());
    }
}

/// Clearing the upper halves of the vector registers (`vzeroupper`) where the CPU has them.
mod upper_vector_state {
    #[cfg(target_arch = "x86_64")]
    pub fn clear() {
        if crate::tensor::vex::has_avx() {
            // SAFETY: the CPU supports AVX (checked above, cached by std).
            unsafe { vzeroupper() }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn vzeroupper() {
        std::arch::x86_64::_mm256_zeroupper();
    }

    #[cfg(not(target_arch = "x86_64"))]
    pub fn clear() {}
}

/// A buffer of `n` floats with no values yet, for [`gemm_init`].
pub(crate) fn uninit_buffer(n: usize) -> Vec<MaybeUninit<f32>> {
    let mut v = Vec::with_capacity(n);
    // SAFETY: `MaybeUninit` elements need no initialisation.
    unsafe { v.set_len(n) };
    v
}

/// The floats of a buffer whose every element was written (by [`gemm_init`]).
///
/// # Safety
/// Every element of `v` must be initialised.
pub(crate) unsafe fn assume_init(v: Vec<MaybeUninit<f32>>) -> Vec<f32> {
    let mut v = std::mem::ManuallyDrop::new(v);
    Vec::from_raw_parts(v.as_mut_ptr() as *mut f32, v.len(), v.capacity())
}

/// faer parallelism for a product of `m x k` by `k x n`: threads only when the work pays for
/// them, and only for outputs of at least 4,096 values. faer's threads split the output, so
/// a few rows (an action's `[1, 1024]`, `fc` on one observation's `[2, 50]`) gain nothing
/// but the threads' synchronisation, which measured 4-57 ms against 3-24 ms sequential for
/// `[m, 103968] x [103968, 50]`, m = 1..64, with another process busy on the other core
/// (the same values to the bit either way).
pub(crate) fn par_for(m: usize, k: usize, n: usize) -> Par {
    if m * k * n >= 1 << 18 && m * n >= 1 << 12 {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

impl Tensor {
    /// Matrix product over the last two axes: `[.., m, k] x [.., k, n] -> [.., m, n]`.
    /// Leading (batch) axes must be equal, or `other` may be a plain matrix `[k, n]`.
    pub fn matmul(&self, other: &Tensor) -> Tensor {
        self.matmul_t(Transpose::No, other, Transpose::No)
    }

    /// `op(self) op(other)` over the last two axes, where `op` transposes when asked.
    pub fn matmul_t(&self, ta: Transpose, other: &Tensor, tb: Transpose) -> Tensor {
        self.assert_same_device(other, "matmul");
        assert!(
            self.rank() >= 2 && other.rank() >= 2,
            "matmul of shapes {:?} and {:?}",
            self.shape(),
            other.shape()
        );
        let (ar, ac) = last_two(self.shape());
        let (br, bc) = last_two(other.shape());
        let (m, k) = ta.dims((ar, ac));
        let (k2, n) = tb.dims((br, bc));
        assert_eq!(
            k,
            k2,
            "matmul of shapes {:?} and {:?} (transposes {ta:?}, {tb:?})",
            self.shape(),
            other.shape()
        );
        let batch_a = &self.shape()[..self.rank() - 2];
        let batch_b = &other.shape()[..other.rank() - 2];
        assert!(
            batch_b.is_empty() || batch_a == batch_b,
            "matmul batch axes {batch_a:?} and {batch_b:?} differ"
        );
        let batches = numel(batch_a);
        let mut out_shape = batch_a.to_vec();
        out_shape.extend([m, n]);
        match (self.storage(), other.storage()) {
            (Storage::Cpu(a), Storage::Cpu(b)) => {
                let mut out = vec![0.0f32; batches * m * n];
                let b_step = if batch_b.is_empty() { 0 } else { br * bc };
                for i in 0..batches {
                    gemm(
                        &mut out[i * m * n..(i + 1) * m * n],
                        false,
                        &a[i * ar * ac..(i + 1) * ar * ac],
                        (ar, ac),
                        ta,
                        &b[i * b_step..i * b_step + br * bc],
                        (br, bc),
                        tb,
                        par_for(m, k, n),
                    );
                }
                Tensor::from_vec(out, &out_shape)
            }
            #[cfg(feature = "wgpu")]
            (Storage::Wgpu(a), Storage::Wgpu(b)) => {
                let buf = a.matmul(b, batches, (ar, ac), ta, (br, bc), tb, !batch_b.is_empty());
                Tensor::from_storage(Storage::Wgpu(buf), &out_shape)
            }
            #[cfg(feature = "wgpu")]
            _ => unreachable!("checked by assert_same_device"),
        }
    }
}

fn last_two(shape: &[usize]) -> (usize, usize) {
    (shape[shape.len() - 2], shape[shape.len() - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn matmul_and_transposed_forms_agree_with_naive_product() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let expect = naive(&a, &b, m, k, n);
        let ta = Tensor::from_slice(&a, &[m, k]);
        let tb = Tensor::from_slice(&b, &[k, n]);
        let c = ta.matmul(&tb);
        c.data()
            .iter()
            .zip(&expect)
            .for_each(|(x, y)| assert!((x - y).abs() < 1e-5));
        let at = ta.transpose(0, 1);
        let bt = tb.transpose(0, 1);
        let c2 = at.matmul_t(Transpose::Yes, &bt, Transpose::Yes);
        assert!(c2.max_abs_diff(&c) < 1e-5);
    }

    #[test]
    fn batched_matmul_with_shared_matrix() {
        let a = Tensor::from_vec((0..12).map(|i| i as f32).collect(), &[2, 2, 3]);
        let b = Tensor::from_vec(vec![1., 0., 0., 1., 1., 1.], &[3, 2]);
        let c = a.matmul(&b);
        assert_eq!(c.shape(), &[2, 2, 2]);
        assert_eq!(c.data(), &[2., 3., 8., 9., 14., 15., 20., 21.]);
    }
}
