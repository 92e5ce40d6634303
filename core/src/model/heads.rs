//! Built-in field heads, as in the reference NeRF of SNeRL:
//!
//! - `rgb`: `feature_linear` (W -> W), then `[feature, PE(d)]` (PE of the view direction, 4
//!   frequencies, 27 dims) -> W/2 with ReLU (`views_linear`), -> 3 (`rgb_linear`), sigmoid;
//!   MSE loss, weight 1, weights not detached.
//! - `semantic`: W -> W -> classes (two linear layers, no activation between); cross-entropy
//!   of the composited logits; weight 0.004; weights detached.
//! - `feature`: W -> W -> C; MSE against teacher features; weight 0.04; weights detached.
//!
//! The component registry (dynamic plugins) provides `semantic` and `feature` too; these
//! built-ins are the fallback [`build_head`] uses for names it is not given a factory for.

use serde_json::json;

use crate::autograd::{Graph, Param, Var};
use crate::components::{ComponentConfig, FieldHead};
use crate::error::{Error, Result};
use crate::nn::{join, Linear, LinearConfig, Module, PositionalEncoding};
use crate::rng::Rng;
use crate::tensor::{Activation, Tensor};

fn get_f32(c: &ComponentConfig, key: &str, default: f32) -> f32 {
    c.get(key)
        .and_then(|v| v.as_f64())
        .map_or(default, |v| v as f32)
}

fn get_usize(c: &ComponentConfig, key: &str) -> Option<usize> {
    c.get(key).and_then(|v| v.as_u64()).map(|v| v as usize)
}

fn get_bool(c: &ComponentConfig, key: &str, default: bool) -> bool {
    c.get(key).and_then(|v| v.as_bool()).unwrap_or(default)
}

/// The view-dependent colour branch.
pub struct RgbHead {
    pub feature_linear: Linear,
    pub views_linear: Linear,
    pub rgb_linear: Linear,
    pub dir_pe: PositionalEncoding,
    pub weight: f32,
}

impl RgbHead {
    pub fn new(
        name: &str,
        width: usize,
        dir_frequencies: usize,
        weight: f32,
        rng: &mut Rng,
    ) -> Self {
        let dir_pe = PositionalEncoding::new(dir_frequencies);
        let d = dir_pe.output_dim(3);
        RgbHead {
            feature_linear: LinearConfig::new(width, width)
                .init(&join(name, "feature_linear"), rng),
            views_linear: LinearConfig::new(width + d, width / 2)
                .init(&join(name, "views_linear"), rng),
            rgb_linear: LinearConfig::new(width / 2, 3).init(&join(name, "rgb_linear"), rng),
            dir_pe,
            weight,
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
    fn forward(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Var {
        let dirs = directions.expect("the rgb head reads view directions");
        let pe = g.constant(self.dir_pe.encode(dirs));
        let (w_feature, w_dirs, b) = self.fused_views_weights(g);
        // views_linear over [feature_linear(feature), PE(d)] through split weight blocks.
        let h = Var::linear(
            &[feature, &pe],
            &[&w_feature, &w_dirs],
            b.as_ref(),
            Activation::Relu,
        );
        self.rgb_linear.forward(g, &h).sigmoid()
    }
    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Var {
        rendered.mse(&g.constant(target.clone()))
    }
    fn params(&self) -> Vec<Param> {
        [&self.feature_linear, &self.views_linear, &self.rgb_linear]
            .iter()
            .flat_map(|l| l.params())
            .collect()
    }
}

/// Loss of a [`LinearHead`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeadLoss {
    /// Cross-entropy of logits against class ids.
    CrossEntropy,
    /// Mean squared error.
    Mse,
}

/// Two linear layers on the trunk feature (the reference's semantic and DINO heads).
pub struct LinearHead {
    pub name: String,
    pub target_key: String,
    pub layers: [Linear; 2],
    pub loss: HeadLoss,
    pub weight: f32,
    pub detach: bool,
}

impl LinearHead {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        name: &str,
        prefix: &str,
        target_key: &str,
        width: usize,
        out: usize,
        loss: HeadLoss,
        weight: f32,
        detach: bool,
        rng: &mut Rng,
    ) -> Self {
        LinearHead {
            name: name.into(),
            target_key: target_key.into(),
            layers: [
                LinearConfig::new(width, width).init(&join(prefix, "layers.0"), rng),
                LinearConfig::new(width, out).init(&join(prefix, "layers.1"), rng),
            ],
            loss,
            weight,
            detach,
        }
    }
}

impl FieldHead for LinearHead {
    fn name(&self) -> &str {
        &self.name
    }
    fn output_dim(&self) -> usize {
        self.layers[1].d_out()
    }
    fn view_dependent(&self) -> bool {
        false
    }
    fn detach_weights(&self) -> bool {
        self.detach
    }
    fn target_key(&self) -> &str {
        &self.target_key
    }
    fn weight(&self) -> f32 {
        self.weight
    }
    fn forward(&self, g: &Graph, feature: &Var, _directions: Option<&Tensor>) -> Var {
        self.layers[1].forward(g, &self.layers[0].forward(g, feature))
    }
    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Var {
        match self.loss {
            HeadLoss::CrossEntropy => {
                let ids: Vec<usize> = target.data().iter().map(|&v| v as usize).collect();
                rendered.cross_entropy(&ids)
            }
            HeadLoss::Mse => rendered.mse(&g.constant(target.clone())),
        }
    }
    fn params(&self) -> Vec<Param> {
        self.layers.iter().flat_map(Module::params).collect()
    }
    /// Both layers are affine (no activation between them): the head composites the trunk
    /// feature itself and runs both layers per ray.
    fn linear_tail(&self) -> Option<usize> {
        Some(self.layers[0].d_in())
    }
    fn tail_is_input(&self) -> bool {
        true
    }
    fn forward_hidden(&self, _g: &Graph, feature: &Var, _directions: Option<&Tensor>) -> Var {
        feature.clone()
    }
    fn project(&self, g: &Graph, hidden: &Var, acc: &Tensor) -> Var {
        crate::heads::project(g, &self.layers, hidden, acc)
    }
}

/// Builds a built-in head from its config (`{"name": "rgb" | "semantic" | "feature", ...}`)
/// reading the trunk feature of width `width`. `prefix` names its parameters.
/// Settings: `weight`; `rgb`: `dir_frequencies` (4); `semantic`: `classes` (required),
/// `detach_weights` (true); `feature`: `dim` (required), `detach_weights` (true).
pub fn build_head(
    config: &ComponentConfig,
    prefix: &str,
    width: usize,
    rng: &mut Rng,
) -> Result<Box<dyn FieldHead>> {
    let name = config.get("name").and_then(|v| v.as_str()).unwrap_or("");
    let bad = |m: String| Error::Unsupported(format!("head {name:?}: {m}"));
    Ok(match name {
        "rgb" => Box::new(RgbHead::new(
            prefix,
            width,
            get_usize(config, "dir_frequencies").unwrap_or(4),
            get_f32(config, "weight", 1.0),
            rng,
        )),
        "semantic" => {
            let classes =
                get_usize(config, "classes").ok_or_else(|| bad("needs \"classes\"".into()))?;
            Box::new(LinearHead::new(
                "semantic",
                prefix,
                "semantic",
                width,
                classes,
                HeadLoss::CrossEntropy,
                get_f32(config, "weight", 0.004),
                get_bool(config, "detach_weights", true),
                rng,
            ))
        }
        "feature" => {
            let dim = get_usize(config, "dim").ok_or_else(|| bad("needs \"dim\"".into()))?;
            Box::new(LinearHead::new(
                "feature",
                prefix,
                "features",
                width,
                dim,
                HeadLoss::Mse,
                get_f32(config, "weight", 0.04),
                get_bool(config, "detach_weights", true),
                rng,
            ))
        }
        other => {
            return Err(Error::Unsupported(format!(
                "unknown head {other:?} (built-in: rgb, semantic, feature)"
            )))
        }
    })
}

/// The config of the RGB head (NeRF-RL's only head).
pub fn rgb_config() -> ComponentConfig {
    json!({"name": "rgb"})
}
