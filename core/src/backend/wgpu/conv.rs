//! The im2col unfolding of 2-D convolution and its adjoint (see `conv.wgsl`); the tensor
//! ops (`tensor/conv.rs`) pair them with the matmul kernel.

use super::buffer::{u32_of, GpuBuffer};
use super::kernels::Kernel;

/// The sizes of one convolution's unfolding: input `[cin, h, w]` per image, kernel
/// `kh x kw`, output `ho x wo`.
#[derive(Clone, Copy, Debug)]
pub struct Unfold {
    pub cin: usize,
    pub h: usize,
    pub w: usize,
    pub kh: usize,
    pub kw: usize,
    pub ho: usize,
    pub wo: usize,
    pub stride: usize,
    pub padding: usize,
}

impl Unfold {
    /// Elements of one image's columns `[cin * kh * kw, ho * wo]`.
    pub fn col_len(&self) -> usize {
        self.cin * self.kh * self.kw * self.ho * self.wo
    }

    fn params(&self, count: usize, first: usize, mode: u32) -> [u32; 12] {
        [
            u32_of(count, "images"),
            u32_of(self.cin, "channels"),
            u32_of(self.h, "height"),
            u32_of(self.w, "width"),
            u32_of(self.kh, "kernel height"),
            u32_of(self.kw, "kernel width"),
            u32_of(self.ho, "output height"),
            u32_of(self.wo, "output width"),
            u32_of(self.stride, "stride"),
            u32_of(self.padding, "padding"),
            u32_of(first, "first image"),
            mode,
        ]
    }
}

impl GpuBuffer {
    /// The columns `[count, cin * kh * kw, ho * wo]` of images `first..first + count` of
    /// `self` (images `[cin, h, w]`).
    pub fn im2col(&self, u: &Unfold, first: usize, count: usize) -> GpuBuffer {
        let dev = self.device();
        assert!(
            (first + count) * u.cin * u.h * u.w <= self.len(),
            "wgpu im2col: images {first}..{} of a buffer of {}",
            first + count,
            self.len()
        );
        let n = count * u.col_len();
        let out = dev.alloc(n, "im2col");
        let params = dev.uniform(&u.params(count, first, 0));
        dev.dispatch(
            Kernel::Conv,
            &[self.raw(), out.raw(), &params],
            dev.elementwise_groups(n),
        );
        out
    }

    /// The adjoint of [`GpuBuffer::im2col`]: `self` holds `count` images' columns; returns the
    /// images `[count, cin, h, w]`, each pixel the sum of the columns that read it.
    pub fn col2im(&self, u: &Unfold, count: usize) -> GpuBuffer {
        let dev = self.device();
        assert_eq!(
            self.len(),
            count * u.col_len(),
            "wgpu col2im: {} f32 for {count} images' columns",
            self.len()
        );
        let n = count * u.cin * u.h * u.w;
        let out = dev.alloc(n, "col2im");
        let params = dev.uniform(&u.params(count, 0, 1));
        dev.dispatch(
            Kernel::Conv,
            &[self.raw(), out.raw(), &params],
            dev.elementwise_groups(n),
        );
        out
    }
}
