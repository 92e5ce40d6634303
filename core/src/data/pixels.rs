//! Image layout conversion: environments and datasets hold u8 images [H, W, 3]; the encoder
//! reads floats [3, H, W] in [0, 1].

/// Appends images u8 [n, H, W, 3] (`pixels = H * W` each) as floats [n, 3, H, W] in [0, 1].
pub fn push_chw(images: &[u8], pixels: usize, out: &mut Vec<f32>) {
    assert_eq!(
        images.len() % (pixels * 3).max(1),
        0,
        "images of {} bytes are not whole H x W x 3 images of {pixels} pixels",
        images.len()
    );
    out.reserve(images.len());
    for image in images.chunks_exact(pixels * 3) {
        for c in 0..3 {
            out.extend(image.iter().skip(c).step_by(3).map(|&b| b as f32 / 255.0));
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn channels_move_first_and_scale_to_unit() {
        // Two 1 x 2 images: pixel (r, g, b) values.
        let hwc = [0u8, 51, 102, 153, 204, 255, 255, 0, 0, 0, 255, 0];
        let mut out = Vec::new();
        super::push_chw(&hwc, 2, &mut out);
        let want = [
            0.0, 153.0, 51.0, 204.0, 102.0, 255.0, 255.0, 0.0, 0.0, 255.0, 0.0, 0.0,
        ]
        .map(|v: f32| v / 255.0);
        assert_eq!(out, want);
    }
}
