//! The `semantic` field head: trunk feature [N, 256] -> 256 -> classes logits, composited
//! along rays (with detached weights by default) and trained with softmax cross-entropy
//! against the `semantic` class ids, weight 0.004 (both as in the reference implementation).

use serde::Deserialize;
use snerl_core::components::{ComponentConfig, FieldHead};
use snerl_core::heads::declarative::{DeclarativeHeadSpec, HeadActivation, HeadLossKind};
use snerl_core::plugin::sdk::parse_config;
use snerl_core::{Result, Rng};

/// Settings of the `semantic` head (all optional).
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SemanticConfig {
    /// Number of classes (the reference's Meta-World scenes have 5).
    pub classes: usize,
    /// Width of the trunk feature.
    pub input_dim: usize,
    /// Width of the hidden layer.
    pub hidden: usize,
    /// Activation after the hidden layer: `none` (default: the reference code stacks two
    /// linear layers with nothing between them, so the head is linear in the trunk feature
    /// and runs per ray after compositing, see `FieldHead::tail_is_input`) or `relu`.
    pub hidden_activation: HeadActivation,
    /// Loss weight.
    pub weight: f32,
    /// Detach the compositing weights (default true, as the reference: the semantic loss
    /// does not shape the density).
    pub detach_weights: bool,
    /// Key of the class ids [R] (as f32) in the ray batch.
    pub target_key: String,
}

impl Default for SemanticConfig {
    fn default() -> Self {
        SemanticConfig {
            classes: 5,
            input_dim: 256,
            hidden: 256,
            hidden_activation: HeadActivation::None,
            weight: 0.004,
            detach_weights: true,
            target_key: "semantic".into(),
        }
    }
}

impl SemanticConfig {
    /// The head as a declarative spec (its layers are `heads.semantic.layers.{0,1}`).
    pub fn spec(&self) -> DeclarativeHeadSpec {
        DeclarativeHeadSpec {
            input_dim: self.input_dim,
            hidden: vec![self.hidden],
            activation: self.hidden_activation,
            loss: HeadLossKind::CrossEntropy,
            weight: self.weight,
            target_key: Some(self.target_key.clone()),
            view_dependent: false,
            detach_weights: self.detach_weights,
            ..DeclarativeHeadSpec::new("semantic", self.classes)
        }
    }
}

fn make_semantic(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn FieldHead>> {
    let config: SemanticConfig = parse_config(config, "semantic")?;
    Ok(Box::new(config.spec().build(rng)?))
}

snerl_core::export_plugin! {
    name: "semantic-field",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: ["semantic" => make_semantic: "semantic logits 256 -> 256 -> classes, cross-entropy on class ids, weight 0.004"],
    aux_losses: [],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_reference() {
        let head = make_semantic(&serde_json::json!({}), &mut Rng::new(0)).unwrap();
        assert_eq!(
            (
                head.output_dim(),
                head.weight(),
                head.target_key(),
                head.view_dependent(),
                head.detach_weights()
            ),
            (5, 0.004, "semantic", false, true)
        );
        assert!(head.tail_is_input(), "two affine layers, as the reference");
        let shapes: Vec<Vec<usize>> = head.params().iter().map(|p| p.shape()).collect();
        assert_eq!(
            shapes,
            vec![vec![256, 256], vec![256], vec![5, 256], vec![5]]
        );
        assert!(make_semantic(&serde_json::json!({"clases": 3}), &mut Rng::new(0)).is_err());
    }
}
