//! Ops on tensors larger than one binding. A kernel sees at most the adapter's largest
//! storage binding (128 MiB on lavapipe, 2-4 GiB on GPUs) of each buffer, while a tensor may
//! be as large as its largest buffer. The elementwise, broadcasting and layout kernels bind
//! windows of such buffers and run over ranges of their output (`buffer.rs`, `layout.rs`);
//! every other op runs on parts copied out with those layout kernels, and its results are
//! copied back together here. Nothing changes for tensors that fit: splitting costs a copy
//! only where a binding could not hold the operands.

use super::buffer::{GpuBuffer, LineOp};
use super::device::WgpuDevice;
use super::layout::StridedCopy;
use crate::ops::Transpose;

impl GpuBuffer {
    /// Elements `start..start + len` as a buffer of their own (no copy when that is all).
    pub(crate) fn range(&self, start: usize, len: usize) -> GpuBuffer {
        if start == 0 && len == self.len() {
            return self.clone();
        }
        self.block((0, 1), (start, start + len), self.len())
    }

    /// Rows `r0..r1` and columns `c0..c1` of `self` seen as row-major `[_, cols]`, as a
    /// contiguous `[r1 - r0, c1 - c0]` buffer (no copy when that is all of `self`).
    pub(crate) fn block(
        &self,
        (r0, r1): (usize, usize),
        (c0, c1): (usize, usize),
        cols: usize,
    ) -> GpuBuffer {
        let (h, w) = (r1 - r0, c1 - c0);
        if r0 == 0 && c0 == 0 && w == cols && h * w == self.len() {
            return self.clone();
        }
        self.device().assemble(
            h * w,
            &[StridedCopy {
                src: self,
                shape: &[h, w],
                src_offset: r0 * cols + c0,
                src_strides: &[cols, 1],
                dst_offset: 0,
                dst_strides: &[w, 1],
            }],
        )
    }
}

impl WgpuDevice {
    /// `parts` one after another in a new buffer (the one part itself when there is one).
    pub(crate) fn concat(&self, parts: &[GpuBuffer]) -> GpuBuffer {
        if let [one] = parts {
            return one.clone();
        }
        let lens: Vec<[usize; 1]> = parts.iter().map(|p| [p.len()]).collect();
        let mut at = 0;
        let copies: Vec<StridedCopy<'_>> = parts
            .iter()
            .zip(&lens)
            .map(|(p, len)| {
                let c = StridedCopy {
                    src: p,
                    shape: len,
                    src_offset: 0,
                    src_strides: &[1],
                    dst_offset: at,
                    dst_strides: &[1],
                };
                at += p.len();
                c
            })
            .collect();
        self.assemble(at, &copies)
    }

    /// A new row-major `[rows, cols]` buffer made of `blocks`, each `(r0, c0, height, width,
    /// values)` placed with its top-left element at `(r0, c0)`; they must cover it.
    pub(crate) fn place_blocks(
        &self,
        rows: usize,
        cols: usize,
        blocks: &[(usize, usize, usize, usize, GpuBuffer)],
    ) -> GpuBuffer {
        let shapes: Vec<[usize; 2]> = blocks.iter().map(|b| [b.2, b.3]).collect();
        let src_strides: Vec<[usize; 2]> = blocks.iter().map(|b| [b.3, 1]).collect();
        let dst_strides = [cols, 1];
        let copies: Vec<StridedCopy<'_>> = blocks
            .iter()
            .enumerate()
            .map(|(i, (r0, c0, h, w, values))| {
                assert_eq!(values.len(), h * w, "wgpu place_blocks: block size");
                StridedCopy {
                    src: values,
                    shape: &shapes[i],
                    src_offset: 0,
                    src_strides: &src_strides[i],
                    dst_offset: r0 * cols + c0,
                    dst_strides: &dst_strides,
                }
            })
            .collect();
        self.assemble(rows * cols, &copies)
    }

    /// `parts` added up in order (the first itself when there is one).
    pub(crate) fn sum_parts(&self, parts: Vec<GpuBuffer>) -> GpuBuffer {
        let mut parts = parts.into_iter();
        let first = parts.next().expect("wgpu sum of parts: no part");
        parts.fold(first, |acc, p| {
            let n = [acc.len()];
            acc.binary(crate::ops::BinaryOp::Add, &n, &p, &n, &n)
        })
    }

    /// The largest count of units of `unit` elements (each) that fit one binding, at most
    /// `total`; panics naming `what` when not even one does.
    pub(crate) fn units_per_binding(&self, unit: usize, total: usize, what: &str) -> usize {
        let max = self.max_binding_elements();
        assert!(
            unit <= max,
            "wgpu {what}: one part of {unit} f32 ({} bytes) cannot be split further and exceeds \
             adapter {}'s largest binding ({} bytes)",
            unit * 4,
            self.adapter_name(),
            max * 4
        );
        (max / unit.max(1)).clamp(1, total.max(1))
    }

    /// `op` on `rays` rays whose `inputs` and `K` outputs (of the given lengths) are laid
    /// out ray by ray, each with a whole number of elements per ray, all on this device: one
    /// call when every operand fits a binding, else one call per run of rays whose operands
    /// all fit, with the outputs joined. `op(parts, rays, output_lens)` gets the inputs'
    /// parts. A 1-element output is a placeholder, not laid out by ray: the first run's is
    /// kept.
    pub(crate) fn in_runs_of_rays<const K: usize>(
        &self,
        rays: usize,
        inputs: &[&GpuBuffer],
        outputs: [usize; K],
        what: &str,
        mut op: impl FnMut(&[&GpuBuffer], usize, [usize; K]) -> [GpuBuffer; K],
    ) -> [GpuBuffer; K] {
        assert!(
            inputs.iter().all(|b| b.device() == self),
            "wgpu {what}: operands on different devices"
        );
        let lens = inputs.iter().map(|b| b.len()).chain(outputs);
        if rays <= 1 || lens.clone().all(|len| self.fits_binding(len)) {
            return op(inputs, rays, outputs);
        }
        let per_ray = |len: usize| if len == 1 { 0 } else { len / rays };
        let unit = lens.map(per_ray).max().unwrap_or(1);
        let run = self.units_per_binding(unit, rays, what);
        let mut joined: [Vec<GpuBuffer>; K] = std::array::from_fn(|_| Vec::new());
        for r0 in (0..rays).step_by(run) {
            let count = run.min(rays - r0);
            let parts: Vec<GpuBuffer> = inputs
                .iter()
                .map(|b| b.range(r0 * per_ray(b.len()), count * per_ray(b.len())))
                .collect();
            let refs: Vec<&GpuBuffer> = parts.iter().collect();
            let lens = outputs.map(|o| if o == 1 { 1 } else { per_ray(o) * count });
            for (k, out) in op(&refs, count, lens).into_iter().enumerate() {
                joined[k].push(out);
            }
        }
        std::array::from_fn(|k| {
            let parts = std::mem::take(&mut joined[k]);
            if outputs[k] == 1 {
                parts.into_iter().next().expect("a part")
            } else {
                self.concat(&parts)
            }
        })
    }
}

/// An operand of a matrix product: its stored `rows x cols`, and whether it is transposed.
type Operand = ((usize, usize), Transpose);

impl GpuBuffer {
    /// [`GpuBuffer::matmul`] when an operand or the product exceeds a binding: groups of
    /// whole batches where they fit, else each batch's product over blocks of rows of the
    /// product and, where a row of the operands is too long, of the inner dimension, whose
    /// partial products are added in order.
    pub(super) fn matmul_in_parts(
        &self,
        b: &GpuBuffer,
        batches: usize,
        (a_dims, ta, a_batched): ((usize, usize), Transpose, bool),
        (b_dims, tb, b_batched): ((usize, usize), Transpose, bool),
    ) -> GpuBuffer {
        let dev = self.device();
        let (m, _) = ta.dims(a_dims);
        let (_, n) = tb.dims(b_dims);
        let (a_mat, b_mat) = (a_dims.0 * a_dims.1, b_dims.0 * b_dims.1);
        let operand = |buffer: &GpuBuffer, batched: bool, mat: usize, z: usize, count: usize| {
            if batched {
                buffer.range(z * mat, count * mat)
            } else {
                buffer.clone()
            }
        };
        let shared_fit =
            (a_batched || dev.fits_binding(a_mat)) && (b_batched || dev.fits_binding(b_mat));
        let unit = [(a_mat, a_batched), (b_mat, b_batched), (m * n, true)]
            .iter()
            .filter(|(_, batched)| *batched)
            .map(|(len, _)| *len)
            .max()
            .unwrap_or(1);
        let parts: Vec<GpuBuffer> = if batches > 1 && shared_fit && dev.fits_binding(unit) {
            let group = dev.units_per_binding(unit, batches, "matmul");
            (0..batches)
                .step_by(group)
                .map(|z| {
                    let count = group.min(batches - z);
                    operand(self, a_batched, a_mat, z, count).matmul_batched(
                        &operand(b, b_batched, b_mat, z, count),
                        count,
                        (a_dims, ta, a_batched),
                        (b_dims, tb, b_batched),
                    )
                })
                .collect()
        } else {
            (0..batches)
                .map(|z| {
                    operand(self, a_batched, a_mat, z, 1).product_in_blocks(
                        &operand(b, b_batched, b_mat, z, 1),
                        (a_dims, ta),
                        (b_dims, tb),
                    )
                })
                .collect()
        };
        dev.concat(&parts)
    }

    /// One product `op(self) op(b)` over blocks that each fit a binding: `r` rows of the
    /// product at a time and, when a block of `r` rows and the whole inner dimension does not
    /// fit, `kappa` of the inner dimension at a time (the partial products added in order).
    fn product_in_blocks(
        &self,
        b: &GpuBuffer,
        (a_dims, ta): Operand,
        (b_dims, tb): Operand,
    ) -> GpuBuffer {
        let dev = self.device();
        let ((m, k), (_, n)) = (ta.dims(a_dims), tb.dims(b_dims));
        if m == 0 || n == 0 || k == 0 {
            return dev.alloc_zeroed(m * n, "matmul");
        }
        let max = dev.max_binding_elements();
        let mut kappa = k;
        let r = loop {
            let r = (max / kappa).min(max / n).min(m);
            if kappa * n <= max && r >= 1 {
                break r;
            }
            assert!(
                kappa > 1,
                "wgpu matmul: a row of the {m}x{n} product exceeds adapter {}'s largest \
                 binding ({} bytes)",
                dev.adapter_name(),
                max * 4
            );
            kappa = kappa.div_ceil(2);
        };
        let rows: Vec<GpuBuffer> = (0..m)
            .step_by(r)
            .map(|r0| {
                let r1 = (r0 + r).min(m);
                let partials = (0..k)
                    .step_by(kappa)
                    .map(|k0| {
                        let k1 = (k0 + kappa).min(k);
                        let (a, ad) = match ta {
                            Transpose::No => {
                                (self.block((r0, r1), (k0, k1), a_dims.1), (r1 - r0, k1 - k0))
                            }
                            Transpose::Yes => {
                                (self.block((k0, k1), (r0, r1), a_dims.1), (k1 - k0, r1 - r0))
                            }
                        };
                        let (bp, bd) = match tb {
                            Transpose::No => (b.block((k0, k1), (0, n), b_dims.1), (k1 - k0, n)),
                            Transpose::Yes => (b.block((0, n), (k0, k1), b_dims.1), (n, k1 - k0)),
                        };
                        a.matmul_batched(&bp, 1, (ad, ta, true), (bd, tb, true))
                    })
                    .collect();
                dev.sum_parts(partials)
            })
            .collect();
        dev.concat(&rows)
    }

    /// [`GpuBuffer::lines`] over parts that fit a binding: runs of whole `[len, inner]`
    /// slices, or, when one slice is too large, blocks of its columns (`len` rows each).
    pub(super) fn lines_in_parts(
        &self,
        op: LineOp,
        (outer, len, inner): (usize, usize, usize),
        g: Option<&GpuBuffer>,
    ) -> GpuBuffer {
        let dev = self.device();
        let slice = len * inner;
        let out_row = if op.reduces() { 1 } else { len };
        if dev.fits_binding(slice) {
            let run = dev.units_per_binding(slice, outer, "line op");
            let parts: Vec<GpuBuffer> = (0..outer)
                .step_by(run)
                .map(|o| {
                    let count = run.min(outer - o);
                    let part = |b: &GpuBuffer| b.range(o * slice, count * slice);
                    part(self).lines(op, (count, len, inner), g.map(part).as_ref())
                })
                .collect();
            return dev.concat(&parts);
        }
        if !dev.fits_binding(len) && op.reduces() {
            return self.reduce_long_lines(op, (outer, len, inner));
        }
        let width = dev.units_per_binding(len, inner, "line op");
        let mut blocks = Vec::new();
        for o in 0..outer {
            for c0 in (0..inner).step_by(width) {
                let c1 = (c0 + width).min(inner);
                let part = |b: &GpuBuffer| b.block((o * len, (o + 1) * len), (c0, c1), inner);
                let out = part(self).lines(op, (1, len, c1 - c0), g.map(part).as_ref());
                blocks.push((o * out_row, c0, out_row, c1 - c0, out));
            }
        }
        dev.place_blocks(outer * out_row, inner, &blocks)
    }

    /// A sum, maximum or first maximum's index along lines longer than a binding: over
    /// pieces of each line, then over the pieces' results (added in order, or their maximum).
    fn reduce_long_lines(
        &self,
        op: LineOp,
        (outer, len, inner): (usize, usize, usize),
    ) -> GpuBuffer {
        let dev = self.device();
        let piece = dev.max_binding_elements();
        let results: Vec<GpuBuffer> = (0..len)
            .step_by(piece)
            .map(|l0| {
                let p = piece.min(len - l0);
                self.assemble_lines(l0, p, (outer, len, inner))
                    .lines(op, (outer, p, inner), None)
            })
            .collect();
        let count = results.len();
        match op {
            LineOp::Sum => dev.sum_parts(results),
            LineOp::Max => dev
                .concat(&results)
                .lines(op, (1, count, outer * inner), None),
            _ => {
                // The first maximum lies in the first piece whose maximum is the largest:
                // that piece's index, offset by the piece's start (the few values are
                // combined on the host).
                let maxima: Vec<Vec<f32>> = (0..len)
                    .step_by(piece)
                    .map(|l0| {
                        let p = piece.min(len - l0);
                        let part = self.assemble_lines(l0, p, (outer, len, inner));
                        part.lines(LineOp::Max, (outer, p, inner), None).read()
                    })
                    .collect();
                let args: Vec<Vec<f32>> = results.iter().map(|r| r.read()).collect();
                let index: Vec<f32> = (0..outer * inner)
                    .map(|line| {
                        let best = (1..count).fold(0, |b, p| {
                            if maxima[p][line] > maxima[b][line] {
                                p
                            } else {
                                b
                            }
                        });
                        (best * piece) as f32 + args[best][line]
                    })
                    .collect();
                dev.upload(&index)
            }
        }
    }

    /// Elements `l0..l0 + p` of each line of `self` seen as `[outer, len, inner]`, as a
    /// contiguous `[outer, p, inner]` buffer.
    fn assemble_lines(
        &self,
        l0: usize,
        p: usize,
        (outer, len, inner): (usize, usize, usize),
    ) -> GpuBuffer {
        self.device().assemble(
            outer * p * inner,
            &[StridedCopy {
                src: self,
                shape: &[outer, p, inner],
                src_offset: l0 * inner,
                src_strides: &[len * inner, inner, 1],
                dst_offset: 0,
                dst_strides: &[p * inner, inner, 1],
            }],
        )
    }

    /// [`GpuBuffer::layer_norm`] over runs of rows that fit a binding.
    pub(super) fn layer_norm_in_parts(
        &self,
        w: &GpuBuffer,
        b: &GpuBuffer,
        rows: usize,
        d: usize,
        eps: f32,
    ) -> (GpuBuffer, GpuBuffer) {
        let dev = self.device();
        let run = dev.units_per_binding(d, rows, "layer norm");
        let (mut outs, mut stats) = (Vec::new(), Vec::new());
        for r0 in (0..rows).step_by(run) {
            let count = run.min(rows - r0);
            let (y, s) = self
                .range(r0 * d, count * d)
                .layer_norm(w, b, count, d, eps);
            outs.push(y);
            stats.push((0, r0, 2, count, s));
        }
        (dev.concat(&outs), dev.place_blocks(2, rows, &stats))
    }

    /// [`GpuBuffer::layer_norm_backward`] over runs of rows that fit a binding; the weight
    /// and bias gradients of the runs are added in order.
    pub(super) fn layer_norm_backward_in_parts(
        &self,
        w: &GpuBuffer,
        stats: &GpuBuffer,
        g: &GpuBuffer,
        rows: usize,
        d: usize,
    ) -> (GpuBuffer, GpuBuffer, GpuBuffer) {
        let dev = self.device();
        let run = dev.units_per_binding(d, rows, "layer norm backward");
        let (mut dx, mut dw, mut db) = (Vec::new(), Vec::new(), Vec::new());
        for r0 in (0..rows).step_by(run) {
            let count = run.min(rows - r0);
            let part = |b: &GpuBuffer| b.range(r0 * d, count * d);
            let s = stats.block((0, 2), (r0, r0 + count), rows);
            let (x, w_, b_) = part(self).layer_norm_backward(w, &s, &part(g), count, d);
            dx.push(x);
            dw.push(w_);
            db.push(b_);
        }
        (dev.concat(&dx), dev.sum_parts(dw), dev.sum_parts(db))
    }
}
