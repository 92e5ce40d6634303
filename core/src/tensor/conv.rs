//! 2-D convolution (NCHW, PyTorch's layout and semantics) by im2col + GEMM, with its
//! backward. Images of a batch run in parallel, each with a sequential GEMM; each thread
//! unfolds into one column buffer of its own, reused image after image (a fresh buffer per
//! image cost a zero-fill of megabytes per image at 128 px).

use std::ops::Range;

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::matmul::{assume_init, faer_gemm, gemm_into_block, uninit_buffer};
use super::{Activation, Tensor};
use crate::ops::UnaryOp;

/// Stride and zero padding of a convolution (the same along both spatial axes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dGeometry {
    pub stride: usize,
    pub padding: usize,
}

/// Sizes of one convolution, derived from input and weight shapes.
#[derive(Clone, Copy, Debug)]
struct Dims {
    batch: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    kh: usize,
    kw: usize,
    ho: usize,
    wo: usize,
    g: Conv2dGeometry,
}

impl Dims {
    fn new(x: &[usize], weight: &[usize], g: Conv2dGeometry) -> Self {
        assert!(
            x.len() == 4 && weight.len() == 4,
            "conv2d of input {x:?} with weight {weight:?} (need NCHW and [Cout, Cin, kh, kw])"
        );
        assert_eq!(
            x[1], weight[1],
            "conv2d: input has {} channels, weight expects {}",
            x[1], weight[1]
        );
        assert!(g.stride > 0, "conv2d stride must be positive");
        let (h, w, kh, kw) = (x[2], x[3], weight[2], weight[3]);
        assert!(
            h + 2 * g.padding >= kh && w + 2 * g.padding >= kw,
            "conv2d kernel {kh}x{kw} larger than padded input {h}x{w}"
        );
        let ho = (h + 2 * g.padding - kh) / g.stride + 1;
        let wo = (w + 2 * g.padding - kw) / g.stride + 1;
        Dims {
            batch: x[0],
            cin: x[1],
            h,
            w,
            cout: weight[0],
            kh,
            kw,
            ho,
            wo,
            g,
        }
    }
    fn col_rows(&self) -> usize {
        self.cin * self.kh * self.kw
    }
    fn col_cols(&self) -> usize {
        self.ho * self.wo
    }
    fn image(&self) -> usize {
        self.cin * self.h * self.w
    }
    /// A column buffer for one block of output rows (each thread's scratch, reused block
    /// after block and image after image).
    fn col_buffer(&self) -> Vec<f32> {
        vec![0.0f32; self.col_rows() * block_rows(self) * self.wo]
    }
    fn out_image(&self) -> usize {
        self.cout * self.ho * self.wo
    }
    /// Per kernel column `j`: the output columns `ox0[j]..ox1[j]` whose input column
    /// `ox * stride + j - padding` lies inside the image (the others read padding).
    fn valid_columns(&self) -> (Vec<usize>, Vec<usize>) {
        (0..self.kw)
            .map(|j| {
                let inside = |ox: &usize| self.source(*ox, j, self.w).is_some();
                let a = (0..self.wo).find(inside).unwrap_or(self.wo);
                let b = (a..self.wo).rev().find(inside).map_or(a, |last| last + 1);
                (a, b)
            })
            .unzip()
    }

    /// Input coordinate read by output position `o` with kernel offset `k`, if inside the image.
    #[inline(always)]
    fn source(&self, o: usize, k: usize, size: usize) -> Option<usize> {
        let p = (o * self.g.stride + k) as isize - self.g.padding as isize;
        (p >= 0 && (p as usize) < size).then_some(p as usize)
    }
}

/// The blocks of output rows an image is processed in, each with its number of columns
/// `rows.len() * wo`.
fn row_blocks(d: &Dims) -> impl Iterator<Item = (Range<usize>, usize)> + '_ {
    let rows = block_rows(d);
    (0..d.ho).step_by(rows).map(move |oy0| {
        let block = oy0..(oy0 + rows).min(d.ho);
        let cols = block.len() * d.wo;
        (block, cols)
    })
}

/// Output rows `rows` of a per-image map [c, ho * wo] as a `c x rows.len() * wo` matrix.
fn rows_of<'a>(map: &'a [f32], c: usize, d: &Dims, rows: &Range<usize>) -> MatRef<'a, f32> {
    MatRef::from_row_major_slice_with_stride(
        &map[rows.start * d.wo..],
        c,
        rows.len() * d.wo,
        d.col_cols(),
    )
}

/// One image's weight gradient `gy im2col(x)^T` [cout, cin*kh*kw], summed over row blocks in
/// order (`col` is scratch).
fn image_weight_grad(x: &[f32], gy: &[f32], d: &Dims, col: &mut [f32]) -> Vec<f32> {
    let mut dw = vec![0.0f32; d.cout * d.col_rows()];
    for (b, (rows, cols)) in row_blocks(d).enumerate() {
        let col = &mut col[..d.col_rows() * cols];
        im2col_rows(x, d, rows.clone(), col);
        faer_gemm(
            MatMut::from_row_major_slice_mut(&mut dw, d.cout, d.col_rows()),
            if b == 0 { Accum::Replace } else { Accum::Add },
            rows_of(gy, d.cout, d, &rows),
            MatRef::from_row_major_slice(col, d.col_rows(), cols).transpose(),
            1.0,
            Par::Seq,
        );
    }
    dw
}

/// One image's input gradient `col2im(w^T gy)` added into `dx` [cin, h, w], zeros before
/// (`col` is scratch): the adjoint of the convolution in its input, which is the
/// transposed convolution too.
fn image_input_grad(w: &[f32], gy: &[f32], d: &Dims, col: &mut [f32], dx: &mut [f32]) {
    for (rows, cols) in row_blocks(d) {
        let col = &mut col[..d.col_rows() * cols];
        faer_gemm(
            MatMut::from_row_major_slice_mut(col, d.col_rows(), cols),
            Accum::Replace,
            MatRef::from_row_major_slice(w, d.cout, d.col_rows()).transpose(),
            rows_of(gy, d.cout, d, &rows),
            1.0,
            Par::Seq,
        );
        col2im_rows(col, d, rows, dx);
    }
}

/// The element-wise sum of `parts` (each `len` long), added in their order.
fn sum_in_order(parts: &[Vec<f32>], len: usize) -> Vec<f32> {
    let mut total = vec![0.0f32; len];
    for p in parts {
        total.iter_mut().zip(p).for_each(|(a, c)| *a += c);
    }
    total
}

/// Output rows per block of columns: blocks of about 384 KB, which stay in cache between
/// the unfold that writes them and the product that reads them (or the product and the
/// fold). Unfolding whole images at 128 px (4.3 MB of columns per image at DrQ-v2's second
/// layer) made the forward pass about 1.25x slower, and its time vary with the other core's
/// load on the shared cache.
fn block_rows(d: &Dims) -> usize {
    const BLOCK_FLOATS: usize = 96 * 1024;
    (BLOCK_FLOATS / (d.col_rows() * d.wo).max(1)).clamp(1, d.ho.max(1))
}

/// Unfolds output rows `rows` of one image [cin, h, w] into columns
/// [cin*kh*kw, rows.len()*wo].
fn im2col_rows(x: &[f32], d: &Dims, rows: Range<usize>, col: &mut [f32]) {
    let (ox0, ox1) = d.valid_columns();
    let cols = rows.len() * d.wo;
    for c in 0..d.cin {
        for i in 0..d.kh {
            for j in 0..d.kw {
                let row = ((c * d.kh + i) * d.kw + j) * cols;
                for oy in rows.clone() {
                    let at = row + (oy - rows.start) * d.wo;
                    let dst = &mut col[at..at + d.wo];
                    let Some(y) = d.source(oy, i, d.h) else {
                        dst.fill(0.0);
                        continue;
                    };
                    let src = &x[(c * d.h + y) * d.w..(c * d.h + y + 1) * d.w];
                    // Output columns ox0[j]..ox1[j] read inside the row; the rest is padding.
                    let (a, b) = (ox0[j], ox1[j]);
                    dst[..a].fill(0.0);
                    dst[b..].fill(0.0);
                    let first = a * d.g.stride + j - d.g.padding;
                    if d.g.stride == 1 {
                        dst[a..b].copy_from_slice(&src[first..first + (b - a)]);
                    } else {
                        dst[a..b]
                            .iter_mut()
                            .zip(src[first..].iter().step_by(d.g.stride))
                            .for_each(|(v, s)| *v = *s);
                    }
                }
            }
        }
    }
}

/// Folds the columns [cin*kh*kw, rows.len()*wo] of output rows `rows` back into an image,
/// adding overlapping contributions into `x` (which holds zeros, or what earlier blocks
/// added): the adjoint of [`im2col_rows`].
fn col2im_rows(col: &[f32], d: &Dims, rows: Range<usize>, x: &mut [f32]) {
    let (ox0, ox1) = d.valid_columns();
    let cols = rows.len() * d.wo;
    for c in 0..d.cin {
        for i in 0..d.kh {
            for j in 0..d.kw {
                let row = ((c * d.kh + i) * d.kw + j) * cols;
                for oy in rows.clone() {
                    let Some(y) = d.source(oy, i, d.h) else {
                        continue;
                    };
                    let (a, b) = (ox0[j], ox1[j]);
                    let at = row + (oy - rows.start) * d.wo;
                    let src = &col[at + a..at + b];
                    let first = a * d.g.stride + j - d.g.padding;
                    let dst = &mut x[(c * d.h + y) * d.w..(c * d.h + y + 1) * d.w];
                    if d.g.stride == 1 {
                        dst[first..first + (b - a)]
                            .iter_mut()
                            .zip(src)
                            .for_each(|(v, s)| *v += s);
                    } else {
                        dst[first..]
                            .iter_mut()
                            .step_by(d.g.stride)
                            .zip(src)
                            .for_each(|(v, s)| *v += s);
                    }
                }
            }
        }
    }
}

impl Tensor {
    /// Convolution of `self` [N, Cin, H, W] with `weight` [Cout, Cin, kh, kw] and optional
    /// `bias` [Cout] -> [N, Cout, Ho, Wo], `Ho = (H + 2p - kh) / s + 1`.
    pub fn conv2d(&self, weight: &Tensor, bias: Option<&Tensor>, g: Conv2dGeometry) -> Tensor {
        self.conv2d_act(weight, bias, g, Activation::Identity)
    }

    /// `act(conv2d(self))`: on the CPU the activation is applied to each image's output
    /// right after its product, while it is in cache (a separate ReLU pass read and wrote
    /// 122 MB per layer of DrQ-v2's encoder at 128 px).
    pub fn conv2d_act(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        g: Conv2dGeometry,
        act: Activation,
    ) -> Tensor {
        let d = Dims::new(self.shape(), weight.shape(), g);
        if let Some(b) = bias {
            assert_eq!(b.shape(), &[d.cout], "conv2d bias shape");
        }
        #[cfg(feature = "wgpu")]
        if self.gpu_buffer().is_some() {
            return act.apply(gpu::conv2d(self, weight, bias, &d));
        }
        let (x, w) = (self.data(), weight.data());
        let b = bias.map(|b| b.data());
        let mut out = uninit_buffer(d.batch * d.out_image());
        out.par_chunks_mut(d.out_image()).enumerate().for_each_init(
            || d.col_buffer(),
            |col, (n, y)| {
                let xi = &x[n * d.image()..(n + 1) * d.image()];
                for (rows, cols) in row_blocks(&d) {
                    let col = &mut col[..d.col_rows() * cols];
                    let oy0 = rows.start;
                    im2col_rows(xi, &d, rows, col);
                    // SAFETY: the block cout x cols at column oy0 * wo of y [cout, ho * wo]
                    // lies inside y, which only this thread touches.
                    unsafe {
                        gemm_into_block(
                            y.as_mut_ptr().add(oy0 * d.wo) as *mut f32,
                            d.col_cols(),
                            w,
                            (d.cout, d.col_rows()),
                            col,
                            cols,
                        );
                    }
                }
                // SAFETY: the blocks wrote every column of every row of y.
                let y = unsafe { &mut *(y as *mut [std::mem::MaybeUninit<f32>] as *mut [f32]) };
                if let Some(b) = b {
                    y.chunks_mut(d.col_cols())
                        .zip(b)
                        .for_each(|(row, &bc)| row.iter_mut().for_each(|v| *v += bc));
                }
                if act == Activation::Relu {
                    y.iter_mut().for_each(|v| *v = UnaryOp::Relu.apply(*v));
                }
            },
        );
        // SAFETY: every image's blocks wrote every element of its chunk.
        let out = unsafe { assume_init(out) };
        Tensor::from_vec(out, &[d.batch, d.cout, d.ho, d.wo])
    }

    /// Gradients of [`Tensor::conv2d`] given the output gradient `grad` [N, Cout, Ho, Wo]:
    /// returns (d input when `needs_input`, d weight, d bias). `self` is the forward input.
    /// An encoder's first convolution reads the frames, which need no gradient: skipping it
    /// saves a product and a fold as large as the layer's forward.
    pub fn conv2d_backward(
        &self,
        weight: &Tensor,
        grad: &Tensor,
        g: Conv2dGeometry,
        needs_input: bool,
    ) -> (Option<Tensor>, Tensor, Tensor) {
        let d = Dims::new(self.shape(), weight.shape(), g);
        assert_eq!(
            grad.shape(),
            &[d.batch, d.cout, d.ho, d.wo],
            "conv2d_backward gradient shape"
        );
        #[cfg(feature = "wgpu")]
        if self.gpu_buffer().is_some() {
            return gpu::conv2d_backward(self, weight, grad, &d, needs_input);
        }
        let (x, w, gy) = (self.data(), weight.data(), grad.data());
        // One image's weight and bias gradients, and its input gradient into `dxi` if asked.
        let image = |col: &mut Vec<f32>, n: usize, dxi: Option<&mut [f32]>| {
            let gyi = &gy[n * d.out_image()..(n + 1) * d.out_image()];
            let xi = &x[n * d.image()..(n + 1) * d.image()];
            let dw = image_weight_grad(xi, gyi, &d, col);
            if let Some(dxi) = dxi {
                image_input_grad(w, gyi, &d, col, dxi);
            }
            let db: Vec<f32> = gyi.chunks(d.col_cols()).map(|r| r.iter().sum()).collect();
            (dw, db)
        };
        // Per-image weight gradients, summed afterwards in image order: no locking in the
        // parallel loop, and the same result whatever the thread scheduling.
        let mut dx = needs_input.then(|| vec![0.0f32; self.numel()]);
        let partials: Vec<(Vec<f32>, Vec<f32>)> = match dx.as_mut() {
            Some(dx) => dx
                .par_chunks_mut(d.image())
                .enumerate()
                .map_init(|| d.col_buffer(), |col, (n, dxi)| image(col, n, Some(dxi)))
                .collect(),
            None => (0..d.batch)
                .into_par_iter()
                .map_init(|| d.col_buffer(), |col, n| image(col, n, None))
                .collect(),
        };
        let (dw, db): (Vec<Vec<f32>>, Vec<Vec<f32>>) = partials.into_iter().unzip();
        let (dw, db) = (sum_in_order(&dw, weight.numel()), sum_in_order(&db, d.cout));
        (
            dx.map(|dx| Tensor::from_vec(dx, self.shape())),
            Tensor::from_vec(dw, weight.shape()),
            Tensor::from_vec(db, &[d.cout]),
        )
    }

    /// Transposed convolution of `self` [N, Cin, Hi, Wi] with `weight` [Cin, Cout, kh, kw]
    /// (PyTorch's `conv_transpose2d` layout) and optional `bias` [Cout] -> [N, Cout, H, W]:
    /// the adjoint in its input of the convolution [N, Cout, H, W] -> [N, Cin, Hi, Wi] by
    /// `weight` with geometry `g`. `out_size` (H, W) must convolve to (Hi, Wi) under `g`; of
    /// the sizes that do, the larger ones are PyTorch's `output_padding`.
    pub fn conv_transpose2d(
        &self,
        weight: &Tensor,
        bias: Option<&Tensor>,
        g: Conv2dGeometry,
        out_size: (usize, usize),
    ) -> Tensor {
        let (n, out_c) = (self.shape()[0], weight.shape()[1]);
        let d = Dims::new(&[n, out_c, out_size.0, out_size.1], weight.shape(), g);
        assert_eq!(
            self.shape(),
            &[n, d.cout, d.ho, d.wo],
            "conv_transpose2d: input shape for output {out_size:?} and weight {:?}",
            weight.shape()
        );
        if let Some(b) = bias {
            assert_eq!(b.shape(), &[d.cin], "conv_transpose2d bias shape");
        }
        #[cfg(feature = "wgpu")]
        if self.gpu_buffer().is_some() {
            return gpu::conv_transpose2d(self, weight, bias, &d);
        }
        let (u, w) = (self.data(), weight.data());
        let b = bias.map(|b| b.data());
        let mut out = vec![0.0f32; n * d.image()];
        out.par_chunks_mut(d.image()).enumerate().for_each_init(
            || d.col_buffer(),
            |col, (i, y)| {
                let ui = &u[i * d.out_image()..(i + 1) * d.out_image()];
                image_input_grad(w, ui, &d, col, y);
                if let Some(b) = b {
                    y.chunks_mut(d.h * d.w)
                        .zip(b)
                        .for_each(|(plane, &bc)| plane.iter_mut().for_each(|v| *v += bc));
                }
            },
        );
        Tensor::from_vec(out, &[n, d.cin, d.h, d.w])
    }

    /// The weight gradient of [`Tensor::conv2d`] with input `self` [N, Cin, H, W] and output
    /// gradient `grad` [N, Cout, Ho, Wo], for a weight of shape `weight_shape`.
    pub fn conv2d_weight_grad(
        &self,
        grad: &Tensor,
        weight_shape: &[usize],
        g: Conv2dGeometry,
    ) -> Tensor {
        let d = Dims::new(self.shape(), weight_shape, g);
        assert_eq!(
            grad.shape(),
            &[d.batch, d.cout, d.ho, d.wo],
            "conv2d_weight_grad gradient shape"
        );
        #[cfg(feature = "wgpu")]
        if self.gpu_buffer().is_some() {
            return gpu::weight_grad(self, grad, &d, weight_shape);
        }
        let (x, gy) = (self.data(), grad.data());
        // Per image, summed in image order (deterministic whatever the scheduling).
        let partials: Vec<Vec<f32>> = (0..d.batch)
            .into_par_iter()
            .map_init(
                || d.col_buffer(),
                |col, n| {
                    let xi = &x[n * d.image()..(n + 1) * d.image()];
                    let gyi = &gy[n * d.out_image()..(n + 1) * d.out_image()];
                    image_weight_grad(xi, gyi, &d, col)
                },
            )
            .collect();
        let dw = sum_in_order(&partials, weight_shape.iter().product());
        Tensor::from_vec(dw, weight_shape)
    }
}

/// The GPU path: im2col (`backend::wgpu::Unfold`) and the matmul kernel, over chunks of
/// images whose columns fit in one binding; weight gradients add image by image, in order.
#[cfg(feature = "wgpu")]
mod gpu {
    use super::{Dims, Tensor};
    use crate::backend::wgpu::{GpuBuffer, Unfold};
    use crate::ops::Transpose;

    impl Dims {
        fn unfold(&self) -> Unfold {
            Unfold {
                cin: self.cin,
                h: self.h,
                w: self.w,
                kh: self.kh,
                kw: self.kw,
                ho: self.ho,
                wo: self.wo,
                stride: self.g.stride,
                padding: self.g.padding,
            }
        }

        /// Image ranges whose columns, per-image products, input and output images each fit
        /// in one binding.
        fn chunks(&self, buffer: &GpuBuffer) -> Vec<(usize, usize)> {
            let largest = [
                self.col_len(),
                self.cout * self.col_rows(),
                self.image(),
                self.out_image(),
            ]
            .into_iter()
            .max()
            .unwrap_or(1);
            let per_chunk = (buffer.device().max_binding_elements() / largest.max(1)).max(1);
            (0..self.batch)
                .step_by(per_chunk)
                .map(|first| (first, per_chunk.min(self.batch - first)))
                .collect()
        }

        fn col_len(&self) -> usize {
            self.col_rows() * self.col_cols()
        }
    }

    fn buffer(t: &Tensor) -> &GpuBuffer {
        t.expect_gpu("conv2d")
    }

    /// `w [rows, k] x cols[n] [k, p]` for each of `count` images (`tw` transposes `w`).
    fn weight_times(
        w: &Tensor,
        tw: Transpose,
        cols: &GpuBuffer,
        count: usize,
        k: usize,
        p: usize,
    ) -> GpuBuffer {
        let (wr, wc) = (w.shape()[0], w.numel() / w.shape()[0]);
        buffer(w).matmul_shared_a(cols, count, (wr, wc), tw, (k, p), Transpose::No)
    }

    /// The columns of images `first..first + count` of `x` (copied out first when `x` is
    /// larger than a binding).
    fn columns(x: &Tensor, u: &Unfold, first: usize, count: usize) -> GpuBuffer {
        let xb = buffer(x);
        if xb.device().fits_binding(xb.len()) {
            xb.im2col(u, first, count)
        } else {
            buffer(&images(x, first, count)).im2col(u, 0, count)
        }
    }

    /// Images `first..first + count` of `t` (no copy when that is all of them).
    fn images(t: &Tensor, first: usize, count: usize) -> Tensor {
        if count == t.shape()[0] {
            t.clone()
        } else {
            t.slice(0, first, first + count)
        }
    }

    /// Concatenates per-chunk results along the image axis.
    fn join(parts: Vec<Tensor>) -> Tensor {
        if parts.len() == 1 {
            return parts.into_iter().next().expect("one part");
        }
        Tensor::concat(&parts.iter().collect::<Vec<_>>(), 0)
    }

    pub(super) fn conv2d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, d: &Dims) -> Tensor {
        let (xb, u) = (buffer(x), d.unfold());
        let parts = d
            .chunks(xb)
            .into_iter()
            .map(|(first, count)| {
                let cols = columns(x, &u, first, count);
                let y = weight_times(w, Transpose::No, &cols, count, d.col_rows(), d.col_cols());
                Tensor::from_gpu(y, &[count, d.cout, d.ho, d.wo])
            })
            .collect();
        let y = join(parts);
        match bias {
            Some(b) => y.add(&b.reshape(&[1, d.cout, 1, 1])),
            None => y,
        }
    }

    /// `sum_n gy[n] cols[n]^T` over the images of the chunks: [cout, cin, kh, kw].
    pub(super) fn weight_grad(x: &Tensor, gy: &Tensor, d: &Dims, weight_shape: &[usize]) -> Tensor {
        let (xb, u) = (buffer(x), d.unfold());
        let mut total: Option<Tensor> = None;
        for (first, count) in d.chunks(xb) {
            let cols = columns(x, &u, first, count);
            let g = images(gy, first, count);
            let (k, p) = (d.col_rows(), d.col_cols());
            let per_image = buffer(&g).matmul(
                &cols,
                count,
                (d.cout, p),
                Transpose::No,
                (k, p),
                Transpose::Yes,
                true,
            );
            let dw = Tensor::from_gpu(per_image, &[count, d.cout * k]).sum_axis(0, false);
            total = Some(match total {
                None => dw,
                Some(t) => t.add(&dw),
            });
        }
        total
            .expect("a convolution has images")
            .reshape(weight_shape)
    }

    /// `col2im(w^T u[n])` for every image: the adjoint of the convolution in its input.
    fn input_grad(w: &Tensor, u_in: &Tensor, d: &Dims) -> Tensor {
        let ub = buffer(u_in);
        let parts = d
            .chunks(ub)
            .into_iter()
            .map(|(first, count)| {
                let g = images(u_in, first, count);
                let cols = weight_times(w, Transpose::Yes, buffer(&g), count, d.cout, d.col_cols());
                Tensor::from_gpu(cols.col2im(&d.unfold(), count), &[count, d.cin, d.h, d.w])
            })
            .collect();
        join(parts)
    }

    pub(super) fn conv2d_backward(
        x: &Tensor,
        w: &Tensor,
        gy: &Tensor,
        d: &Dims,
        needs_input: bool,
    ) -> (Option<Tensor>, Tensor, Tensor) {
        let dx = needs_input.then(|| input_grad(w, gy, d));
        let dw = weight_grad(x, gy, d, w.shape());
        // Per image over positions, then over images in order, as the CPU adds them.
        let db = gy
            .reshape(&[d.batch, d.cout, d.col_cols()])
            .sum_axis(2, false)
            .sum_axis(0, false);
        (dx, dw, db)
    }

    pub(super) fn conv_transpose2d(
        u: &Tensor,
        w: &Tensor,
        bias: Option<&Tensor>,
        d: &Dims,
    ) -> Tensor {
        let y = input_grad(w, u, d);
        match bias {
            Some(b) => y.add(&b.reshape(&[1, d.cin, 1, 1])),
            None => y,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `<a, b>` in f64.
    fn dot(a: &Tensor, b: &Tensor) -> f64 {
        a.data()
            .iter()
            .zip(b.data())
            .map(|(p, q)| (*p as f64) * (*q as f64))
            .sum()
    }

    /// `<conv2d(x), u> = <x, conv_transpose2d(u)>`: the transposed convolution is the
    /// adjoint, at every geometry and with an output size needing PyTorch's output padding.
    #[test]
    fn conv_transpose2d_is_the_adjoint_of_conv2d() {
        for (stride, padding, h) in [(1, 0, 7), (2, 0, 8), (2, 1, 7), (2, 0, 7)] {
            let x = Tensor::from_vec(
                (0..2 * 3 * h * h)
                    .map(|i| (i as f32 * 0.37).sin())
                    .collect(),
                &[2, 3, h, h],
            );
            let w = Tensor::from_vec(
                (0..4 * 3 * 9).map(|i| (i as f32 * 0.71).cos()).collect(),
                &[4, 3, 3, 3],
            );
            let g = Conv2dGeometry { stride, padding };
            let y = x.conv2d(&w, None, g);
            let u = Tensor::from_vec(
                (0..y.numel()).map(|i| (i as f32 * 1.3).sin()).collect(),
                y.shape(),
            );
            let xt = u.conv_transpose2d(&w, None, g, (h, h));
            assert_eq!(xt.shape(), x.shape());
            let (l, r) = (dot(&y, &u), dot(&x, &xt));
            assert!(
                (l - r).abs() <= 1e-4 * l.abs().max(1.0),
                "{stride} {padding} {h}: {l} vs {r}"
            );
            // The weight gradient is conv2d_backward's.
            let (_, dw, _) = x.conv2d_backward(&w, &u, g, false);
            assert!(x.conv2d_weight_grad(&u, w.shape(), g).max_abs_diff(&dw) <= 1e-5);
        }
    }

    #[test]
    fn conv2d_matches_direct_sum() {
        let x = Tensor::from_vec(
            (0..2 * 2 * 5 * 5).map(|i| (i as f32 * 0.3).sin()).collect(),
            &[2, 2, 5, 5],
        );
        let w = Tensor::from_vec(
            (0..3 * 2 * 3 * 3).map(|i| (i as f32 * 0.7).cos()).collect(),
            &[3, 2, 3, 3],
        );
        let g = Conv2dGeometry {
            stride: 2,
            padding: 1,
        };
        let y = x.conv2d(&w, None, g);
        assert_eq!(y.shape(), &[2, 3, 3, 3]);
        let (xd, wd) = (x.data(), w.data());
        let mut expect = 0.0;
        // Output [1, 2, 1, 2]: rows 1..4, cols 3..6 of the padded input.
        for c in 0..2 {
            for i in 0..3 {
                for j in 0..3 {
                    let (yy, xx) = (1 * 2 + i, 2 * 2 + j);
                    if (1..=5).contains(&yy) && (1..=5).contains(&xx) {
                        expect += xd[((1 * 2 + c) * 5 + yy - 1) * 5 + xx - 1]
                            * wd[((2 * 2 + c) * 3 + i) * 3 + j];
                    }
                }
            }
        }
        assert!((y.data()[((1 * 3 + 2) * 3 + 1) * 3 + 2] - expect).abs() < 1e-5);
    }

    /// Images wide enough to be processed in many row blocks: the forward pass equals the
    /// direct sum, and the input and weight gradients are its adjoints
    /// (`<conv(x, w), u> = <x, dx(u)> = <w, dw(x, u)>`), at strides 1 and 2 with padding.
    #[test]
    fn products_by_row_blocks_equal_the_whole_image_sums() {
        for (stride, padding) in [(1, 0), (2, 1)] {
            let g = Conv2dGeometry { stride, padding };
            let (n, cin, h, w) = (2, 16, 9, 700);
            let x = Tensor::from_vec(
                (0..n * cin * h * w)
                    .map(|i| (i as f32 * 0.37).sin())
                    .collect(),
                &[n, cin, h, w],
            );
            let wt = Tensor::from_vec(
                (0..3 * cin * 9).map(|i| (i as f32 * 0.71).cos()).collect(),
                &[3, cin, 3, 3],
            );
            let d = Dims::new(x.shape(), wt.shape(), g);
            assert!(
                d.ho / block_rows(&d) >= 4,
                "{} rows per block",
                block_rows(&d)
            );
            let y = x.conv2d(&wt, None, g);
            let (xd, wd) = (x.data(), wt.data());
            for (b, co, oy, ox) in [(0, 0, 0, 0), (1, 2, d.ho - 1, d.wo - 1), (1, 1, 3, 345)] {
                let mut want = 0.0f64;
                for ci in 0..cin {
                    for i in 0..3 {
                        for j in 0..3 {
                            let (Some(yy), Some(xx)) = (d.source(oy, i, h), d.source(ox, j, w))
                            else {
                                continue;
                            };
                            want += (xd[((b * cin + ci) * h + yy) * w + xx] as f64)
                                * (wd[((co * cin + ci) * 3 + i) * 3 + j] as f64);
                        }
                    }
                }
                let got = y.data()[((b * 3 + co) * d.ho + oy) * d.wo + ox] as f64;
                assert!((got - want).abs() < 1e-3, "{stride}: {got} vs {want}");
            }
            let u = Tensor::from_vec(
                (0..y.numel()).map(|i| (i as f32 * 1.3).sin()).collect(),
                y.shape(),
            );
            let (dx, dw, _) = x.conv2d_backward(&wt, &u, g, true);
            let yu = dot(&y, &u);
            let tol = 1e-4 * yu.abs().max(1.0);
            assert!(
                (dot(&x, &dx.unwrap()) - yu).abs() < tol,
                "input gradient, stride {stride}"
            );
            assert!(
                (dot(&wt, &dw) - yu).abs() < tol,
                "weight gradient, stride {stride}"
            );
        }
    }

    #[test]
    fn col2im_is_the_adjoint_of_im2col_for_strides_and_padding() {
        // <im2col(x), c> = <x, col2im(c)> for any x and c: the backward pass is exact.
        for (stride, padding, h, w) in [
            (1, 0, 7, 6),
            (2, 0, 9, 8),
            (1, 1, 5, 7),
            (2, 1, 6, 9),
            (3, 2, 8, 5),
        ] {
            let d = Dims::new(
                &[1, 2, h, w],
                &[3, 2, 3, 3],
                Conv2dGeometry { stride, padding },
            );
            let x: Vec<f32> = (0..d.image()).map(|i| (i as f32 * 0.37).sin()).collect();
            let c: Vec<f32> = (0..d.col_rows() * d.col_cols())
                .map(|i| (i as f32 * 0.71).cos())
                .collect();
            let mut col = vec![f32::NAN; c.len()];
            im2col_rows(&x, &d, 0..d.ho, &mut col);
            let mut back = vec![0.0f32; x.len()]; // col2im adds into it
            col2im_rows(&c, &d, 0..d.ho, &mut back);
            let lhs: f64 = col
                .iter()
                .zip(&c)
                .map(|(a, b)| (*a as f64) * (*b as f64))
                .sum();
            let rhs: f64 = x
                .iter()
                .zip(&back)
                .map(|(a, b)| (*a as f64) * (*b as f64))
                .sum();
            assert!(
                (lhs - rhs).abs() < 1e-4 * (1.0 + lhs.abs()),
                "stride {stride} padding {padding}: {lhs} vs {rhs}"
            );
            // Every column entry is written (padding as zeros), none left as NaN.
            assert!(
                col.iter().all(|v| v.is_finite()),
                "stride {stride} padding {padding}"
            );
        }
    }
}
