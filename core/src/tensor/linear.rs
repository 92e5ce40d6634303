//! The fused linear layer, the hot path of every MLP here (the NeRF trunk runs it on 65,536
//! points a step): `y = act(sum_i x_i W_i^T + b)`.
//!
//! Rows are processed in cache-sized blocks in parallel, each block's GEMM followed at once by
//! bias and activation while it is still in cache; backward applies the activation mask,
//! computes the block's input gradient and accumulates weight gradients per thread. Several
//! inputs with their own weight blocks stand in for a concatenation (the NeRF skip connection)
//! without copying it.

use faer::Par;
use rayon::prelude::*;

use super::matmul::{gemm, par_for, Transpose};
use super::Tensor;

/// The activation fused into a linear layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
}

/// Rows per parallel block: a block's activations (256 wide) stay in L2.
const BLOCK_ROWS: usize = 256;

/// Shapes of one fused linear call.
struct LinearDims {
    rows: usize,
    out: usize,
    ins: Vec<usize>,
}

fn dims(xs: &[&Tensor], ws: &[&Tensor], b: Option<&Tensor>) -> LinearDims {
    assert!(!xs.is_empty() && xs.len() == ws.len(), "linear: {} inputs for {} weights", xs.len(), ws.len());
    let rows = xs[0].shape()[0];
    let out = ws[0].shape()[0];
    let mut ins = Vec::with_capacity(xs.len());
    for (i, (x, w)) in xs.iter().zip(ws).enumerate() {
        assert!(x.rank() == 2 && w.rank() == 2, "linear input {i}: x {:?}, w {:?} must be matrices", x.shape(), w.shape());
        assert_eq!(x.shape()[0], rows, "linear input {i} has {} rows, input 0 has {rows}", x.shape()[0]);
        assert_eq!(w.shape(), &[out, x.shape()[1]], "linear input {i}: weight must be [out, in] = [{out}, {}]", x.shape()[1]);
        ins.push(x.shape()[1]);
    }
    if let Some(b) = b {
        assert_eq!(b.shape(), &[out], "linear bias must be [{out}]");
    }
    LinearDims { rows, out, ins }
}

/// Applies bias and activation to a block of output rows in place.
fn epilogue(y: &mut [f32], out: usize, b: Option<&[f32]>, act: Activation) {
    for row in y.chunks_mut(out) {
        if let Some(b) = b {
            row.iter_mut().zip(b).for_each(|(v, b)| *v += b);
        }
        if act == Activation::Relu {
            row.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
}

/// Forward of one block of `r` rows starting at `row0`, into `y` (r x out).
fn forward_block(y: &mut [f32], row0: usize, xs: &[&[f32]], ws: &[&[f32]], d: &LinearDims, par: Par) {
    let r = y.len() / d.out;
    for (i, (x, w)) in xs.iter().zip(ws).enumerate() {
        let k = d.ins[i];
        let xb = &x[row0 * k..(row0 + r) * k];
        gemm(y, i > 0, xb, (r, k), Transpose::No, w, (d.out, k), Transpose::Yes, par);
    }
}

/// What backward returns: gradients of each input (when asked), each weight, and the bias.
pub struct LinearGrads {
    pub inputs: Vec<Option<Tensor>>,
    pub weights: Vec<Tensor>,
    pub bias: Tensor,
}

impl Tensor {
    /// `act(sum_i xs[i] ws[i]^T + b)` with `xs[i]` [N, in_i], `ws[i]` [out, in_i] (PyTorch's
    /// layout), `b` [out] -> [N, out].
    pub fn linear(xs: &[&Tensor], ws: &[&Tensor], b: Option<&Tensor>, act: Activation) -> Tensor {
        let d = dims(xs, ws, b);
        let xd: Vec<&[f32]> = xs.iter().map(|x| x.data()).collect();
        let wd: Vec<&[f32]> = ws.iter().map(|w| w.data()).collect();
        let bd = b.map(|b| b.data());
        let mut y = vec![0.0f32; d.rows * d.out];
        if d.rows >= 2 * BLOCK_ROWS {
            y.par_chunks_mut(BLOCK_ROWS * d.out).enumerate().for_each(|(blk, yb)| {
                forward_block(yb, blk * BLOCK_ROWS, &xd, &wd, &d, Par::Seq);
                epilogue(yb, d.out, bd, act);
            });
        } else if d.rows > 0 {
            let par = par_for(d.rows, d.ins.iter().sum(), d.out);
            forward_block(&mut y, 0, &xd, &wd, &d, par);
            epilogue(&mut y, d.out, bd, act);
        }
        Tensor::from_vec(y, &[d.rows, d.out])
    }

    /// Backward of [`Tensor::linear`]: `y` is its output (the ReLU mask is read from it), `dy`
    /// the output gradient; input gradients are computed only where `need_input[i]`.
    pub fn linear_backward(
        xs: &[&Tensor],
        ws: &[&Tensor],
        y: &Tensor,
        dy: &Tensor,
        act: Activation,
        need_input: &[bool],
    ) -> LinearGrads {
        let d = dims(xs, ws, None);
        assert_eq!(dy.shape(), &[d.rows, d.out], "linear backward gradient shape");
        let xd: Vec<&[f32]> = xs.iter().map(|x| x.data()).collect();
        let wd: Vec<&[f32]> = ws.iter().map(|w| w.data()).collect();
        let (yd, gd) = (y.data(), dy.data());
        let mut dxs: Vec<Vec<f32>> =
            d.ins.iter().zip(need_input).map(|(&k, &need)| if need { vec![0.0; d.rows * k] } else { Vec::new() }).collect();
        let wsizes: Vec<usize> = d.ins.iter().map(|k| k * d.out).collect();
        let zero_acc = || (wsizes.iter().map(|&s| vec![0.0f32; s]).collect::<Vec<_>>(), vec![0.0f32; d.out]);
        let blocks = d.rows.div_ceil(BLOCK_ROWS).max(1);
        let block_rows = if d.rows >= 2 * BLOCK_ROWS { BLOCK_ROWS } else { d.rows.max(1) };
        let par = if blocks > 1 { Par::Seq } else { par_for(d.rows, d.out, d.ins.iter().sum()) };
        // Each block writes only its own rows of each dx: hand out disjoint row ranges.
        let dx_ptrs: Vec<SendPtr> = dxs.iter_mut().map(|v| SendPtr(v.as_mut_ptr())).collect();
        let nblocks = d.rows.div_ceil(block_rows);
        let (dws, db) = (0..nblocks)
            .into_par_iter()
            .fold(zero_acc, |(mut dw, mut db), blk| {
                let row0 = blk * block_rows;
                let r = block_rows.min(d.rows - row0);
                let mut dz = gd[row0 * d.out..(row0 + r) * d.out].to_vec();
                if act == Activation::Relu {
                    dz.iter_mut().zip(&yd[row0 * d.out..(row0 + r) * d.out]).for_each(|(g, &y)| {
                        if y <= 0.0 {
                            *g = 0.0
                        }
                    });
                }
                for row in dz.chunks(d.out) {
                    db.iter_mut().zip(row).for_each(|(b, g)| *b += g);
                }
                for i in 0..xs.len() {
                    let k = d.ins[i];
                    let xb = &xd[i][row0 * k..(row0 + r) * k];
                    gemm(&mut dw[i], true, &dz, (r, d.out), Transpose::Yes, xb, (r, k), Transpose::No, par);
                    if need_input[i] {
                        // SAFETY: block `blk` owns rows row0..row0+r of dx[i]; blocks are disjoint.
                        let dxb = unsafe { std::slice::from_raw_parts_mut(dx_ptrs[i].get().add(row0 * k), r * k) };
                        gemm(dxb, false, &dz, (r, d.out), Transpose::No, wd[i], (d.out, k), Transpose::No, par);
                    }
                }
                (dw, db)
            })
            .reduce(zero_acc, |(mut a, mut b), (c, e)| {
                a.iter_mut().zip(c).for_each(|(a, c)| a.iter_mut().zip(c).for_each(|(a, c)| *a += c));
                b.iter_mut().zip(e).for_each(|(b, e)| *b += e);
                (a, b)
            });
        LinearGrads {
            inputs: dxs
                .into_iter()
                .zip(&d.ins)
                .zip(need_input)
                .map(|((v, &k), &need)| need.then(|| Tensor::from_vec(v, &[d.rows, k])))
                .collect(),
            weights: dws.into_iter().zip(&d.ins).map(|(v, &k)| Tensor::from_vec(v, &[d.out, k])).collect(),
            bias: Tensor::from_vec(db, &[d.out]),
        }
    }
}

/// A raw pointer that may cross rayon tasks; used only for provably disjoint writes.
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}
impl SendPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rand(shape: &[usize], seed: u32) -> Tensor {
        let n: usize = shape.iter().product();
        Tensor::from_vec((0..n).map(|i| (((i as u32).wrapping_mul(2654435761) ^ seed) % 1000) as f32 / 500.0 - 1.0).collect(), shape)
    }

    #[test]
    fn fused_linear_equals_matmul_bias_relu_for_small_and_blocked_sizes() {
        for rows in [3, 2 * BLOCK_ROWS + 17] {
            let x1 = rand(&[rows, 5], 1);
            let x2 = rand(&[rows, 3], 2);
            let w1 = rand(&[4, 5], 3);
            let w2 = rand(&[4, 3], 4);
            let b = rand(&[4], 5);
            let y = Tensor::linear(&[&x1, &x2], &[&w1, &w2], Some(&b), Activation::Relu);
            let x = Tensor::concat(&[&x1, &x2], 1);
            let w = Tensor::concat(&[&w1, &w2], 1);
            let expect = x.matmul_t(Transpose::No, &w, Transpose::Yes).add(&b).relu();
            assert!(y.max_abs_diff(&expect) < 1e-5, "rows {rows}");
        }
    }
}
