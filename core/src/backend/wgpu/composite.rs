//! The volume compositing kernels (see `composite.wgsl`); `render/composite.rs` composes
//! them into the fused op and its gradient.

use super::buffer::{u32_of, GpuBuffer};
use super::kernels::Kernel;

/// The sizes of one composite: `rays x samples`.
#[derive(Clone, Copy, Debug)]
pub struct Rays {
    pub rays: usize,
    pub samples: usize,
}

impl Rays {
    fn len(&self) -> usize {
        self.rays * self.samples
    }
}

/// The kernel in `mode` over `threads`, reading `inputs` (up to four, the first repeated into
/// unused slots) and writing `outputs` new buffers of the given lengths: one dispatch, or one
/// per run of rays whose operands fit a binding.
#[allow(clippy::too_many_arguments)]
fn run(
    mode: u32,
    rays: Rays,
    channels: usize,
    background: f32,
    eps: f32,
    inputs: &[&GpuBuffer],
    outputs: [usize; 2],
    threads: usize,
) -> (GpuBuffer, GpuBuffer) {
    let [out0, out1] = inputs[0].device().in_runs_of_rays(
        rays.rays,
        inputs,
        outputs,
        "composite",
        |parts, count, lens| {
            let part = Rays {
                rays: count,
                ..rays
            };
            let threads = threads / rays.rays * count;
            run_fitting(mode, part, channels, background, eps, parts, lens, threads)
        },
    );
    (out0, out1)
}

/// [`run`] on operands that fit a binding.
#[allow(clippy::too_many_arguments)]
fn run_fitting(
    mode: u32,
    rays: Rays,
    channels: usize,
    background: f32,
    eps: f32,
    inputs: &[&GpuBuffer],
    outputs: [usize; 2],
    threads: usize,
) -> [GpuBuffer; 2] {
    let dev = inputs[0].device();
    let (out0, out1) = (
        dev.alloc(outputs[0], "composite"),
        dev.alloc(outputs[1], "composite"),
    );
    let params = dev.uniform(&[
        u32_of(rays.rays, "rays"),
        u32_of(rays.samples, "samples"),
        u32_of(channels, "channels"),
        mode,
        background.to_bits(),
        eps.to_bits(),
        0,
        0,
    ]);
    let input = |i: usize| inputs.get(i).unwrap_or(&inputs[0]).raw();
    dev.dispatch(
        Kernel::Composite,
        &[
            input(0),
            input(1),
            input(2),
            input(3),
            out0.raw(),
            out1.raw(),
            &params,
        ],
        dev.elementwise_groups(threads),
    );
    [out0, out1]
}

impl GpuBuffer {
    /// From raw densities `self` and interval lengths `dists` (both `[R, S]`): the weights and
    /// the transmittance before each sample, both `[R, S]`.
    pub fn composite_weights(
        &self,
        dists: &GpuBuffer,
        r: Rays,
        eps: f32,
    ) -> (GpuBuffer, GpuBuffer) {
        assert!(
            self.len() == r.len() && dists.len() == r.len(),
            "wgpu composite: densities or intervals are not [{}, {}]",
            r.rays,
            r.samples
        );
        run(
            0,
            r,
            0,
            0.0,
            eps,
            &[self, dists],
            [r.len(), r.len()],
            r.rays,
        )
    }

    /// One head's composite `[R, C]` of its values `x` `[R, S, C]` with the weights `self`
    /// `[R, S]`, plus `background (1 - sum_i w_i)`.
    pub fn composite_head(
        &self,
        x: &GpuBuffer,
        r: Rays,
        channels: usize,
        background: f32,
    ) -> GpuBuffer {
        assert!(
            self.len() == r.len() && x.len() == r.len() * channels,
            "wgpu composite: head values are not [{}, {}, {channels}]",
            r.rays,
            r.samples
        );
        let n = r.rays * channels;
        run(1, r, channels, background, 0.0, &[self, x], [n, 1], n).0
    }

    /// The raw density's gradient `[R, S]` given `self` = `G_i` (the upstream gradient
    /// dotted with each sample's value less the background), the transmittance, the
    /// interval lengths and the raw densities.
    pub fn composite_density_grad(
        &self,
        trans: &GpuBuffer,
        dists: &GpuBuffer,
        density: &GpuBuffer,
        r: Rays,
        eps: f32,
    ) -> GpuBuffer {
        assert!(
            [trans, dists, density].iter().all(|b| b.len() == r.len()) && self.len() == r.len(),
            "wgpu composite backward: operands are not [{}, {}]",
            r.rays,
            r.samples
        );
        run(
            2,
            r,
            0,
            0.0,
            eps,
            &[self, trans, dists, density],
            [r.len(), 1],
            r.rays,
        )
        .0
    }
}
