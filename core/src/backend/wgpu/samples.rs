//! Sample placement along rays on the device (see `samples.wgsl`): hierarchical sampling
//! and the points, directions and intervals the field and compositing read. `render/mod.rs`
//! has the CPU functions and chooses between them.

use super::buffer::{u32_of, GpuBuffer};
use super::kernels::Kernel;

/// One dispatch in `mode` on operands that fit a binding: `threads` threads, `rays` rays of
/// `samples` (and `draws`) each, three outputs of the given lengths (a 1-element placeholder
/// where the mode writes fewer).
fn run(
    mode: u32,
    inputs: [&GpuBuffer; 3],
    (rays, samples, draws): (usize, usize, usize),
    far_interval: f32,
    outputs: [usize; 3],
    threads: usize,
) -> [GpuBuffer; 3] {
    let dev = inputs[0].device();
    let out = outputs.map(|len| dev.alloc(len, "sample placement"));
    let params = dev.uniform(&[
        u32_of(rays, "rays"),
        u32_of(samples, "samples"),
        u32_of(draws, "draws"),
        mode,
        far_interval.to_bits(),
        0,
        0,
        0,
    ]);
    dev.dispatch(
        Kernel::Samples,
        &[
            inputs[0].raw(),
            inputs[1].raw(),
            inputs[2].raw(),
            out[0].raw(),
            out[1].raw(),
            out[2].raw(),
            &params,
        ],
        dev.elementwise_groups(threads),
    );
    out
}

impl GpuBuffer {
    /// Hierarchical sampling: the coarse depths `self` `[R, S]` (ascending along each ray)
    /// merged with `N` depths drawn by inverting the CDF of their compositing weights
    /// `weights` `[R, S]` (all but the first and last, over the depths' midpoints) at the
    /// uniform draws `draws` `[R, N]` (ascending along each ray): `[R, S + N]`, ascending.
    pub fn hierarchical_depths(
        &self,
        weights: &GpuBuffer,
        draws: &GpuBuffer,
        rays: usize,
    ) -> GpuBuffer {
        let dev = self.device();
        let (s, n) = (self.len() / rays.max(1), draws.len() / rays.max(1));
        assert!(
            s >= 2 && self.len() == rays * s && weights.len() == rays * s && draws.len() == rays * n,
            "wgpu hierarchical sampling: depths {}, weights {} and draws {} are not [{rays}, S >= 2], [{rays}, S], [{rays}, N]",
            self.len(),
            weights.len(),
            draws.len()
        );
        let [depths] = dev.in_runs_of_rays(
            rays,
            &[self, weights, draws],
            [rays * (s + n)],
            "hierarchical sampling",
            |parts, count, [len]| {
                let [out, _, _] = run(
                    0,
                    [parts[0], parts[1], parts[2]],
                    (count, s, n),
                    0.0,
                    [len, 1, 1],
                    count,
                );
                [out]
            },
        );
        depths
    }

    /// Points `o + t d` `[R S, 3]`, unit directions `[R S, 3]` and interval lengths `[R, S]`
    /// (the last `far_interval`, all times the direction's norm) of the depths `self`
    /// `[R, S]` along rays from `origins` `[R, 3]` in `directions` `[R, 3]`.
    pub fn place_samples(
        &self,
        origins: &GpuBuffer,
        directions: &GpuBuffer,
        rays: usize,
        far_interval: f32,
    ) -> (GpuBuffer, GpuBuffer, GpuBuffer) {
        let dev = self.device();
        let s = self.len() / rays.max(1);
        assert!(
            self.len() == rays * s && origins.len() == rays * 3 && directions.len() == rays * 3,
            "wgpu sample placement: depths {}, origins {} and directions {} are not [{rays}, S], [{rays}, 3], [{rays}, 3]",
            self.len(),
            origins.len(),
            directions.len()
        );
        let n = rays * s;
        let [points, units, intervals] = dev.in_runs_of_rays(
            rays,
            &[self, origins, directions],
            [n * 3, n * 3, n],
            "sample placement",
            |parts, count, lens| {
                run(
                    1,
                    [parts[0], parts[1], parts[2]],
                    (count, s, 0),
                    far_interval,
                    lens,
                    count * s,
                )
            },
        );
        (points, units, intervals)
    }
}
