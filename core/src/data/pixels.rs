//! Image layout conversion: environments and datasets hold u8 images [H, W, 3]; the encoder
//! reads floats [3, H, W] in [0, 1].

use crate::{Device, Tensor};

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

/// Images u8 [n, H, W, 3] as the tensor f32 [n, 3, H, W] in [0, 1] on `device`. A GPU gets
/// the bytes (a quarter of the floats' transfer) and converts them there, to the same values.
pub fn chw_tensor(images: &[u8], [n, h, w]: [usize; 3], device: &Device) -> Tensor {
    assert_eq!(
        images.len(),
        n * h * w * 3,
        "{n} images of {h} x {w} x 3 bytes: got {} bytes",
        images.len()
    );
    match device {
        Device::Cpu => {
            let mut out = Vec::with_capacity(images.len());
            push_chw(images, h * w, &mut out);
            Tensor::from_vec(out, &[n, 3, h, w])
        }
        #[cfg(feature = "wgpu")]
        Device::Wgpu(d) => Tensor::from_gpu(d.upload_images_chw(images, h * w), &[n, 3, h, w]),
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
