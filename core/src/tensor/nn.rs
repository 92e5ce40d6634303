//! Kernels of neural-network ops that are more than one elementwise step: softmax,
//! log-softmax, layer norm and cross-entropy, each with its backward.

use rayon::prelude::*;

#[cfg(feature = "wgpu")]
use super::Storage;
use super::{GpuLineOp, Tensor};

/// The GPU buffer of a tensor already checked to be on the GPU.
#[cfg(feature = "wgpu")]
fn gpu(t: &Tensor) -> &crate::backend::wgpu::GpuBuffer {
    match t.storage() {
        Storage::Wgpu(b) => b,
        Storage::Cpu(_) => unreachable!("checked by assert_same_device"),
    }
}
use crate::shape::{self, split_at_axis};

/// Visits every 1-D line along `axis` of a row-major tensor: `f(line_start, stride, len)`.
fn lines(shape: &[usize], axis: usize) -> impl Iterator<Item = (usize, usize, usize)> {
    let (outer, len, inner) = split_at_axis(shape, axis);
    (0..outer * inner).map(move |k| ((k / inner) * len * inner + k % inner, inner, len))
}

impl Tensor {
    /// Softmax along `axis`.
    pub fn softmax(&self, axis: isize) -> Tensor {
        self.log_softmax(axis).exp()
    }

    /// Log-softmax along `axis`, stable (max subtracted).
    pub fn log_softmax(&self, axis: isize) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        if let Some(t) = self.on_gpu_along(GpuLineOp::LogSoftmax, ax, None, self.shape()) {
            return t;
        }
        let x = self.data();
        let mut out = vec![0.0; x.len()];
        for (start, stride, len) in lines(self.shape(), ax) {
            let at = |l: usize| start + l * stride;
            let m = (0..len).map(|l| x[at(l)]).fold(f32::NEG_INFINITY, f32::max);
            // (x - m) - log(sum) keeps precision for large logits, unlike x - (m + log(sum)).
            let log_sum = (0..len).map(|l| (x[at(l)] - m).exp()).sum::<f32>().ln();
            (0..len).for_each(|l| out[at(l)] = (x[at(l)] - m) - log_sum);
        }
        Tensor::from_vec(out, self.shape())
    }

    /// Gradient of log-softmax along `axis`: `g - softmax * sum(g)`, where `self` is the
    /// log-softmax output.
    pub fn log_softmax_backward(&self, axis: isize, grad: &Tensor) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        let op = GpuLineOp::LogSoftmaxBackward;
        if let Some(t) = self.on_gpu_along(op, ax, Some(grad), self.shape()) {
            return t;
        }
        let (y, g) = (self.data(), grad.data());
        let mut out = vec![0.0; y.len()];
        for (start, stride, len) in lines(self.shape(), ax) {
            let at = |l: usize| start + l * stride;
            let s: f32 = (0..len).map(|l| g[at(l)]).sum();
            (0..len).for_each(|l| out[at(l)] = g[at(l)] - y[at(l)].exp() * s);
        }
        Tensor::from_vec(out, self.shape())
    }

    /// Gradient of softmax along `axis`: `y * (g - sum(g * y))`, where `self` is the output.
    pub fn softmax_backward(&self, axis: isize, grad: &Tensor) -> Tensor {
        let ax = shape::axis(axis, self.rank());
        let op = GpuLineOp::SoftmaxBackward;
        if let Some(t) = self.on_gpu_along(op, ax, Some(grad), self.shape()) {
            return t;
        }
        let (y, g) = (self.data(), grad.data());
        let mut out = vec![0.0; y.len()];
        for (start, stride, len) in lines(self.shape(), ax) {
            let at = |l: usize| start + l * stride;
            let s: f32 = (0..len).map(|l| g[at(l)] * y[at(l)]).sum();
            (0..len).for_each(|l| out[at(l)] = y[at(l)] * (g[at(l)] - s));
        }
        Tensor::from_vec(out, self.shape())
    }

    /// Layer normalisation over the last axis with affine `weight`, `bias` (both [D]):
    /// returns (output, stats), stats `[2, rows]`: each row's mean, then its reciprocal
    /// standard deviation, which backward needs.
    pub fn layer_norm(&self, weight: &Tensor, bias: &Tensor, eps: f32) -> (Tensor, Tensor) {
        let d = self.dim(-1);
        assert!(
            weight.shape() == [d] && bias.shape() == [d],
            "layer_norm over {d} features with weight {:?}, bias {:?}",
            weight.shape(),
            bias.shape()
        );
        let rows = self.numel() / d;
        #[cfg(feature = "wgpu")]
        if let Storage::Wgpu(x) = self.storage() {
            self.assert_same_device(weight, "layer_norm");
            self.assert_same_device(bias, "layer_norm");
            let (out, stats) = x.layer_norm(gpu(weight), gpu(bias), rows, d, eps);
            return (
                Tensor::from_storage(Storage::Wgpu(out), self.shape()),
                Tensor::from_storage(Storage::Wgpu(stats), &[2, rows]),
            );
        }
        let (x, w, b) = (self.data(), weight.data(), bias.data());
        let mut out = vec![0.0; x.len()];
        let mut stats = vec![0.0; 2 * rows];
        let (mean, rstd) = stats.split_at_mut(rows);
        out.par_chunks_mut(d)
            .zip(mean.par_iter_mut().zip(rstd.par_iter_mut()))
            .zip(x.par_chunks(d))
            .for_each(|((o, (m, r)), x)| {
                let mu = x.iter().sum::<f32>() / d as f32;
                let var = x.iter().map(|v| (v - mu) * (v - mu)).sum::<f32>() / d as f32;
                let rs = 1.0 / (var + eps).sqrt();
                o.iter_mut()
                    .enumerate()
                    .for_each(|(i, o)| *o = (x[i] - mu) * rs * w[i] + b[i]);
                (*m, *r) = (mu, rs);
            });
        (
            Tensor::from_vec(out, self.shape()),
            Tensor::from_vec(stats, &[2, rows]),
        )
    }

    /// Gradients of [`Tensor::layer_norm`] (self is the forward input, `stats` its second
    /// output): (dx, dweight, dbias).
    pub fn layer_norm_backward(
        &self,
        weight: &Tensor,
        stats: &Tensor,
        grad: &Tensor,
    ) -> (Tensor, Tensor, Tensor) {
        let d = self.dim(-1);
        let rows = self.numel() / d;
        assert_eq!(
            stats.shape(),
            [2, rows],
            "layer_norm_backward: stats of another input"
        );
        #[cfg(feature = "wgpu")]
        if let Storage::Wgpu(x) = self.storage() {
            for other in [weight, stats, grad] {
                self.assert_same_device(other, "layer_norm_backward");
            }
            let (dx, dw, db) = x.layer_norm_backward(gpu(weight), gpu(stats), gpu(grad), rows, d);
            return (
                Tensor::from_storage(Storage::Wgpu(dx), self.shape()),
                Tensor::from_storage(Storage::Wgpu(dw), &[d]),
                Tensor::from_storage(Storage::Wgpu(db), &[d]),
            );
        }
        let (x, w, g) = (self.data(), weight.data(), grad.data());
        let (mean, rstd) = stats.data().split_at(rows);
        let mut dx = vec![0.0; x.len()];
        let mut dw = vec![0.0; d];
        let mut db = vec![0.0; d];
        for (r, (dxr, (xr, gr))) in dx
            .chunks_mut(d)
            .zip(x.chunks(d).zip(g.chunks(d)))
            .enumerate()
        {
            let (mu, rs) = (mean[r], rstd[r]);
            let mut sum_gw = 0.0;
            let mut sum_gw_xhat = 0.0;
            for i in 0..d {
                let xhat = (xr[i] - mu) * rs;
                let gw = gr[i] * w[i];
                sum_gw += gw;
                sum_gw_xhat += gw * xhat;
                dw[i] += gr[i] * xhat;
                db[i] += gr[i];
            }
            for i in 0..d {
                let xhat = (xr[i] - mu) * rs;
                dxr[i] = rs * (gr[i] * w[i] - (sum_gw + xhat * sum_gw_xhat) / d as f32);
            }
        }
        (
            Tensor::from_vec(dx, self.shape()),
            Tensor::from_vec(dw, &[d]),
            Tensor::from_vec(db, &[d]),
        )
    }

    /// Mean cross-entropy of `self` (logits [N, C]) against class ids `targets` [N]; also
    /// returns the log-softmax, which backward needs.
    pub fn cross_entropy(&self, targets: &[usize]) -> (Tensor, Tensor) {
        assert_eq!(
            self.rank(),
            2,
            "cross_entropy logits must be [N, C], got {:?}",
            self.shape()
        );
        let (n, c) = (self.shape()[0], self.shape()[1]);
        assert_eq!(
            targets.len(),
            n,
            "cross_entropy: {} targets for {n} rows",
            targets.len()
        );
        if let Some((i, &t)) = targets.iter().enumerate().find(|(_, &t)| t >= c) {
            panic!("cross_entropy target {t} at row {i} is not below the class count {c}");
        }
        let logp = self.log_softmax(1);
        if logp.device() != crate::Device::Cpu {
            let picked = logp.gather(1, targets, &[n, 1]);
            return (picked.sum_all().mul_scalar(-1.0 / n as f32), logp);
        }
        let lp = logp.data();
        let loss: f64 = targets
            .iter()
            .enumerate()
            .map(|(i, &t)| -(lp[i * c + t] as f64))
            .sum();
        (Tensor::scalar((loss / n as f64) as f32), logp)
    }

    /// Gradient of mean cross-entropy w.r.t. the logits, given the forward log-softmax `self`
    /// and the scalar upstream gradient `g` (on the same device): `(softmax - onehot) g / N`.
    pub fn cross_entropy_backward(&self, targets: &[usize], g: &Tensor) -> Tensor {
        let (n, c) = (self.shape()[0], self.shape()[1]);
        if self.device() != crate::Device::Cpu {
            let scale = g.reshape(&[1, 1]).mul_scalar(1.0 / n as f32);
            let mut onehot = vec![0.0; n * c];
            targets
                .iter()
                .enumerate()
                .for_each(|(i, &t)| onehot[i * c + t] = 1.0);
            let onehot = Tensor::from_vec(onehot, &[n, c]).to_device(&self.device());
            return self.exp().mul(&scale).sub(&onehot.mul(&scale));
        }
        let scale = g.item() / n as f32;
        let mut out: Vec<f32> = self.data().iter().map(|&l| l.exp() * scale).collect();
        targets
            .iter()
            .enumerate()
            .for_each(|(i, &t)| out[i * c + t] -= scale);
        Tensor::from_vec(out, &[n, c])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softmax_rows_sum_to_one() {
        let t = Tensor::from_vec(vec![1., 2., 3., 1000., 1000., 1000.], &[2, 3]);
        let s = t.softmax(-1);
        assert!((s.data()[..3].iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((s.data()[3] - 1.0 / 3.0).abs() < 1e-6);
        // Along axis 0 too.
        let s0 = t.softmax(0);
        assert!((s0.data()[0] + s0.data()[3] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn layer_norm_standardises_rows() {
        let t = Tensor::from_vec(vec![1., 2., 3., 4.], &[1, 4]);
        let (y, _) = t.layer_norm(&Tensor::ones(&[4]), &Tensor::zeros(&[4]), 1e-5);
        assert!(y.data().iter().sum::<f32>().abs() < 1e-5);
        assert!((y.data().iter().map(|v| v * v).sum::<f32>() / 4.0 - 1.0).abs() < 1e-3);
    }

    #[test]
    fn cross_entropy_of_uniform_logits_is_log_c() {
        let (l, _) = Tensor::zeros(&[3, 4]).cross_entropy(&[0, 1, 3]);
        assert!((l.item() - 4f32.ln()).abs() < 1e-6);
    }
}
