//! Exact (erf) GELU for the frozen teacher, forward only: `gelu(x) = x * 0.5 * (1 + erf(x / sqrt 2))`,
//! PyTorch's `nn.GELU()` default (not the tanh approximation).
//!
//! `erf` comes from a constant table: nodes every 1/512 on [0, 6], each computed once in f64
//! (Taylor series below 2.5, the continued fraction of erfc above), and cubic Hermite
//! interpolation with the exact derivative `2/sqrt(pi) exp(-z^2)` in between. The
//! interpolation error is below 1e-12, far under f32 resolution, and a lookup is a handful of
//! flops (the MLPs of ViT-S/8 at stride 4 evaluate 18 million GELUs per image).

use std::sync::OnceLock;

use rayon::prelude::*;

use crate::tensor::Tensor;

/// Nodes per unit of `z`.
const PER_UNIT: f64 = 512.0;
/// Beyond this, `erf(z) = 1` in f64 (erfc(6) = 2e-17).
const Z_MAX: f64 = 6.0;
const TWO_OVER_SQRT_PI: f64 = std::f64::consts::FRAC_2_SQRT_PI;

/// `erf(z)` in f64 by series (z < 2.5) or continued fraction (z >= 2.5); slow, for the table.
fn erf_reference(z: f64) -> f64 {
    if z < 0.0 {
        return -erf_reference(-z);
    }
    if z < 2.5 {
        // erf z = 2/sqrt(pi) sum_n (-1)^n z^(2n+1) / (n! (2n+1)); terms peak near 200 at 2.5,
        // so about 3 of f64's 16 digits are lost to cancellation.
        let (mut term, mut sum, z2) = (z, z, z * z);
        for n in 1..200 {
            term *= -z2 / n as f64;
            let add = term / (2 * n + 1) as f64;
            sum += add;
            if add.abs() < 1e-18 {
                break;
            }
        }
        TWO_OVER_SQRT_PI * sum
    } else {
        // erfc z = exp(-z^2)/sqrt(pi) / (z + (1/2)/(z + 1/(z + (3/2)/(z + ...)))), evaluated
        // bottom-up; 400 levels converge far beyond f64 precision for z >= 2.5.
        let mut f = z;
        for n in (1..400).rev() {
            f = z + (n as f64 / 2.0) / f;
        }
        1.0 - (-z * z).exp() / (std::f64::consts::PI.sqrt() * f)
    }
}

/// The erf table: values at `k / PER_UNIT` and their derivatives times the node spacing,
/// computed on first use. It is a constant of the mathematics, not state: every copy of the
/// crate computes the same numbers. (The derivatives are tabulated because `exp` costs more
/// than the whole interpolation.)
fn table() -> &'static [(f64, f64)] {
    static TABLE: OnceLock<Vec<(f64, f64)>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let n = (Z_MAX * PER_UNIT) as usize + 2;
        (0..n)
            .map(|k| {
                let z = k as f64 / PER_UNIT;
                (
                    erf_reference(z),
                    TWO_OVER_SQRT_PI * (-z * z).exp() / PER_UNIT,
                )
            })
            .collect()
    })
}

/// `erf(z)` to better than 1e-12 absolute (f64 in, f64 out).
pub fn erf(z: f64) -> f64 {
    let a = z.abs();
    if a >= Z_MAX {
        return z.signum();
    }
    let s = a * PER_UNIT;
    let k = s as usize;
    let u = s - k as f64;
    let t = table();
    let ((v0, d0), (v1, d1)) = (t[k], t[k + 1]);
    // Cubic Hermite basis on [0, 1].
    let (u2, u3) = (u * u, u * u * u);
    let v = (2.0 * u3 - 3.0 * u2 + 1.0) * v0
        + (u3 - 2.0 * u2 + u) * d0
        + (-2.0 * u3 + 3.0 * u2) * v1
        + (u3 - u2) * d1;
    v.copysign(z)
}

/// GELU of one value (exact, erf-based).
#[inline]
pub fn gelu_scalar(x: f32) -> f32 {
    let x = x as f64;
    (x * 0.5 * (1.0 + erf(x * std::f64::consts::FRAC_1_SQRT_2))) as f32
}

/// Exact GELU of every element (any shape, CPU), in parallel.
pub fn gelu(x: &Tensor) -> Tensor {
    let _ = table();
    let mut out = x.data().to_vec();
    out.par_chunks_mut(1 << 14)
        .for_each(|c| c.iter_mut().for_each(|v| *v = gelu_scalar(*v)));
    Tensor::from_vec(out, x.shape())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_known_values() {
        // Values from Abramowitz & Stegun table 7.1 / high-precision references.
        let cases = [
            (0.0, 0.0),
            (0.1, 0.112_462_916_018_284_9),
            (0.5, 0.520_499_877_813_046_5),
            (1.0, 0.842_700_792_949_714_9),
            (1.5, 0.966_105_146_475_310_7),
            (2.0, 0.995_322_265_018_952_7),
            (2.5, 0.999_593_047_982_555),
            (3.0, 0.999_977_909_503_001_4),
            (4.0, 0.999_999_984_582_742_1),
        ];
        for (z, e) in cases {
            assert!(
                (erf(z) - e).abs() < 1e-12,
                "erf({z}) = {}, expected {e}",
                erf(z)
            );
            assert!((erf(-z) + e).abs() < 1e-12);
            assert!((erf_reference(z) - e).abs() < 1e-13, "reference erf({z})");
        }
    }

    #[test]
    fn interpolation_agrees_with_reference_between_nodes() {
        let worst = (0..20_000)
            .map(|i| i as f64 * 0.000_31 + 0.000_07)
            .map(|z| (erf(z) - erf_reference(z)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-12, "worst interpolation error {worst}");
    }

    #[test]
    fn gelu_values() {
        // torch.nn.functional.gelu(torch.tensor([-3., -1., 0., 0.5, 2.], dtype=torch.float64))
        let xs = [-3.0f32, -1.0, 0.0, 0.5, 2.0];
        let expect = [
            -0.004_049_694_094_890_3,
            -0.158_655_253_931_457,
            0.0,
            0.345_731_230_637_006_56,
            1.954_499_736_103_641_6,
        ];
        let y = gelu(&Tensor::from_slice(&xs, &[5]));
        for (a, b) in y.data().iter().zip(expect) {
            assert!((*a as f64 - b).abs() < 1e-7, "{a} vs {b}");
        }
    }
}
