//! Random and centre crops of frames (CURL's augmentation, Laskin et al. 2020; the reference's
//! `utils.random_crop` / `center_crop_image`): every image of a transition (its stacked frames
//! and views) is cut at the same place; transitions at their own places.

use snerl_core::{Rng, Tensor};

/// Top-left corners of the crops, one per transition, for the observation, the next
/// observation and (CURL) the positive view of the observation.
#[derive(Clone, Debug, PartialEq)]
pub struct Crops {
    pub obs: Vec<(usize, usize)>,
    pub next: Vec<(usize, usize)>,
    pub positive: Vec<(usize, usize)>,
}

impl Crops {
    /// `n` transitions' crops of `size` from frames of `frame`, uniform over every position
    /// (0..=frame - size on each axis), drawn from `rng`.
    pub fn draw(n: usize, frame: [usize; 2], size: [usize; 2], rng: &mut Rng) -> Crops {
        let mut corners = || -> Vec<(usize, usize)> {
            (0..n)
                .map(|_| {
                    (
                        rng.below(frame[0] - size[0] + 1),
                        rng.below(frame[1] - size[1] + 1),
                    )
                })
                .collect()
        };
        let (obs, next, positive) = (corners(), corners(), corners());
        Crops {
            obs,
            next,
            positive,
        }
    }
}

/// `images` [T * per, C, H, W] (transition t's images are rows `t * per..(t + 1) * per`),
/// each cut to `size` at its transition's corner: [T * per, C, h, w].
pub fn crop(images: &Tensor, per: usize, corners: &[(usize, usize)], size: [usize; 2]) -> Tensor {
    let sh = images.shape();
    let (n, c, h, w) = (sh[0], sh[1], sh[2], sh[3]);
    assert_eq!(
        n,
        per * corners.len(),
        "crop: {n} images for {} transitions of {per}",
        corners.len()
    );
    let [ch, cw] = size;
    if images.device() != snerl_core::Device::Cpu {
        // On a GPU: one gather by the crop's element indices, built here.
        let mut index = Vec::with_capacity(n * c * ch * cw);
        for i in 0..n {
            let (top, left) = corners[i / per];
            for channel in 0..c {
                let base = (i * c + channel) * h * w;
                for row in top..top + ch {
                    index.extend((0..cw).map(|x| base + row * w + left + x));
                }
            }
        }
        let m = index.len();
        return images
            .reshape(&[1, n * c * h * w])
            .gather(1, &index, &[1, m])
            .reshape(&[n, c, ch, cw]);
    }
    let src = images.data();
    let mut out = Vec::with_capacity(n * c * ch * cw);
    for (i, plane) in src.chunks_exact(c * h * w).enumerate() {
        let (top, left) = corners[i / per];
        for channel in plane.chunks_exact(h * w) {
            for row in top..top + ch {
                out.extend_from_slice(&channel[row * w + left..row * w + left + cw]);
            }
        }
    }
    Tensor::from_vec(out, &[n, c, ch, cw])
}

/// The centre crop (CURL's `center_crop_image`: corner `(H - h) / 2`, `(W - w) / 2`).
pub fn centre_crop(images: &Tensor, size: [usize; 2]) -> Tensor {
    let sh = images.shape();
    let corner = ((sh[2] - size[0]) / 2, (sh[3] - size[1]) / 2);
    crop(images, sh[0], &[corner], size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_cut_every_image_of_a_transition_at_its_corner() {
        let x = Tensor::from_vec(
            (0..2 * 2 * 4 * 5).map(|v| v as f32).collect(),
            &[4, 1, 4, 5],
        );
        let y = crop(&x, 2, &[(0, 0), (1, 2)], [2, 3]);
        assert_eq!(y.shape(), &[4, 1, 2, 3]);
        assert_eq!(&y.data()[..6], &[0., 1., 2., 5., 6., 7.]);
        assert_eq!(&y.data()[12..18], &[47., 48., 49., 52., 53., 54.]); // image 2, rows 1-2, cols 2-4
        let c = centre_crop(&x, [2, 3]);
        assert_eq!(&c.data()[..3], &[6., 7., 8.]);
        let mut rng = Rng::new(0);
        let d = Crops::draw(50, [6, 7], [4, 4], &mut rng);
        assert!(d.obs.iter().all(|&(a, b)| a <= 2 && b <= 3));
        assert!(d.obs.iter().any(|&(a, _)| a == 2) && d.obs != d.next);
    }
}
