//! Resampling with PyTorch's `F.interpolate` semantics (`align_corners=False`, no antialias):
//! bicubic for the position-embedding grid, bilinear for resizing feature maps.

use crate::tensor::Tensor;

/// How the source coordinate of an output pixel is computed: `src = ratio (dst + 0.5) - 0.5`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ratio {
    /// `ratio = in / out` (`F.interpolate(size=...)`, timm with `antialias=False`).
    Size,
    /// `ratio = 1 / scale` for a given scale factor (`F.interpolate(scale_factor=s,
    /// recompute_scale_factor=False)`; the DINO extractor passes `(grid + 0.1) / old_grid`).
    Scale(f64),
}

impl Ratio {
    /// PyTorch computes the ratio in f64 and uses it as f32 (`compute_scales_value<float>`).
    fn value(self, input: usize, output: usize) -> f32 {
        match self {
            Ratio::Size => (input as f64 / output as f64) as f32,
            Ratio::Scale(s) => (1.0 / s) as f32,
        }
    }
}

/// Keys' cubic convolution kernel with PyTorch's `A = -0.75`: weights of the taps at
/// `floor(src) - 1 ..= floor(src) + 2` for fractional offset `t`.
fn cubic_weights(t: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let near = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let far = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [far(t + 1.0), near(t), near(1.0 - t), far(2.0 - t)]
}

/// Per output index: the four (clamped) source indices and their weights.
fn cubic_taps(input: usize, output: usize, ratio: Ratio) -> Vec<([usize; 4], [f32; 4])> {
    let r = ratio.value(input, output);
    (0..output)
        .map(|o| {
            // Bicubic does not clamp negative source coordinates (unlike bilinear).
            let real = r * (o as f32 + 0.5) - 0.5;
            let i = real.floor();
            let w = cubic_weights(real - i);
            let clamp = |k: isize| k.clamp(0, input as isize - 1) as usize;
            let i = i as isize;
            ([clamp(i - 1), clamp(i), clamp(i + 1), clamp(i + 2)], w)
        })
        .collect()
}

/// Bicubic resampling of a grid of vectors `[h, w, C]` (row-major, channels last) to
/// `[oh, ow, C]`, each axis with its own [`Ratio`]; equals
/// `F.interpolate(x.permute(2, 0, 1)[None], ..., mode="bicubic", align_corners=False)`.
pub fn bicubic_grid(
    x: &[f32],
    (h, w, c): (usize, usize, usize),
    (oh, ow): (usize, usize),
    ry: Ratio,
    rx: Ratio,
) -> Vec<f32> {
    assert_eq!(
        x.len(),
        h * w * c,
        "bicubic_grid: {} values for a {h}x{w}x{c} grid",
        x.len()
    );
    let ty = cubic_taps(h, oh, ry);
    let tx = cubic_taps(w, ow, rx);
    let mut out = vec![0.0f32; oh * ow * c];
    for (oy, (iy, wy)) in ty.iter().enumerate() {
        for (ox, (ix, wx)) in tx.iter().enumerate() {
            let dst = &mut out[(oy * ow + ox) * c..(oy * ow + ox + 1) * c];
            for (a, &yy) in iy.iter().enumerate() {
                for (b, &xx) in ix.iter().enumerate() {
                    let wgt = wy[a] * wx[b];
                    let src = &x[(yy * w + xx) * c..(yy * w + xx + 1) * c];
                    dst.iter_mut().zip(src).for_each(|(d, s)| *d += wgt * s);
                }
            }
        }
    }
    out
}

/// Per output index: (low source index, high source index, weight of the high one).
fn linear_taps(input: usize, output: usize) -> Vec<(usize, usize, f32)> {
    let r = Ratio::Size.value(input, output);
    (0..output)
        .map(|o| {
            let real = (r * (o as f32 + 0.5) - 0.5).max(0.0);
            let i0 = real as usize;
            let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
            (i0, i1, real - i0 as f32)
        })
        .collect()
}

/// Bilinear resize of feature maps `[B, h, w, C]` to `[B, oh, ow, C]` with
/// `F.interpolate(mode="bilinear", align_corners=False)` semantics (channels last here).
pub fn resize_bilinear(x: &Tensor, oh: usize, ow: usize) -> Tensor {
    assert_eq!(
        x.rank(),
        4,
        "resize_bilinear expects [B, h, w, C], got {:?}",
        x.shape()
    );
    let (b, h, w, c) = (x.shape()[0], x.shape()[1], x.shape()[2], x.shape()[3]);
    let (ty, tx) = (linear_taps(h, oh), linear_taps(w, ow));
    let d = x.data();
    let mut out = vec![0.0f32; b * oh * ow * c];
    for n in 0..b {
        let img = &d[n * h * w * c..(n + 1) * h * w * c];
        for (oy, &(y0, y1, ly)) in ty.iter().enumerate() {
            for (ox, &(x0, x1, lx)) in tx.iter().enumerate() {
                let o = ((n * oh + oy) * ow + ox) * c;
                let at = |yy: usize, xx: usize| &img[(yy * w + xx) * c..(yy * w + xx + 1) * c];
                let (p00, p01, p10, p11) = (at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1));
                for k in 0..c {
                    let top = (1.0 - lx) * p00[k] + lx * p01[k];
                    let bottom = (1.0 - lx) * p10[k] + lx * p11[k];
                    out[o + k] = (1.0 - ly) * top + ly * bottom;
                }
            }
        }
    }
    Tensor::from_vec(out, &[b, oh, ow, c])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bicubic_at_same_size_is_identity_and_constants_stay_constant() {
        let x: Vec<f32> = (0..4 * 5 * 2).map(|i| (i as f32 * 0.3).sin()).collect();
        let y = bicubic_grid(&x, (4, 5, 2), (4, 5), Ratio::Size, Ratio::Size);
        x.iter()
            .zip(&y)
            .for_each(|(a, b)| assert!((a - b).abs() < 1e-6));
        let ones = vec![1.0f32; 16];
        let up = bicubic_grid(
            &ones,
            (4, 4, 1),
            (7, 9),
            Ratio::Scale(7.1 / 4.0),
            Ratio::Size,
        );
        up.iter().for_each(|v| assert!((v - 1.0).abs() < 1e-6));
    }

    #[test]
    fn bilinear_matches_hand_computed_values() {
        // F.interpolate(torch.tensor([[[[0., 1.], [2., 3.]]]]), size=(4, 4), mode="bilinear")
        let x = Tensor::from_vec(vec![0., 1., 2., 3.], &[1, 2, 2, 1]);
        let y = resize_bilinear(&x, 4, 4);
        let expect = [
            0., 0.25, 0.75, 1., 0.5, 0.75, 1.25, 1.5, 1.5, 1.75, 2.25, 2.5, 2., 2.25, 2.75, 3.,
        ];
        y.data()
            .iter()
            .zip(expect)
            .for_each(|(a, b)| assert!((a - b).abs() < 1e-6, "{a} vs {b}"));
    }
}
