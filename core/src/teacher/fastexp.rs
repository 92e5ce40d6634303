//! `exp` for the attention softmax without a libm call per element (the C library's `expf`
//! measured ~200 ns a call on the development machine, 66 million calls per ViT-S/8 image).

/// `e^x` for `x <= 88`, to about 1 ulp; below -87.3 the result is `e^-87.3` (1.2e-38)
/// instead of smaller (softmax of scores minus their maximum only needs x <= 0). Branch-free
/// and without library calls, so that loops over it vectorise.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n * LN2_HI is exact for |n| < 2^10 (Cody-Waite reduction).
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5 * 2^23 rounds to the nearest integer (|x LOG2E| < 2^22).
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-87.3);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Taylor to r^7 on |r| <= ln2/2: truncation 5e-9 relative.
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

#[cfg(test)]
mod tests {
    #[test]
    fn agrees_with_libm() {
        let worst = (0..200_000)
            .map(|i| -87.0 + i as f32 * 0.000_5)
            .map(|x| {
                let (a, b) = (super::exp(x) as f64, (x as f64).exp());
                ((a - b) / b).abs()
            })
            .fold(0.0, f64::max);
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert!(super::exp(-100.0) < 1.3e-38);
        assert_eq!(super::exp(0.0), 1.0);
    }
}
