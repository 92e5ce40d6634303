//! The `feature` field head: trunk feature [N, 256] -> 256 -> teacher dim (DINO ViT-S: 384),
//! composited along rays (detached weights by default) and distilled against the teacher's
//! `features` [R, C]. Loss L1 (the paper) or MSE (the reference code), weight 0.04.

use serde::Deserialize;
use snerl_core::components::{ComponentConfig, FieldHead};
use snerl_core::heads::declarative::{DeclarativeHeadSpec, HeadActivation, HeadLossKind};
use snerl_core::plugin::sdk::parse_config;
use snerl_core::{Error, Result, Rng};

/// Settings of the `feature` head (all optional).
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureConfig {
    /// Channels `C` of the teacher's features (384 for DINO ViT-S).
    pub dim: usize,
    /// Width of the trunk feature.
    pub input_dim: usize,
    /// Width of the hidden layer.
    pub hidden: usize,
    /// Activation after the hidden layer: `none` (default, as the reference code: the head is
    /// then linear in the trunk feature and runs per ray after compositing, see
    /// `FieldHead::tail_is_input`) or `relu`.
    pub hidden_activation: HeadActivation,
    /// `"l1"` (default, the paper) or `"mse"` (the reference code).
    pub loss: String,
    /// Loss weight.
    pub weight: f32,
    /// Detach the compositing weights (default true, as the reference).
    pub detach_weights: bool,
    /// Key of the teacher features [R, C] in the ray batch.
    pub target_key: String,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            dim: 384,
            input_dim: 256,
            hidden: 256,
            hidden_activation: HeadActivation::None,
            loss: "l1".into(),
            weight: 0.04,
            detach_weights: true,
            target_key: "features".into(),
        }
    }
}

impl FeatureConfig {
    /// The head as a declarative spec (its layers are `heads.feature.layers.{0,1}`).
    pub fn spec(&self) -> Result<DeclarativeHeadSpec> {
        let loss = match self.loss.as_str() {
            "l1" => HeadLossKind::L1,
            "mse" => HeadLossKind::Mse,
            other => {
                return Err(Error::invalid(
                    "<feature config>",
                    "loss",
                    format!("expected \"l1\" or \"mse\", got {other:?}"),
                ))
            }
        };
        Ok(DeclarativeHeadSpec {
            input_dim: self.input_dim,
            hidden: vec![self.hidden],
            activation: self.hidden_activation,
            loss,
            weight: self.weight,
            target_key: Some(self.target_key.clone()),
            view_dependent: false,
            detach_weights: self.detach_weights,
            ..DeclarativeHeadSpec::new("feature", self.dim)
        })
    }
}

fn make_feature(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn FieldHead>> {
    let config: FeatureConfig = parse_config(config, "feature")?;
    Ok(Box::new(config.spec()?.build(rng)?))
}

snerl_core::export_plugin! {
    name: "feature-field",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: ["feature" => make_feature: "distilled teacher features 256 -> 256 -> dim, L1 (or MSE), weight 0.04"],
    aux_losses: [],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_loss_setting() {
        let head = make_feature(&serde_json::json!({}), &mut Rng::new(0)).unwrap();
        assert_eq!(
            (head.output_dim(), head.weight(), head.target_key()),
            (384, 0.04, "features")
        );
        assert!(head.tail_is_input(), "two affine layers, as the reference");
        let relu = make_feature(
            &serde_json::json!({"hidden_activation": "relu"}),
            &mut Rng::new(0),
        )
        .unwrap();
        assert!(!relu.tail_is_input() && relu.linear_tail() == Some(256));
        assert!(make_feature(
            &serde_json::json!({"loss": "mse", "dim": 8}),
            &mut Rng::new(0)
        )
        .is_ok());
        let err = make_feature(&serde_json::json!({"loss": "huber"}), &mut Rng::new(0))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("expected \"l1\" or \"mse\""), "{err}");
    }
}
