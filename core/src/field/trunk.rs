//! The latent-conditioned NeRF trunk (SNeRL / NeRF-RL): an MLP over `[PE(x), z]` with a skip
//! connection that re-injects `[PE(x), z]` at a hidden layer.
//!
//! The latent `z` is the same for every point of a scene, so its product with the weight
//! columns that read it is computed once per scene and enters as a bias, instead of being
//! broadcast to all points (65,536 per step in the paper). The skip connection reads its two
//! inputs through separate weight blocks, so the concatenation is never materialised. The
//! parameters keep PyTorch's layout (`[out, in]`, input columns ordered `[PE(x), z, h]` at the
//! skip as in the NeRF code) so checkpoints and comparisons line up.

use crate::autograd::{Graph, Param, Var};
use crate::nn::{join, Linear, LinearConfig, Module};
use crate::rng::Rng;
use crate::tensor::Activation;

/// Configuration of a [`Trunk`].
#[derive(Clone, Debug)]
pub struct TrunkConfig {
    /// Width of the encoded position `PE(x)` (63 for 10 frequencies).
    pub pe_dim: usize,
    /// Width of the scene latent `z` (63 in the reference).
    pub latent_dim: usize,
    /// Hidden width (256).
    pub width: usize,
    /// Number of hidden layers (8).
    pub depth: usize,
    /// Layers whose input is `[PE(x), z, h]` instead of `h` (`[4]`: the fifth layer's input).
    pub skips: Vec<usize>,
    /// Width of an output layer on top (e.g. 4 for RGB + density), or `None` for the feature.
    pub output_dim: Option<usize>,
}

impl Default for TrunkConfig {
    fn default() -> Self {
        TrunkConfig {
            pe_dim: 63,
            latent_dim: 63,
            width: 256,
            depth: 8,
            skips: vec![4],
            output_dim: None,
        }
    }
}

impl TrunkConfig {
    /// Creates `{name}.layers.{i}` and (with an output) `{name}.output`.
    pub fn init(&self, name: &str, rng: &mut Rng) -> Trunk {
        let d_input = self.pe_dim + self.latent_dim;
        let layers = (0..self.depth)
            .map(|i| {
                let d_in = match i {
                    0 => d_input,
                    i if self.skips.contains(&i) => d_input + self.width,
                    _ => self.width,
                };
                LinearConfig::new(d_in, self.width).init(&join(name, &format!("layers.{i}")), rng)
            })
            .collect();
        let output = self
            .output_dim
            .map(|d| LinearConfig::new(self.width, d).init(&join(name, "output"), rng));
        Trunk {
            config: self.clone(),
            layers,
            output,
        }
    }

    /// Multiply-accumulates per point of the plain dense computation (what a framework that
    /// concatenates `[PE(x), z]` per point performs), for FLOP rates.
    pub fn dense_macs_per_point(&self) -> usize {
        let d_input = self.pe_dim + self.latent_dim;
        let hidden: usize = (0..self.depth)
            .map(|i| {
                let d_in = if i == 0 {
                    d_input
                } else if self.skips.contains(&i) {
                    d_input + self.width
                } else {
                    self.width
                };
                d_in * self.width
            })
            .sum();
        hidden + self.output_dim.map_or(0, |d| self.width * d)
    }
}

/// The trunk: `pe` [N, pe_dim] and one scene's `z` [latent_dim] -> [N, width] (or
/// [N, output_dim] with an output layer).
#[derive(Clone, Debug)]
pub struct Trunk {
    pub config: TrunkConfig,
    pub layers: Vec<Linear>,
    pub output: Option<Linear>,
}

impl Trunk {
    /// Forward over the points of one scene.
    pub fn forward(&self, g: &Graph, pe: &Var, z: &Var) -> Var {
        let c = &self.config;
        assert_eq!(
            pe.shape()[1],
            c.pe_dim,
            "trunk: PE width {} but configured for {}",
            pe.shape()[1],
            c.pe_dim
        );
        assert_eq!(
            z.shape(),
            &[c.latent_dim],
            "trunk: latent of shape {:?}, expected [{}]",
            z.shape(),
            c.latent_dim
        );
        let z_row = z.reshape(&[1, c.latent_dim]);
        let mut h: Option<Var> = None;
        for (i, layer) in self.layers.iter().enumerate() {
            let w = g.param(&layer.weight);
            let b = g.param(layer.bias.as_ref().expect("trunk layers have biases"));
            let reads_input = i == 0 || c.skips.contains(&i);
            h = Some(if reads_input {
                // Columns [0, pe) read PE(x), [pe, pe + z) read z, the rest read h.
                let w_pe = w.slice(1, 0, c.pe_dim);
                let w_z = w.slice(1, c.pe_dim, c.pe_dim + c.latent_dim);
                // The latent's contribution, once per scene: z W_z^T + b.
                let bias = z_row
                    .matmul(&w_z.transpose(0, 1))
                    .reshape(&[c.width])
                    .add(&b);
                match &h {
                    None => Var::linear(&[pe], &[&w_pe], Some(&bias), Activation::Relu),
                    Some(h) => {
                        let w_h = w.slice(
                            1,
                            c.pe_dim + c.latent_dim,
                            c.pe_dim + c.latent_dim + c.width,
                        );
                        Var::linear(&[pe, h], &[&w_pe, &w_h], Some(&bias), Activation::Relu)
                    }
                }
            } else {
                Var::linear(&[h.as_ref().unwrap()], &[&w], Some(&b), Activation::Relu)
            });
        }
        let h = h.expect("trunk depth is at least 1");
        match &self.output {
            Some(out) => out.forward(g, &h),
            None => h,
        }
    }
}

impl Module for Trunk {
    fn params(&self) -> Vec<Param> {
        self.layers
            .iter()
            .chain(&self.output)
            .flat_map(Module::params)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    /// The trunk equals the plain computation on concatenated inputs, values and gradients.
    #[test]
    fn latent_as_bias_equals_dense_concatenation() {
        let cfg = TrunkConfig {
            pe_dim: 5,
            latent_dim: 3,
            width: 8,
            depth: 4,
            skips: vec![2],
            output_dim: Some(2),
        };
        let mut rng = Rng::new(0);
        let trunk = cfg.init("t", &mut rng);
        let pe = rng.normal_tensor(&[7, 5], 0.0, 1.0);
        let z = rng.normal_tensor(&[3], 0.0, 1.0);

        let g1 = Graph::new();
        let z1 = g1.input(z.clone());
        let y1 = trunk.forward(&g1, &g1.constant(pe.clone()), &z1);
        let loss1 = y1.pow(2.0).sum();
        let dz1 = g1.backward(&loss1).get(&z1).unwrap().clone();
        let grads1: Vec<Tensor> = trunk.params().iter().map(|p| p.grad().unwrap()).collect();
        trunk.params().iter().for_each(Param::zero_grad);

        let g2 = Graph::new();
        let z2 = g2.input(z.clone());
        let input = Var::concat(
            &[&g2.constant(pe), &z2.reshape(&[1, 3]).broadcast_to(&[7, 3])],
            1,
        );
        let mut h = input.clone();
        for (i, layer) in trunk.layers.iter().enumerate() {
            if cfg.skips.contains(&i) {
                h = Var::concat(&[&input, &h], 1);
            }
            h = layer.forward_act(&g2, &h, Activation::Relu);
        }
        let y2 = trunk.output.as_ref().unwrap().forward(&g2, &h);
        let loss2 = y2.pow(2.0).sum();
        let dz2 = g2.backward(&loss2).get(&z2).unwrap().clone();

        assert!(y1.value().max_abs_diff(y2.value()) < 1e-5);
        assert!(dz1.max_abs_diff(&dz2) < 1e-4);
        for (p, g1) in trunk.params().iter().zip(grads1) {
            assert!(p.grad().unwrap().max_abs_diff(&g1) < 1e-4, "{}", p.name());
        }
    }
}
