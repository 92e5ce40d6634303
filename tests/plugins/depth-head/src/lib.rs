//! A `depth` field head written against snerl-core's native API: trunk feature [N, W] ->
//! hidden (ReLU) -> 1 per sample; composited along rays it gives the expected depth [R, 1],
//! trained with MSE against the ray batch's `depth` [R]. It is the worked example of
//! docs/plugins.md.

use serde::Deserialize;
use snerl_core::autograd::{Graph, Param, Var};
use snerl_core::components::{ComponentConfig, FieldHead};
use snerl_core::nn::{Linear, LinearConfig, Module};
use snerl_core::plugin::sdk::parse_config;
use snerl_core::tensor::Activation;
use snerl_core::{Result, Rng, Tensor};

/// Settings (all optional).
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct DepthConfig {
    /// Width of the trunk feature.
    input_dim: usize,
    /// Width of the hidden layer.
    hidden: usize,
    /// Loss weight.
    weight: f32,
}

impl Default for DepthConfig {
    fn default() -> Self {
        DepthConfig { input_dim: 256, hidden: 64, weight: 0.1 }
    }
}

struct DepthHead {
    hidden: Linear,
    out: Linear,
    weight: f32,
}

impl FieldHead for DepthHead {
    fn name(&self) -> &str {
        "depth"
    }
    fn output_dim(&self) -> usize {
        1
    }
    fn view_dependent(&self) -> bool {
        false
    }
    /// Depth should shape the density, so the compositing weights stay attached.
    fn detach_weights(&self) -> bool {
        false
    }
    fn target_key(&self) -> &str {
        "depth"
    }
    fn weight(&self) -> f32 {
        self.weight
    }
    /// feature [N, W] -> [N, 1].
    fn forward(&self, g: &Graph, feature: &Var, _directions: Option<&Tensor>) -> Result<Var> {
        let h = self.hidden.forward_act(g, feature, Activation::Relu);
        Ok(self.out.forward(g, &h))
    }
    /// rendered [R, 1] against depth [R].
    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Result<Var> {
        Ok(rendered.mse(&g.constant(target.reshape(rendered.shape()))))
    }
    fn params(&self) -> Vec<Param> {
        [self.hidden.params(), self.out.params()].concat()
    }
}

fn make_depth(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn FieldHead>> {
    let c: DepthConfig = parse_config(config, "depth")?;
    Ok(Box::new(DepthHead {
        hidden: LinearConfig::new(c.input_dim, c.hidden).init("heads.depth.hidden", rng),
        out: LinearConfig::new(c.hidden, 1).init("heads.depth.out", rng),
        weight: c.weight,
    }))
}

snerl_core::export_plugin! {
    name: "depth-head",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: ["depth" => make_depth: "expected depth along rays (MSE), an out-of-tree example"],
    aux_losses: [],
}
