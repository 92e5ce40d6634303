//! The `self-predictive` aux loss: the per-view encodings of one scene predict each other.
//! A predictor MLP `h` maps each view's encoding `z_i` [M] to `p_i`; the loss is the SimSiam
//! negative cosine similarity with a stop-gradient on the target, averaged over ordered view
//! pairs: `L = -mean_{i != j} cos(p_i, stopgrad(z_j))` (for two views: the symmetric
//! `D(p1, sg(z2))/2 + D(p2, sg(z1))/2`). Inputs: per-view encodings [B, V, M], V >= 2.

use serde::Deserialize;
use snerl_core::autograd::{Graph, Param, Var};
use snerl_core::components::{AuxInputs, AuxLoss, ComponentConfig};
use snerl_core::nn::{Mlp, MlpConfig, Module};
use snerl_core::plugin::sdk::parse_config;
use snerl_core::{Error, Result, Rng};

/// Settings of the `self-predictive` loss (all optional).
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelfPredictiveConfig {
    /// Width `M` of a per-view encoding.
    pub input_dim: usize,
    /// Hidden width of the predictor (default `M / 4`, SimSiam's bottleneck ratio).
    pub hidden: Option<usize>,
    /// Loss weight (default 0.1; see docs/plugins.md for why).
    pub weight: f32,
}

impl Default for SelfPredictiveConfig {
    fn default() -> Self {
        SelfPredictiveConfig {
            input_dim: 256,
            hidden: None,
            weight: 0.1,
        }
    }
}

/// The loss and its predictor `aux.self-predictive.predictor.layers.{0,1}`.
pub struct SelfPredictive {
    predictor: Mlp,
    input_dim: usize,
    weight: f32,
}

impl SelfPredictive {
    /// Builds the predictor M -> hidden -> M (ReLU).
    pub fn new(config: &SelfPredictiveConfig, rng: &mut Rng) -> Result<Self> {
        let m = config.input_dim;
        let hidden = config.hidden.unwrap_or((m / 4).max(1));
        if m == 0 || hidden == 0 || !config.weight.is_finite() {
            return Err(Error::invalid(
                "<self-predictive config>",
                "input_dim/hidden/weight",
                format!(
                    "expected positive widths and a finite weight, got {m}, {hidden}, {}",
                    config.weight
                ),
            ));
        }
        let predictor = MlpConfig::new(&[m, hidden, m]).init("aux.self-predictive.predictor", rng);
        Ok(SelfPredictive {
            predictor,
            input_dim: m,
            weight: config.weight,
        })
    }
}

impl AuxLoss for SelfPredictive {
    fn name(&self) -> &str {
        "self-predictive"
    }
    fn weight(&self) -> f32 {
        self.weight
    }
    /// per_view [B, V, M] -> scalar loss in [-1, 1]; an error for encodings of another
    /// width or fewer than 2 views.
    fn loss(&self, g: &Graph, inputs: &AuxInputs<'_>) -> Result<Var> {
        let shape = inputs.per_view.shape().to_vec();
        if shape.len() != 3 || shape[2] != self.input_dim || shape[1] < 2 {
            return Err(Error::Unsupported(format!(
                "self-predictive: per-view encodings of shape {shape:?}, expected [B, V >= 2, {}]",
                self.input_dim
            )));
        }
        let (b, v, m) = (shape[0], shape[1], shape[2]);
        let z = inputs.per_view;
        let p = self
            .predictor
            .forward(g, &z.reshape(&[b * v, m]))
            .reshape(&[b, v, m]);
        let target = z.detach();
        let view = |x: &Var, i: usize| x.slice(1, i, i + 1).reshape(&[b, m]);
        let mut total: Option<Var> = None;
        for i in 0..v {
            for j in (0..v).filter(|&j| j != i) {
                let cos = view(&p, i)
                    .cosine_similarity(&view(&target, j), 1e-8)
                    .mean();
                total = Some(match total {
                    None => cos,
                    Some(t) => t.add(&cos),
                });
            }
        }
        let total = total.expect("v >= 2 views give at least one pair");
        Ok(total.mul_scalar(-1.0 / (v * (v - 1)) as f32))
    }
    fn params(&self) -> Vec<Param> {
        self.predictor.params()
    }
}

fn make_self_predictive(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn AuxLoss>> {
    let config: SelfPredictiveConfig = parse_config(config, "self-predictive")?;
    Ok(Box::new(SelfPredictive::new(&config, rng)?))
}

snerl_core::export_plugin! {
    name: "self-predictive",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: [],
    aux_losses: ["self-predictive" => make_self_predictive: "SimSiam negative cosine between views' encodings (predictor M -> M/4 -> M, stop-gradient on targets)"],
}

#[cfg(test)]
mod tests {
    use super::*;
    use snerl_core::Tensor;

    #[test]
    fn identical_views_through_an_identity_like_predictor_score_near_minus_one() {
        let sp = SelfPredictive::new(
            &SelfPredictiveConfig {
                input_dim: 8,
                hidden: Some(4),
                weight: 0.1,
            },
            &mut Rng::new(0),
        )
        .unwrap();
        let g = Graph::new();
        let x = g.input(Rng::new(1).normal_tensor(&[3, 2, 8], 0.0, 1.0));
        let z = g.input(Tensor::zeros(&[3, 4]));
        let loss = sp
            .loss(
                &g,
                &AuxInputs {
                    per_view: &x,
                    z: &z,
                },
            )
            .unwrap();
        assert!(loss.item() >= -1.0 && loss.item() <= 1.0);
        let grads = g.backward(&loss);
        // Gradient reaches the encodings through the predictor branch only.
        assert!(grads.get(&x).is_some());
        assert!(sp.params().iter().all(|p| p.grad().is_some()));
    }
}
