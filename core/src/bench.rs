//! Workloads timed by `snerl bench`: each builds its model once and runs the step being
//! measured; the timing loop and the comparison with peers live in the benchmark scripts.

use crate::autograd::{Graph, Param};
use crate::field::{Trunk, TrunkConfig};
use crate::nn::Module;
use crate::optim::{Adam, AdamConfig};
use crate::rng::Rng;
use crate::tensor::Tensor;

/// One training step of the NeRF trunk at a given size: forward over `points` encoded
/// positions with one scene latent, MSE to a fixed target, backward, Adam.
pub struct TrunkStep {
    pub config: TrunkConfig,
    trunk: Trunk,
    optimizer: Adam,
    pe: Tensor,
    z: Tensor,
    target: Tensor,
}

impl TrunkStep {
    /// The paper's size is `TrunkConfig { output_dim: Some(4), ..Default::default() }` with
    /// 65,536 points (1024 rays x 64 samples).
    pub fn new(config: TrunkConfig, points: usize, seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let trunk = config.init("trunk", &mut rng);
        let optimizer = Adam::new(trunk.params(), AdamConfig::adam(5e-4));
        let pe = rng.uniform_tensor(&[points, config.pe_dim], -1.0, 1.0);
        let z = rng.uniform_tensor(&[config.latent_dim], -1.0, 1.0);
        let target = rng.uniform_tensor(
            &[points, config.output_dim.unwrap_or(config.width)],
            0.0,
            1.0,
        );
        TrunkStep {
            config,
            trunk,
            optimizer,
            pe,
            z,
            target,
        }
    }

    /// Runs one step and returns the loss.
    pub fn step(&mut self) -> f32 {
        let g = Graph::new();
        // The latent arrives from the encoder, so it takes a gradient too.
        let z = g.input(self.z.clone());
        let y = self.trunk.forward(&g, &g.constant(self.pe.clone()), &z);
        let loss = y.mse(&g.constant(self.target.clone()));
        g.backward(&loss);
        self.optimizer.step();
        self.optimizer.zero_grad();
        loss.item()
    }

    /// Floating-point operations of one step in the plain dense formulation (forward 2 x MACs,
    /// backward 4 x MACs), so rates compare with frameworks that do that work.
    pub fn dense_flops(&self) -> f64 {
        6.0 * self.config.dense_macs_per_point() as f64 * self.pe.shape()[0] as f64
    }

    /// The trunk's parameters.
    pub fn params(&self) -> Vec<Param> {
        self.trunk.params()
    }
}

/// The engine's matrix-product rate on an `m x k` by `k x n` product, as its layers run
/// them (the fused linear op, no bias or activation, all threads), in FLOP/s (2 m k n per
/// product). The operands are made once, so probing between the steps of a workload
/// (`snerl bench pretrain` does, for the matmul-only time of each step) adds no allocation
/// of its own but the product's output.
pub struct GemmProbe {
    a: Tensor,
    w: Tensor,
}

impl GemmProbe {
    pub fn new(m: usize, k: usize, n: usize) -> Self {
        Self::on(m, k, n, &crate::Device::Cpu)
    }

    /// A probe of the products on `device` (timed to the end of the device's work).
    pub fn on(m: usize, k: usize, n: usize, device: &crate::Device) -> Self {
        let mut rng = Rng::new(0);
        GemmProbe {
            a: rng.uniform_tensor(&[m, k], -1.0, 1.0).to_device(device),
            w: rng.uniform_tensor(&[n, k], -1.0, 1.0).to_device(device),
        }
    }

    /// The best rate of `repeats` products (after one warm-up).
    pub fn flops_per_s(&self, repeats: usize) -> f64 {
        use crate::tensor::Activation;
        let product = || {
            let c = Tensor::linear(&[&self.a], &[&self.w], None, Activation::Identity);
            c.device().synchronize();
            c
        };
        let _ = product();
        let best = (0..repeats.max(1))
            .map(|_| {
                let t = std::time::Instant::now();
                let c = product();
                let s = t.elapsed().as_secs_f64();
                assert_eq!(c.shape(), &[self.a.shape()[0], self.w.shape()[0]]);
                s
            })
            .fold(f64::INFINITY, f64::min);
        2.0 * self.a.numel() as f64 * self.w.shape()[0] as f64 / best
    }
}
