//! The built-in `rgb` field head, as in the reference NeRF of SNeRL: `feature_linear`
//! (W -> W), then `[feature, PE(d)]` (PE of the view direction, 4 frequencies, 27 dims) -> W/2
//! with ReLU (`views_linear`), -> 3 (`rgb_linear`), sigmoid; MSE loss, weight 1, compositing
//! weights not detached. Registered by [`crate::registry::Registry::with_builtins`] like any
//! other head.

use serde::{Deserialize, Serialize};

use crate::autograd::{Graph, Param, Var};
use crate::components::parse_config;
use crate::components::{ComponentConfig, FieldHead};
use crate::error::Result;
use crate::nn::{join, Linear, LinearConfig, Module, PositionalEncoding};
use crate::rng::Rng;
use crate::tensor::{Activation, Tensor};

/// Settings of the `rgb` head (all optional; unknown keys are errors).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RgbConfig {
    /// Width `W` of the trunk feature (the model sets it to the field's width).
    pub input_dim: usize,
    /// Frequencies of the view-direction encoding (reference: 4).
    pub dir_frequencies: usize,
    /// Weight of the loss (paper: 1).
    pub weight: f32,
}

impl Default for RgbConfig {
    fn default() -> Self {
        RgbConfig {
            input_dim: 256,
            dir_frequencies: 4,
            weight: 1.0,
        }
    }
}

/// The registry's factory of `rgb`.
pub fn make_rgb(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn FieldHead>> {
    let config: RgbConfig = parse_config(config, "rgb")?;
    Ok(Box::new(config.init(rng)))
}

/// The view-dependent colour branch.
pub struct RgbHead {
    pub feature_linear: Linear,
    pub views_linear: Linear,
    pub rgb_linear: Linear,
    pub dir_pe: PositionalEncoding,
    pub weight: f32,
}

impl RgbConfig {
    /// The head, its parameters named `heads.rgb.{feature_linear, views_linear, rgb_linear}`.
    pub fn init(&self, rng: &mut Rng) -> RgbHead {
        let (name, width) = ("heads.rgb", self.input_dim);
        let dir_pe = PositionalEncoding::new(self.dir_frequencies);
        let d = dir_pe.output_dim(3);
        RgbHead {
            feature_linear: LinearConfig::new(width, width)
                .init(&join(name, "feature_linear"), rng),
            views_linear: LinearConfig::new(width + d, width / 2)
                .init(&join(name, "views_linear"), rng),
            rgb_linear: LinearConfig::new(width / 2, 3).init(&join(name, "rgb_linear"), rng),
            dir_pe,
            weight: self.weight,
        }
    }
}

impl RgbHead {
    /// `views_linear` with `feature_linear` folded in: its weight blocks for the trunk
    /// feature `[W/2, W]` and for PE(d) `[W/2, d]`, and its bias `[W/2]`. `feature_linear` has
    /// no activation, so `W_v [W_f h + b_f, PE(d)] + b_v` is
    /// `(W_v,h W_f) h + W_v,d PE(d) + (W_v,h b_f + b_v)`: one `W/2 x W x W` matmul a step
    /// instead of a `W x W` layer per sample (~9% of a paper-size step's FLOPs); gradients
    /// reach both layers' parameters through the product.
    fn fused_views_weights(&self, g: &Graph) -> (Var, Var, Option<Var>) {
        let width = self.feature_linear.d_out();
        let wf = g.param(&self.feature_linear.weight);
        let wv = g.param(&self.views_linear.weight);
        let wv_h = wv.slice(1, 0, width);
        let w_dirs = wv.slice(1, width, wv.shape()[1]);
        let folded_bias = self.feature_linear.bias.as_ref().map(|bf| {
            wv_h.matmul(&g.param(bf).reshape(&[width, 1]))
                .reshape(&[wv.shape()[0]])
        });
        let bv = self.views_linear.bias.as_ref().map(|b| g.param(b));
        let b = match (folded_bias, bv) {
            (Some(a), Some(b)) => Some(a.add(&b)),
            (a, b) => a.or(b),
        };
        (wv_h.matmul(&wf), w_dirs, b)
    }
}

impl FieldHead for RgbHead {
    fn name(&self) -> &str {
        "rgb"
    }
    fn output_dim(&self) -> usize {
        3
    }
    fn view_dependent(&self) -> bool {
        true
    }
    fn detach_weights(&self) -> bool {
        false
    }
    fn target_key(&self) -> &str {
        "rgb"
    }
    fn weight(&self) -> f32 {
        self.weight
    }
    fn forward(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Result<Var> {
        let dirs = directions.ok_or_else(|| {
            crate::Error::Unsupported("the rgb head reads view directions; none were given".into())
        })?;
        let pe = g.constant(self.dir_pe.encode(dirs));
        let (w_feature, w_dirs, b) = self.fused_views_weights(g);
        // views_linear over [feature_linear(feature), PE(d)] through split weight blocks.
        let h = Var::linear(
            &[feature, &pe],
            &[&w_feature, &w_dirs],
            b.as_ref(),
            Activation::Relu,
        );
        Ok(self.rgb_linear.forward(g, &h).sigmoid())
    }
    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Result<Var> {
        if target.shape() != rendered.shape() {
            return Err(crate::Error::Unsupported(format!(
                "rgb target of shape {:?}, expected {:?}",
                target.shape(),
                rendered.shape()
            )));
        }
        Ok(rendered.mse(&g.constant(target.clone())))
    }
    fn params(&self) -> Vec<Param> {
        [&self.feature_linear, &self.views_linear, &self.rgb_linear]
            .iter()
            .flat_map(|l| l.params())
            .collect()
    }
}
