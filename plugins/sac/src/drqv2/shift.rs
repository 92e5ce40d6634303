//! DrQ-v2's random shift augmentation (`RandomShiftsAug`): pad each image by `pad` pixels,
//! replicating its border, and cut the original size back out at a random offset in
//! `0..=2 pad` along each axis, one offset per transition (all its channels alike).
//!
//! DrQ-v2 does the cut with `grid_sample` on a grid that lands on pixel centres, so its
//! bilinear weights are 0 and 1 and the result is this integer cut (to float rounding).

use snerl_core::{Rng, Tensor};

/// One offset per transition: (x, y), each in `0..=2 pad` (the order of DrQ-v2's draw).
pub fn draw(n: usize, pad: usize, rng: &mut Rng) -> Vec<(usize, usize)> {
    (0..n)
        .map(|_| (rng.below(2 * pad + 1), rng.below(2 * pad + 1)))
        .collect()
}

/// images [B, C, H, W] shifted by `offsets[b]` (x, y) within a `pad`-pixel replicate
/// padding: `out[b, c, i, j] = x[b, c, clamp(i + y - pad), clamp(j + x - pad)]`.
pub fn shift(images: &Tensor, offsets: &[(usize, usize)], pad: usize) -> Tensor {
    let &[b, c, h, w] = images.shape() else {
        panic!(
            "shift: images of shape {:?}, expected [B, C, H, W]",
            images.shape()
        )
    };
    assert_eq!(offsets.len(), b, "one offset per transition");
    let clamp = |v: usize, n: usize| v.saturating_sub(pad).min(n - 1);
    if images.device() != snerl_core::Device::Cpu {
        // On a GPU: one gather by the shifted images' element indices, built here.
        let mut index = Vec::with_capacity(images.numel());
        for (bi, &(dx, dy)) in offsets.iter().enumerate() {
            for ci in 0..c {
                let plane = (bi * c + ci) * h * w;
                for i in 0..h {
                    let row = plane + clamp(i + dy, h) * w;
                    index.extend((0..w).map(|j| row + clamp(j + dx, w)));
                }
            }
        }
        let n = index.len();
        return images
            .reshape(&[1, n])
            .gather(1, &index, &[1, n])
            .reshape(&[b, c, h, w]);
    }
    let src = images.data();
    let mut out = vec![0.0f32; src.len()];
    for (bi, &(dx, dy)) in offsets.iter().enumerate() {
        let cols: Vec<usize> = (0..w).map(|j| clamp(j + dx, w)).collect();
        for ci in 0..c {
            let plane = (bi * c + ci) * h * w;
            for i in 0..h {
                let row = plane + clamp(i + dy, h) * w;
                let dst = &mut out[plane + i * w..plane + (i + 1) * w];
                for (d, &j) in dst.iter_mut().zip(&cols) {
                    *d = src[row + j];
                }
            }
        }
    }
    Tensor::from_vec(out, &[b, c, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shift_moves_the_image_and_replicates_its_border() {
        // One 1-channel 3 x 4 image, values 10 * row + column.
        let x = Tensor::from_vec(
            (0..12).map(|v| (10 * (v / 4) + v % 4) as f32).collect(),
            &[1, 1, 3, 4],
        );
        // Offset (pad, pad): the image itself.
        assert_eq!(shift(&x, &[(2, 2)], 2).data(), x.data());
        // x offset pad + 1: one column left, the last column repeated; y offset 0: two rows
        // down, the first row repeated.
        let y = shift(&x, &[(3, 0)], 2);
        assert_eq!(y.data(), &[1., 2., 3., 3., 1., 2., 3., 3., 1., 2., 3., 3.]);
    }

    #[test]
    fn offsets_cover_the_padding_and_differ_between_transitions() {
        let offsets = draw(500, 4, &mut Rng::new(0));
        assert!(offsets.iter().all(|&(x, y)| x <= 8 && y <= 8));
        for v in 0..=8 {
            assert!(offsets.iter().any(|&(x, _)| x == v) && offsets.iter().any(|&(_, y)| y == v));
        }
    }
}
