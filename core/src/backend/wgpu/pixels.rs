//! Images uploaded as bytes (see `pixels.wgsl`): a batch of frames crosses to the device as
//! u8, a quarter of its floats, and becomes the encoder's f32 [n, 3, H, W] there.

use std::borrow::Cow;

use super::buffer::{u32_of, GpuBuffer};
use super::device::WgpuDevice;
use super::kernels::Kernel;

// The kernel unpacks the bytes from little-endian words.
const _: () = assert!(
    cfg!(target_endian = "little"),
    "wgpu image upload: the kernel unpacks little-endian words"
);

impl WgpuDevice {
    /// Images u8 [n, H, W, 3] (`pixels = H * W` each) as f32 [n, 3, H, W] in [0, 1] on this
    /// device, equal to the CPU's `data::pixels::push_chw`.
    pub fn upload_images_chw(&self, images: &[u8], pixels: usize) -> GpuBuffer {
        assert!(
            pixels > 0 && images.len().is_multiple_of(3 * pixels),
            "wgpu image upload: {} bytes are not whole H x W x 3 images of {pixels} pixels",
            images.len()
        );
        let n = images.len();
        if !self.fits_binding(n) {
            // Runs of whole images whose floats fit a binding.
            let image = 3 * pixels;
            let run = self.units_per_binding(image, n / image, "image upload");
            let parts: Vec<GpuBuffer> = images
                .chunks(run * image)
                .map(|part| self.upload_images_chw(part, pixels))
                .collect();
            return self.concat(&parts);
        }
        let out = self.alloc(n, "images");
        if n == 0 {
            return out;
        }
        // The bytes in whole 4-byte words (the kernel reads u32; writes are 4-byte multiples).
        let words = n.div_ceil(4);
        let bytes = self.alloc(words, "image bytes");
        let padded: Cow<'_, [u8]> = if n.is_multiple_of(4) {
            Cow::Borrowed(images)
        } else {
            let mut v = images.to_vec();
            v.resize(words * 4, 0);
            Cow::Owned(v)
        };
        self.raw().1.write_buffer(bytes.raw(), 0, &padded);
        // The CPU's conversion, b as f32 / 255, for every byte value, uploaded once.
        let table = self.byte_table(|| (0..=255u8).map(|b| b as f32 / 255.0).collect());
        let params = self.uniform(&[u32_of(n, "elements"), u32_of(pixels, "pixels"), 0, 0]);
        self.dispatch(
            Kernel::Pixels,
            &[bytes.raw(), table, out.raw(), &params],
            self.elementwise_groups(n),
        );
        out
    }
}
