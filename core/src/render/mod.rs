//! Volume rendering: sample placement along rays (stratified, hierarchical) and compositing
//! ([`composite`]: one fused op for weights and every head's composite, with its backward).
//!
//! Conventions follow the NeRF code the SNeRL reference builds on: `t` from `near` to `far`
//! linearly, stratified jitter within the intervals between midpoints, the last interval
//! 1e10 long, intervals scaled by the direction's norm.

pub mod composite;
#[cfg(test)]
mod tests;

pub use composite::{
    composite, composite_reference, CompositeInput, Composited, TRANSMITTANCE_EPS,
};

use crate::rng::Rng;
use crate::tensor::Tensor;

/// Length of the last interval of each ray (the NeRF code's "infinity").
pub const FAR_INTERVAL: f32 = 1e10;

/// Sample depths `[R, S]`: `S` evenly spaced from `near` to `far` (`perturb`: stratified jitter
/// inside each interval between midpoints, drawn from `rng`).
pub fn stratified_depths(
    rays: usize,
    samples: usize,
    near: f32,
    far: f32,
    rng: Option<&mut Rng>,
) -> Tensor {
    let base: Vec<f32> = (0..samples)
        .map(|i| {
            let t = if samples > 1 {
                i as f32 / (samples - 1) as f32
            } else {
                0.0
            };
            near * (1.0 - t) + far * t
        })
        .collect();
    let mut out = Vec::with_capacity(rays * samples);
    match rng {
        None => (0..rays).for_each(|_| out.extend_from_slice(&base)),
        Some(rng) => {
            for _ in 0..rays {
                for i in 0..samples {
                    let lower = if i == 0 {
                        base[0]
                    } else {
                        0.5 * (base[i] + base[i - 1])
                    };
                    let upper = if i + 1 == samples {
                        base[i]
                    } else {
                        0.5 * (base[i] + base[i + 1])
                    };
                    out.push(lower + (upper - lower) * rng.uniform(0.0, 1.0));
                }
            }
        }
    }
    Tensor::from_vec(out, &[rays, samples])
}

/// Interval lengths `[R, S]` of sorted depths `[R, S]`, the last one [`FAR_INTERVAL`], times the
/// norm of each ray's direction (`directions` `[R, 3]`).
pub fn intervals(depths: &Tensor, directions: &[f32]) -> Tensor {
    let (r, s) = (depths.shape()[0], depths.shape()[1]);
    let z = depths.data();
    let mut out = vec![0.0f32; r * s];
    for ri in 0..r {
        let d = &directions[ri * 3..ri * 3 + 3];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        for i in 0..s {
            let len = if i + 1 < s {
                z[ri * s + i + 1] - z[ri * s + i]
            } else {
                FAR_INTERVAL
            };
            out[ri * s + i] = len * norm;
        }
    }
    Tensor::from_vec(out, &[r, s])
}

/// Points `[R * S, 3]` at `o + t d` and the (unit) direction of each point `[R * S, 3]`.
pub fn sample_points(origins: &[f32], directions: &[f32], depths: &Tensor) -> (Tensor, Tensor) {
    let (r, s) = (depths.shape()[0], depths.shape()[1]);
    let z = depths.data();
    let mut pts = Vec::with_capacity(r * s * 3);
    let mut dirs = Vec::with_capacity(r * s * 3);
    for ri in 0..r {
        let o = &origins[ri * 3..ri * 3 + 3];
        let d = &directions[ri * 3..ri * 3 + 3];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
        for i in 0..s {
            let t = z[ri * s + i];
            pts.extend((0..3).map(|k| o[k] + d[k] * t));
            dirs.extend((0..3).map(|k| d[k] / norm));
        }
    }
    (
        Tensor::from_vec(pts, &[r * s, 3]),
        Tensor::from_vec(dirs, &[r * s, 3]),
    )
}

/// Samples along a set of rays, on the device that renders them.
pub struct Samples {
    /// Depths `[R, S]`, ascending along each ray.
    pub depths: Tensor,
    /// Points `o + t d` `[R * S, 3]`.
    pub points: Tensor,
    /// Each point's ray direction, of unit length `[R * S, 3]`.
    pub directions: Tensor,
    /// Interval lengths `[R, S]` ([`intervals`]).
    pub intervals: Tensor,
}

/// Places `depths` `[R, S]` along rays from `origins` `[R, 3]` in `directions` `[R, 3]`,
/// all on one device: on the CPU by [`sample_points`] and [`intervals`], on wgpu by one
/// kernel.
pub fn place_samples(origins: &Tensor, directions: &Tensor, depths: &Tensor) -> Samples {
    let rays = depths.shape()[0];
    assert!(
        origins.shape() == [rays, 3] && directions.shape() == [rays, 3],
        "place_samples: origins {:?} and directions {:?} for depths {:?}",
        origins.shape(),
        directions.shape(),
        depths.shape()
    );
    #[cfg(feature = "wgpu")]
    if let Some(d) = depths.gpu_buffer() {
        let s = depths.shape()[1];
        let (o, dirs) = (
            origins.expect_gpu("place_samples"),
            directions.expect_gpu("place_samples"),
        );
        let (points, units, lengths) = d.place_samples(o, dirs, rays, FAR_INTERVAL);
        return Samples {
            depths: depths.clone(),
            points: Tensor::from_gpu(points, &[rays * s, 3]),
            directions: Tensor::from_gpu(units, &[rays * s, 3]),
            intervals: Tensor::from_gpu(lengths, &[rays, s]),
        };
    }
    let (points, units) = sample_points(origins.data(), directions.data(), depths);
    Samples {
        intervals: intervals(depths, directions.data()),
        depths: depths.clone(),
        points,
        directions: units,
    }
}

/// Hierarchical sampling: the coarse `depths` `[R, S]` (ascending) merged with `n` depths
/// drawn by [`sample_pdf`] from their compositing `weights` `[R, S]` (all but the first and
/// last, over the depths' midpoints, as NeRF does) at [`pdf_draws`] from `rng`: `[R, S + n]`,
/// ascending, on the device of `weights`. The draws come from the host on every device, so
/// a seed gives the same depths on each.
pub fn hierarchical_depths(
    depths: &Tensor,
    weights: &Tensor,
    n: usize,
    rng: Option<&mut Rng>,
) -> Tensor {
    let (r, s) = (depths.shape()[0], depths.shape()[1]);
    assert!(
        s >= 2 && weights.shape() == [r, s],
        "hierarchical_depths: weights {:?} for depths {:?} (at least 2 per ray)",
        weights.shape(),
        depths.shape()
    );
    let draws = pdf_draws(r, n, rng);
    #[cfg(feature = "wgpu")]
    if let Some(w) = weights.gpu_buffer() {
        // Draws ascending along each ray: the kernel then finds every draw's interval, and
        // merges its depths, in one walk (the sort changes no depth, only their order).
        let mut sorted = draws.into_vec();
        sorted
            .chunks_mut(n.max(1))
            .for_each(|row| row.sort_by(f32::total_cmp));
        let dev = w.device();
        let coarse = depths.to_device(&crate::Device::Wgpu(dev.clone()));
        let merged = coarse
            .expect_gpu("hierarchical_depths")
            .hierarchical_depths(w, &dev.upload(&sorted), r);
        return Tensor::from_gpu(merged, &[r, s + n]);
    }
    let bins = midpoints(depths);
    let w = weights.slice(1, 1, s - 1);
    merge_sorted(depths, &sample_pdf(&bins, &w, &draws))
}

/// The uniform draws of hierarchical sampling `[R, n]`: from `rng` ray by ray, or evenly
/// spaced quantiles `0 ..= 1` without one.
pub fn pdf_draws(rays: usize, n: usize, mut rng: Option<&mut Rng>) -> Tensor {
    let mut out = Vec::with_capacity(rays * n);
    for _ in 0..rays {
        for j in 0..n {
            out.push(match rng.as_deref_mut() {
                Some(rng) => rng.uniform(0.0, 1.0),
                None if n > 1 => j as f32 / (n - 1) as f32,
                None => 0.0,
            });
        }
    }
    Tensor::from_vec(out, &[rays, n])
}

/// NeRF's `sample_pdf`: depths `[R, n]` at the uniform `draws` `[R, n]`, by inverting the
/// piecewise-constant CDF of `weights` `[R, B-1]` over `bins` `[R, B]`.
pub fn sample_pdf(bins: &Tensor, weights: &Tensor, draws: &Tensor) -> Tensor {
    let (r, nb) = (bins.shape()[0], bins.shape()[1]);
    let n = draws.shape()[1];
    assert!(
        weights.shape() == [r, nb - 1] && draws.shape()[0] == r,
        "sample_pdf: weights {:?} and draws {:?} for bins {:?}",
        weights.shape(),
        draws.shape(),
        bins.shape()
    );
    let (b, w, u) = (bins.data(), weights.data(), draws.data());
    let mut out = Vec::with_capacity(r * n);
    let mut cdf = vec![0.0f32; nb];
    for ri in 0..r {
        let wr = &w[ri * (nb - 1)..(ri + 1) * (nb - 1)];
        let br = &b[ri * nb..(ri + 1) * nb];
        let total: f32 = wr.iter().map(|v| v + 1e-5).sum();
        cdf[0] = 0.0;
        for i in 0..nb - 1 {
            cdf[i + 1] = cdf[i] + (wr[i] + 1e-5) / total;
        }
        for &u in &u[ri * n..(ri + 1) * n] {
            // First index with cdf > u (searchsorted right).
            let inds = cdf.partition_point(|&c| c <= u);
            let below = inds.saturating_sub(1);
            let above = inds.min(nb - 1);
            let denom = cdf[above] - cdf[below];
            let denom = if denom < 1e-5 { 1.0 } else { denom };
            let t = (u - cdf[below]) / denom;
            out.push(br[below] + t * (br[above] - br[below]));
        }
    }
    Tensor::from_vec(out, &[r, n])
}

/// Merges two depth sets per ray and sorts them: `[R, A]` and `[R, B]` -> `[R, A + B]`.
pub fn merge_sorted(a: &Tensor, b: &Tensor) -> Tensor {
    let (r, na, nb) = (a.shape()[0], a.shape()[1], b.shape()[1]);
    let mut out = Vec::with_capacity(r * (na + nb));
    for ri in 0..r {
        let mut row: Vec<f32> = a.data()[ri * na..(ri + 1) * na]
            .iter()
            .chain(&b.data()[ri * nb..(ri + 1) * nb])
            .copied()
            .collect();
        row.sort_by(f32::total_cmp);
        out.extend(row);
    }
    Tensor::from_vec(out, &[r, na + nb])
}

/// Midpoints of consecutive depths `[R, S]` -> `[R, S - 1]`.
pub fn midpoints(depths: &Tensor) -> Tensor {
    let (r, s) = (depths.shape()[0], depths.shape()[1]);
    let z = depths.data();
    let mut out = Vec::with_capacity(r * (s - 1));
    for ri in 0..r {
        for i in 0..s - 1 {
            out.push(0.5 * (z[ri * s + i] + z[ri * s + i + 1]));
        }
    }
    Tensor::from_vec(out, &[r, s - 1])
}
