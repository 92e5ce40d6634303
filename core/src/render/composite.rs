//! Volume compositing as one fused op: weights, transmittance and the composite of several
//! head outputs in one pass, and its exact gradient in one pass.
//!
//! For a ray with samples `i = 0..S`, raw densities `s_i`, interval lengths `d_i` and per-head
//! values `x_i` (the NeRF code's arithmetic):
//!
//! - `alpha_i = 1 - exp(-relu(s_i) d_i)`
//! - `T_i = prod_{j<i} (1 - alpha_j + 1e-10)` (one transmittance shared by every head)
//! - `w_i = T_i alpha_i`
//! - `out = sum_i w_i x_i + bg (1 - sum_i w_i)` for a head with a background `bg` (white: 1).
//!
//! Backward: `dL/dx_i = w_i g` for every head; for the density, with
//! `G_i = sum_{heads not detached} g . (x_i - bg)`, `dL/dalpha_k = T_k (G_k - S_k)` where
//! `S_k = sum_{i>k} G_i alpha_i prod_{k<j<i} (1 - alpha_j + 1e-10)` is accumulated back to
//! front (no division by `1 - alpha_k`, so opaque samples stay finite), and
//! `dalpha/ds = d exp(-relu(s) d) [s > 0]`.

use rayon::prelude::*;

use crate::autograd::Var;
use crate::tensor::Tensor;

/// `1 - alpha + EPS` is the per-sample transmittance factor, as in the NeRF code.
pub const TRANSMITTANCE_EPS: f32 = 1e-10;

/// One head's input to [`composite`].
#[derive(Clone)]
pub struct CompositeInput<'a> {
    /// Per-sample values `[R, S, C]`.
    pub values: &'a Var,
    /// Whether this head's loss is kept from shaping the density (weights detached for it).
    pub detach_weights: bool,
    /// Background value added with weight `1 - acc` (white background: `Some(1.0)`).
    pub background: Option<f32>,
}

/// What [`composite`] returns.
pub struct Composited {
    /// One `[R, C]` composite per input head, in order.
    pub maps: Vec<Var>,
    /// The weights `[R, S]` (values only: hierarchical sampling and depth read them).
    pub weights: Tensor,
    /// Accumulated opacity `[R]`.
    pub acc: Tensor,
}

struct HeadInfo {
    width: usize,
    offset: usize,
    detach: bool,
    background: f32,
}

/// Per-ray forward: writes weights, transmittance (before each sample) and outputs.
#[allow(clippy::too_many_arguments)]
fn forward_ray(
    sig: &[f32],
    dist: &[f32],
    xs: &[&[f32]],
    heads: &[HeadInfo],
    r: usize,
    s: usize,
    w: &mut [f32],
    t: &mut [f32],
    out: &mut [f32],
) {
    let mut trans = 1.0f32;
    for i in 0..s {
        let alpha = 1.0 - (-sig[i].max(0.0) * dist[i]).exp();
        t[i] = trans;
        w[i] = trans * alpha;
        trans *= 1.0 - alpha + TRANSMITTANCE_EPS;
    }
    let acc: f32 = w.iter().sum();
    for (h, x) in heads.iter().zip(xs) {
        let c = h.width;
        let xr = &x[r * s * c..(r + 1) * s * c];
        let o = &mut out[h.offset..h.offset + c];
        o.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..s {
            let wi = w[i];
            for k in 0..c {
                o[k] += wi * xr[i * c + k];
            }
        }
        if h.background != 0.0 {
            o.iter_mut().for_each(|v| *v += h.background * (1.0 - acc));
        }
    }
}

/// Composites several heads along rays with one shared set of weights.
///
/// `density` is the raw density `[R, S]` (tracked), `dists` the interval lengths `[R, S]` (the
/// last one 1e10 in the NeRF code, already multiplied by the direction's norm).
pub fn composite(density: &Var, dists: &Tensor, heads: &[CompositeInput<'_>]) -> Composited {
    let (r, s) = (density.shape()[0], density.shape()[1]);
    assert_eq!(
        dists.shape(),
        &[r, s],
        "composite: dists {:?} vs density {:?}",
        dists.shape(),
        density.shape()
    );
    let mut infos = Vec::new();
    let mut offset = 0;
    for h in heads {
        let sh = h.values.shape();
        assert!(
            sh.len() == 3 && sh[0] == r && sh[1] == s,
            "composite: head values {sh:?}, expected [{r}, {s}, C]"
        );
        infos.push(HeadInfo {
            width: sh[2],
            offset,
            detach: h.detach_weights,
            background: h.background.unwrap_or(0.0),
        });
        offset += sh[2];
    }
    let total = offset;
    #[cfg(feature = "wgpu")]
    if density.value().gpu_buffer().is_some() {
        return gpu::composite(density, dists, heads, infos);
    }
    let sig = density.value().clone();
    let values: Vec<Tensor> = heads.iter().map(|h| h.values.value().clone()).collect();
    let mut w = vec![0.0f32; r * s];
    let mut t = vec![0.0f32; r * s];
    let mut out = vec![0.0f32; r * total];
    {
        let (sd, dd) = (sig.data(), dists.data());
        let xs: Vec<&[f32]> = values.iter().map(|v| v.data()).collect();
        w.par_chunks_mut(s)
            .zip(t.par_chunks_mut(s))
            .zip(out.par_chunks_mut(total.max(1)))
            .enumerate()
            .for_each(|(ri, ((w, t), o))| {
                forward_ray(
                    &sd[ri * s..(ri + 1) * s],
                    &dd[ri * s..(ri + 1) * s],
                    &xs,
                    &infos,
                    ri,
                    s,
                    w,
                    t,
                    o,
                )
            });
    }
    let acc: Vec<f32> = w.chunks(s).map(|c| c.iter().sum()).collect();
    let weights = Tensor::from_vec(w, &[r, s]);
    let trans = Tensor::from_vec(t, &[r, s]);
    let y = Tensor::from_vec(out, &[r, total]);

    let mut parents: Vec<&Var> = vec![density];
    parents.extend(heads.iter().map(|h| h.values));
    let dists = dists.clone();
    let w_saved = weights.clone();
    let spans: Vec<(usize, usize)> = infos.iter().map(|h| (h.offset, h.width)).collect();
    let joined = density.graph().record(y, &parents, move |g, needs| {
        let (gd, wd, td, dd, sd) = (
            g.data(),
            w_saved.data(),
            trans.data(),
            dists.data(),
            sig.data(),
        );
        let xs: Vec<&[f32]> = values.iter().map(|v| v.data()).collect();
        let mut grads: Vec<Option<Tensor>> = Vec::with_capacity(needs.len());
        // Density.
        grads.push(needs[0].then(|| {
            let mut ds = vec![0.0f32; r * s];
            ds.par_chunks_mut(s).enumerate().for_each(|(ri, ds)| {
                let gr = &gd[ri * total..(ri + 1) * total];
                // G_i over heads whose weights are not detached.
                let mut big_g = vec![0.0f32; s];
                for (h, x) in infos.iter().zip(&xs) {
                    if h.detach {
                        continue;
                    }
                    let c = h.width;
                    let xr = &x[ri * s * c..(ri + 1) * s * c];
                    let gh = &gr[h.offset..h.offset + c];
                    for i in 0..s {
                        let mut acc = 0.0;
                        for k in 0..c {
                            acc += gh[k] * (xr[i * c + k] - h.background);
                        }
                        big_g[i] += acc;
                    }
                }
                let (t, d, sg) = (
                    &td[ri * s..(ri + 1) * s],
                    &dd[ri * s..(ri + 1) * s],
                    &sd[ri * s..(ri + 1) * s],
                );
                let mut suffix = 0.0f32; // S_k
                for k in (0..s).rev() {
                    let alpha = 1.0 - (-sg[k].max(0.0) * d[k]).exp();
                    let dalpha = t[k] * (big_g[k] - suffix);
                    ds[k] = if sg[k] > 0.0 {
                        dalpha * d[k] * (-sg[k] * d[k]).exp()
                    } else {
                        0.0
                    };
                    suffix = big_g[k] * alpha + (1.0 - alpha + TRANSMITTANCE_EPS) * suffix;
                }
            });
            Tensor::from_vec(ds, &[r, s])
        }));
        // Head values: dL/dx_i = w_i g.
        for (hi, h) in infos.iter().enumerate() {
            grads.push(needs[hi + 1].then(|| {
                let c = h.width;
                let mut dx = vec![0.0f32; r * s * c];
                dx.par_chunks_mut(s * c).enumerate().for_each(|(ri, dx)| {
                    let gh = &gd[ri * total + h.offset..ri * total + h.offset + c];
                    for i in 0..s {
                        let wi = wd[ri * s + i];
                        for k in 0..c {
                            dx[i * c + k] = wi * gh[k];
                        }
                    }
                });
                Tensor::from_vec(dx, &[r, s, c])
            }));
        }
        grads
    });
    Composited {
        maps: split_maps(&joined, &spans),
        weights,
        acc: Tensor::from_vec(acc, &[r]),
    }
}

/// Each head's `[R, C]` map out of the joined composite, by its (offset, width).
fn split_maps(joined: &Var, spans: &[(usize, usize)]) -> Vec<Var> {
    if spans.len() == 1 {
        return vec![joined.clone()];
    }
    spans
        .iter()
        .map(|&(o, w)| joined.slice(1, o, o + w))
        .collect()
}

/// The GPU path: the kernels of `backend::wgpu::Rays` for the per-ray loops (weights and
/// transmittance, each head's composite, the density gradient), tensor ops for the rest,
/// with the CPU kernel's order of operations.
#[cfg(feature = "wgpu")]
mod gpu {
    use super::{CompositeInput, Composited, HeadInfo, TRANSMITTANCE_EPS};
    use crate::autograd::Var;
    use crate::backend::wgpu::{GpuBuffer, Rays};
    use crate::tensor::Tensor;

    fn buffer(t: &Tensor) -> &GpuBuffer {
        t.expect_gpu("composite")
    }

    pub(super) fn composite(
        density: &Var,
        dists: &Tensor,
        heads: &[CompositeInput<'_>],
        infos: Vec<HeadInfo>,
    ) -> Composited {
        let (r, s) = (density.shape()[0], density.shape()[1]);
        let rays = Rays {
            rays: r,
            samples: s,
        };
        let sig = density.value().clone();
        let dists = dists.clone();
        let (w, t) = buffer(&sig).composite_weights(buffer(&dists), rays, TRANSMITTANCE_EPS);
        let (weights, trans) = (Tensor::from_gpu(w, &[r, s]), Tensor::from_gpu(t, &[r, s]));
        let values: Vec<Tensor> = heads.iter().map(|h| h.values.value().clone()).collect();
        let maps: Vec<Tensor> = values
            .iter()
            .zip(&infos)
            .map(|(x, h)| {
                let out = buffer(&weights).composite_head(buffer(x), rays, h.width, h.background);
                Tensor::from_gpu(out, &[r, h.width])
            })
            .collect();
        let y = if maps.len() == 1 {
            maps[0].clone()
        } else {
            Tensor::concat(&maps.iter().collect::<Vec<_>>(), 1)
        };
        let mut parents: Vec<&Var> = vec![density];
        parents.extend(heads.iter().map(|h| h.values));
        let w_saved = weights.clone();
        let spans: Vec<(usize, usize)> = infos.iter().map(|h| (h.offset, h.width)).collect();
        let joined = density.graph().record(y, &parents, move |g, needs| {
            let head_grad = |h: &HeadInfo| {
                let gh = if infos.len() == 1 {
                    g.clone()
                } else {
                    g.slice(1, h.offset, h.offset + h.width)
                };
                gh.reshape(&[r, 1, h.width])
            };
            let mut grads: Vec<Option<Tensor>> = Vec::with_capacity(needs.len());
            grads.push(needs[0].then(|| {
                // G_i = sum over heads shaping the density of g . (x_i - bg).
                let big_g = infos
                    .iter()
                    .zip(&values)
                    .filter(|(h, _)| !h.detach)
                    .map(|(h, x)| {
                        x.add_scalar(-h.background)
                            .mul(&head_grad(h))
                            .sum_axis(2, false)
                    })
                    .reduce(|a, b| a.add(&b))
                    .unwrap_or_else(|| Tensor::zeros(&[r, s]).to_device(&sig.device()));
                let ds = buffer(&big_g).composite_density_grad(
                    buffer(&trans),
                    buffer(&dists),
                    buffer(&sig),
                    rays,
                    TRANSMITTANCE_EPS,
                );
                Tensor::from_gpu(ds, &[r, s])
            }));
            for (hi, h) in infos.iter().enumerate() {
                grads.push(needs[hi + 1].then(|| w_saved.reshape(&[r, s, 1]).mul(&head_grad(h))));
            }
            grads
        });
        let acc = weights.sum_axis(1, false);
        Composited {
            maps: super::split_maps(&joined, &spans),
            weights,
            acc,
        }
    }
}

/// The same computation written with the engine's primitive ops (cumprod, concat, slices):
/// the specification the fused op is tested against.
pub fn composite_reference(
    density: &Var,
    dists: &Tensor,
    heads: &[CompositeInput<'_>],
) -> Vec<Var> {
    let g = density.graph();
    let (r, s) = (density.shape()[0], density.shape()[1]);
    let alpha = density
        .relu()
        .mul(&g.constant(dists.clone()))
        .neg()
        .exp()
        .rsub_scalar(1.0);
    let factors = alpha.rsub_scalar(1.0).add_scalar(TRANSMITTANCE_EPS);
    let shifted = Var::concat(
        &[
            &g.constant(Tensor::ones(&[r, 1])),
            &factors.slice(1, 0, s - 1),
        ],
        1,
    );
    let trans = shifted.cumprod(1);
    let weights = alpha.mul(&trans);
    heads
        .iter()
        .map(|h| {
            let c = h.values.shape()[2];
            let w = if h.detach_weights {
                weights.detach()
            } else {
                weights.clone()
            };
            let w3 = w.reshape(&[r, s, 1]);
            let mut out = w3.mul(h.values).sum_axis(1, false);
            if let Some(bg) = h.background {
                let acc = w.sum_axis(1, true);
                out = out.add(&acc.rsub_scalar(1.0).mul_scalar(bg).broadcast_to(&[r, c]));
            }
            out
        })
        .collect()
}
