//! Gradient-norm clipping.

use crate::autograd::Param;

/// Scales all gradients so their joint L2 norm is at most `max_norm`, as
/// `torch.nn.utils.clip_grad_norm_` (factor `max_norm / (norm + 1e-6)`, applied when < 1).
/// Returns the norm before clipping.
pub fn clip_grad_norm(params: &[Param], max_norm: f32) -> f32 {
    let total: f64 = params
        .iter()
        .filter_map(Param::grad)
        .map(|g| {
            if g.device() == crate::Device::Cpu {
                g.data().iter().map(|&v| (v as f64) * (v as f64)).sum()
            } else {
                // f32 squares summed on the device; only the total comes back.
                g.mul(&g).sum_all().item() as f64
            }
        })
        .sum();
    let norm = total.sqrt() as f32;
    let factor = max_norm / (norm + 1e-6);
    if factor < 1.0 {
        for p in params {
            if let Some(g) = p.grad() {
                p.set_grad(Some(g.mul_scalar(factor)));
            }
        }
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    #[test]
    fn clipping_scales_to_the_max_norm() {
        let p = Param::new("p", Tensor::zeros(&[2]));
        p.accumulate_grad(&Tensor::from_vec(vec![3.0, 4.0], &[2]));
        assert_eq!(clip_grad_norm(&[p.clone()], 1.0), 5.0);
        let g = p.grad().unwrap();
        assert!((g.data()[0] - 0.6).abs() < 1e-5 && (g.data()[1] - 0.8).abs() < 1e-5);
        // Below the bound nothing changes.
        assert!((clip_grad_norm(&[p.clone()], 10.0) - 1.0).abs() < 1e-5);
    }
}
