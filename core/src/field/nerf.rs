//! The SNeRL / NeRF-RL field: NeRF's positional encoding of the position (10 frequencies, 63
//! dims), the latent-conditioned [`Trunk`] over `[PE(x), z]` with the skip connection, and the
//! density read from the last hidden layer (the reference's `alpha_linear`). Heads (RGB,
//! semantic, feature) read the trunk feature.

use serde::{Deserialize, Serialize};

use super::trunk::{Trunk, TrunkConfig};
use crate::autograd::{Graph, Param, Var};
use crate::components::{Field, FieldOutput};
use crate::nn::{join, Linear, LinearConfig, Module, PositionalEncoding};
use crate::rng::Rng;
use crate::tensor::Tensor;

/// Sizes of a [`NerfField`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FieldConfig {
    /// Frequencies of the position encoding (10 -> 63 dims).
    pub pos_frequencies: usize,
    /// Width of `z`.
    pub latent_dim: usize,
    /// Hidden width (256).
    pub width: usize,
    /// Hidden layers (8).
    pub depth: usize,
    /// Layers whose input is `[PE(x), z, h]`. The reference (NeRF's `skips=[4]`) concatenates
    /// after the fifth layer, so the sixth layer (index 5) reads it.
    pub skips: Vec<usize>,
    /// Initial bias of the density layer. PyTorch's default (uniform, ~0) can leave
    /// `relu(density)` at zero over a whole small scene, where no gradient flows (a dead
    /// start); a positive bias starts with some opacity everywhere. 0 reproduces the reference init
    /// except for this bias' random draw.
    pub density_bias: f32,
}

impl Default for FieldConfig {
    fn default() -> Self {
        FieldConfig {
            pos_frequencies: 10,
            latent_dim: 63,
            width: 256,
            depth: 8,
            skips: vec![5],
            density_bias: 0.5,
        }
    }
}

impl FieldConfig {
    pub fn pe(&self) -> PositionalEncoding {
        PositionalEncoding::new(self.pos_frequencies)
    }

    pub fn init(&self, name: &str, rng: &mut Rng) -> NerfField {
        let trunk = TrunkConfig {
            pe_dim: self.pe().output_dim(3),
            latent_dim: self.latent_dim,
            width: self.width,
            depth: self.depth,
            skips: self.skips.clone(),
            output_dim: None,
        }
        .init(&join(name, "trunk"), rng);
        let density = LinearConfig::new(self.width, 1).init(&join(name, "density"), rng);
        if self.density_bias != 0.0 {
            density
                .bias
                .as_ref()
                .expect("density has a bias")
                .set_value(Tensor::full(&[1], self.density_bias));
        }
        NerfField {
            config: self.clone(),
            trunk,
            density,
        }
    }
}

/// The field: positions and `z` -> raw density and trunk feature.
#[derive(Clone, Debug)]
pub struct NerfField {
    pub config: FieldConfig,
    pub trunk: Trunk,
    pub density: Linear,
}

impl Field for NerfField {
    fn feature_dim(&self) -> usize {
        self.config.width
    }

    fn forward(&self, g: &Graph, positions: &Tensor, z: &Var) -> FieldOutput {
        let pe = g.constant(self.config.pe().encode(positions));
        let feature = self.trunk.forward(g, &pe, z);
        let n = positions.shape()[0];
        let density = self.density.forward(g, &feature).reshape(&[n]);
        FieldOutput { density, feature }
    }

    fn params(&self) -> Vec<Param> {
        let mut p = self.trunk.params();
        p.extend(self.density.params());
        p
    }
}
