//! A field head described by data: an MLP on the trunk feature (plus directions when
//! view-dependent) with one of three losses. Users register one from Python
//! (`snerl.register_head`) or a recipe without writing Rust.

use serde::{Deserialize, Serialize};

use crate::autograd::{Graph, Param, Var};
use crate::components::{ComponentConfig, FieldHead};
use crate::error::{Error, Result};
use crate::nn::{Linear, LinearConfig, Module};
use crate::rng::Rng;
use crate::tensor::{Activation, Tensor};

/// An activation of a declarative head's layers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeadActivation {
    #[default]
    Relu,
    Tanh,
    Sigmoid,
    Softplus,
    /// Identity.
    None,
}

/// The loss of a declarative head against its target.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeadLossKind {
    /// Mean squared error; target [R, out] (or [R] when out is 1).
    #[default]
    #[serde(rename = "mse")]
    Mse,
    /// Mean absolute error; target as for `mse`.
    #[serde(rename = "l1")]
    L1,
    /// Softmax cross-entropy of the composited logits [R, C] against class ids [R] (as f32).
    #[serde(rename = "cross-entropy", alias = "cross_entropy")]
    CrossEntropy,
}

/// Everything that defines a declarative head (a JSON object with these keys).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeclarativeHeadSpec {
    /// Registry name, also the parameter prefix `heads.{name}`.
    pub name: String,
    /// Width `W` of the trunk feature it reads (default 256).
    #[serde(default = "default_input_dim")]
    pub input_dim: usize,
    /// Hidden layer widths (default none: one linear layer).
    #[serde(default)]
    pub hidden: Vec<usize>,
    /// Activation after each hidden layer (default relu).
    #[serde(default)]
    pub activation: HeadActivation,
    /// Width of the per-sample output.
    pub output_dim: usize,
    /// Activation of the output layer (default none).
    #[serde(default = "default_output_activation")]
    pub output_activation: HeadActivation,
    /// The loss (default mse).
    #[serde(default)]
    pub loss: HeadLossKind,
    /// Weight of the loss in the total (default 1).
    #[serde(default = "default_weight")]
    pub weight: f32,
    /// Key of the target in the ray batch (default: the name).
    #[serde(default)]
    pub target_key: Option<String>,
    /// Whether the head also reads the view direction [N, 3] (default false).
    #[serde(default)]
    pub view_dependent: bool,
    /// Whether compositing weights are detached for this head (default true: the head's loss
    /// does not shape the density, as the reference does for its semantic and feature heads).
    #[serde(default = "default_true")]
    pub detach_weights: bool,
}

fn default_input_dim() -> usize {
    256
}
fn default_output_activation() -> HeadActivation {
    HeadActivation::None
}
fn default_weight() -> f32 {
    1.0
}
fn default_true() -> bool {
    true
}

impl DeclarativeHeadSpec {
    /// A one-layer MSE head `name` with `output_dim` outputs and every other field default.
    pub fn new(name: &str, output_dim: usize) -> Self {
        DeclarativeHeadSpec {
            name: name.into(),
            input_dim: default_input_dim(),
            hidden: vec![],
            activation: HeadActivation::Relu,
            output_dim,
            output_activation: HeadActivation::None,
            loss: HeadLossKind::Mse,
            weight: 1.0,
            target_key: None,
            view_dependent: false,
            detach_weights: true,
        }
    }

    /// Parses a spec from a JSON config; `what` names the config in errors.
    pub fn from_config(config: &ComponentConfig, what: &str) -> Result<Self> {
        let spec: Self = serde_json::from_value(config.clone())
            .map_err(|e| Error::invalid(format!("<{what} config>"), "declarative head", format!("{e} (expected keys: name, output_dim, input_dim, hidden, activation, output_activation, loss, weight, target_key, view_dependent, detach_weights)")))?;
        spec.validate()?;
        Ok(spec)
    }

    /// The spec as a JSON config.
    pub fn to_config(&self) -> ComponentConfig {
        serde_json::to_value(self).expect("a spec serialises")
    }

    /// Checks sizes and names.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, message: String| {
            Err(Error::invalid(
                format!("<declarative head {}>", self.name),
                field.to_string(),
                message,
            ))
        };
        if self.name.is_empty() {
            return bad("name", "expected a non-empty name".into());
        }
        if self.output_dim == 0 || self.input_dim == 0 || self.hidden.contains(&0) {
            return bad(
                "output_dim/input_dim/hidden",
                format!(
                    "expected positive widths, got input {} hidden {:?} output {}",
                    self.input_dim, self.hidden, self.output_dim
                ),
            );
        }
        if self.loss == HeadLossKind::CrossEntropy && self.output_dim < 2 {
            return bad(
                "output_dim",
                format!(
                    "cross-entropy needs at least 2 classes, got {}",
                    self.output_dim
                ),
            );
        }
        if !self.weight.is_finite() || self.weight < 0.0 {
            return bad(
                "weight",
                format!("expected a finite weight >= 0, got {}", self.weight),
            );
        }
        Ok(())
    }

    /// One line for `snerl plugins`.
    pub fn describe(&self) -> String {
        let mut sizes = vec![self.input_dim + if self.view_dependent { 3 } else { 0 }];
        sizes.extend(&self.hidden);
        sizes.push(self.output_dim);
        let sizes: Vec<String> = sizes.iter().map(|s| s.to_string()).collect();
        format!(
            "declarative head {} ({:?}), loss {:?} x {} on {:?}",
            sizes.join(" -> "),
            self.activation,
            self.loss,
            self.weight,
            self.target_key()
        )
    }

    /// The target key (the name unless set).
    pub fn target_key(&self) -> &str {
        self.target_key.as_deref().unwrap_or(&self.name)
    }

    /// Creates the head's layers `heads.{name}.layers.{i}`.
    pub fn build(&self, rng: &mut Rng) -> Result<DeclarativeHead> {
        self.validate()?;
        let mut sizes = vec![self.input_dim + if self.view_dependent { 3 } else { 0 }];
        sizes.extend(&self.hidden);
        sizes.push(self.output_dim);
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                LinearConfig::new(w[0], w[1]).init(&format!("heads.{}.layers.{i}", self.name), rng)
            })
            .collect();
        Ok(DeclarativeHead {
            spec: self.clone(),
            target_key: self.target_key().to_string(),
            layers,
        })
    }
}

/// A head built from a [`DeclarativeHeadSpec`].
pub struct DeclarativeHead {
    spec: DeclarativeHeadSpec,
    target_key: String,
    layers: Vec<Linear>,
}

impl DeclarativeHead {
    /// The spec it was built from.
    pub fn spec(&self) -> &DeclarativeHeadSpec {
        &self.spec
    }

    /// What the first layer reads: the feature, with the directions appended when the head
    /// is view-dependent.
    fn input(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Result<Var> {
        match (self.spec.view_dependent, directions) {
            (true, Some(d)) => Ok(Var::concat(&[feature, &g.constant(d.clone())], -1)),
            (true, None) => Err(Error::Unsupported(format!(
                "head {} is view-dependent but was given no directions",
                self.spec.name
            ))),
            (false, _) => Ok(feature.clone()),
        }
    }
}

/// `act(x W^T + b)` with ReLU fused into the linear kernel.
fn layer(g: &Graph, l: &Linear, x: &Var, act: HeadActivation) -> Var {
    match act {
        HeadActivation::Relu => l.forward_act(g, x, Activation::Relu),
        HeadActivation::Tanh => l.forward(g, x).tanh(),
        HeadActivation::Sigmoid => l.forward(g, x).sigmoid(),
        HeadActivation::Softplus => l.forward(g, x).softplus(),
        HeadActivation::None => l.forward(g, x),
    }
}

/// Class ids stored as f32 -> indices (panics on a negative or fractional id, naming it).
pub fn class_ids(target: &Tensor, classes: usize) -> Result<Vec<usize>> {
    target
        .to_vec()
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            if c >= 0.0 && c.fract() == 0.0 && (c as usize) < classes {
                Ok(c as usize)
            } else {
                Err(Error::Unsupported(format!(
                    "target class id {c} at ray {i} is not an integer in 0..{classes}"
                )))
            }
        })
        .collect()
}

/// `rendered` [R, out] against `target` ([R, out], or [R] when `out` is 1) with `kind`.
pub fn head_loss(g: &Graph, kind: HeadLossKind, rendered: &Var, target: &Tensor) -> Result<Var> {
    let out = rendered.shape()[rendered.shape().len() - 1];
    if kind == HeadLossKind::CrossEntropy {
        return Ok(rendered.cross_entropy(&class_ids(target, out)?));
    }
    let target = if target.shape() == rendered.shape() {
        target.clone()
    } else if target.numel() == rendered.value().numel() {
        target.reshape(rendered.shape())
    } else {
        return Err(Error::Unsupported(format!(
            "target of shape {:?} for an output of shape {:?}",
            target.shape(),
            rendered.shape()
        )));
    };
    let t = g.constant(target);
    Ok(match kind {
        HeadLossKind::Mse => rendered.mse(&t),
        _ => rendered.l1(&t),
    })
}

impl FieldHead for DeclarativeHead {
    fn name(&self) -> &str {
        &self.spec.name
    }
    fn output_dim(&self) -> usize {
        self.spec.output_dim
    }
    fn view_dependent(&self) -> bool {
        self.spec.view_dependent
    }
    fn detach_weights(&self) -> bool {
        self.spec.detach_weights
    }
    fn target_key(&self) -> &str {
        &self.target_key
    }
    fn target_on_host(&self) -> bool {
        self.spec.loss == HeadLossKind::CrossEntropy
    }
    fn weight(&self) -> f32 {
        self.spec.weight
    }

    /// feature [N, input_dim] (+ directions [N, 3] when view-dependent) -> [N, output_dim].
    fn forward(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Result<Var> {
        let x = self.input(g, feature, directions)?;
        let last = self.layers.len() - 1;
        Ok(self.layers.iter().enumerate().fold(x, |h, (i, l)| {
            let act = if i == last {
                self.spec.output_activation
            } else {
                self.spec.activation
            };
            layer(g, l, &h, act)
        }))
    }

    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Result<Var> {
        head_loss(g, self.spec.loss, rendered, target)
    }

    /// The whole MLP when it is affine throughout ([`FieldHead::tail_is_input`]), else its
    /// output layer when that has no activation.
    fn linear_tail(&self) -> Option<usize> {
        if self.tail_is_input() {
            return Some(self.spec.input_dim);
        }
        (self.spec.output_activation == HeadActivation::None && self.layers.len() >= 2)
            .then(|| self.spec.hidden[self.spec.hidden.len() - 1])
    }

    fn tail_is_input(&self) -> bool {
        self.spec.output_activation == HeadActivation::None
            && (self.spec.hidden.is_empty() || self.spec.activation == HeadActivation::None)
            && !self.spec.view_dependent
    }

    fn forward_hidden(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Result<Var> {
        if self.linear_tail().is_none() {
            return Err(Error::Unsupported(format!(
                "head {} has no linear tail",
                self.spec.name
            )));
        }
        if self.tail_is_input() {
            return Ok(feature.clone());
        }
        let x = self.input(g, feature, directions)?;
        let last = self.layers.len() - 1;
        Ok(self.layers[..last]
            .iter()
            .fold(x, |h, l| layer(g, l, &h, self.spec.activation)))
    }

    fn project(&self, g: &Graph, hidden: &Var, acc: &Tensor) -> Result<Var> {
        let first = if self.tail_is_input() {
            0
        } else {
            self.layers.len() - 1
        };
        Ok(super::project(g, &self.layers[first..], hidden, acc))
    }

    fn params(&self) -> Vec<Param> {
        self.layers.iter().flat_map(Module::params).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn spec_from_json_with_defaults_and_errors() {
        let spec = DeclarativeHeadSpec::from_config(
            &json!({"name": "depth", "output_dim": 1, "hidden": [64], "loss": "l1"}),
            "t",
        )
        .unwrap();
        assert_eq!(spec.input_dim, 256);
        assert_eq!(spec.target_key(), "depth");
        let head = spec.build(&mut Rng::new(0)).unwrap();
        assert_eq!(head.params().len(), 4);
        assert_eq!(head.params()[0].name(), "heads.depth.layers.0.weight");
        let err = DeclarativeHeadSpec::from_config(
            &json!({"name": "x", "output_dim": 1, "los": "l1"}),
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("los"), "{err}");
        let err = DeclarativeHeadSpec::from_config(
            &json!({"name": "x", "output_dim": 1, "loss": "cross-entropy"}),
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("at least 2 classes"), "{err}");
    }

    #[test]
    fn forward_and_loss_shapes() {
        let spec = DeclarativeHeadSpec {
            view_dependent: true,
            input_dim: 8,
            hidden: vec![4],
            ..DeclarativeHeadSpec::new("d", 1)
        };
        let head = spec.build(&mut Rng::new(1)).unwrap();
        let g = Graph::new();
        let f = g.input(Tensor::ones(&[5, 8]));
        let y = head.forward(&g, &f, Some(&Tensor::zeros(&[5, 3]))).unwrap();
        assert_eq!(y.shape(), &[5, 1]);
        let l = head.loss(&g, &y, &Tensor::zeros(&[5])).unwrap();
        assert_eq!(l.value().numel(), 1);
    }

    /// Inputs a head cannot take are errors, not panics (they may cross the plugin boundary).
    #[test]
    fn bad_targets_and_inputs_are_errors() {
        let spec = DeclarativeHeadSpec {
            input_dim: 4,
            loss: HeadLossKind::CrossEntropy,
            ..DeclarativeHeadSpec::new("sem", 3)
        };
        let head = spec.build(&mut Rng::new(0)).unwrap();
        let g = Graph::new();
        let y = head
            .forward(&g, &g.input(Tensor::ones(&[2, 4])), None)
            .unwrap();
        let e = head
            .loss(&g, &y, &Tensor::from_vec(vec![1.0, 200.0], &[2]))
            .err()
            .unwrap();
        assert!(e.to_string().contains("class id 200 at ray 1"), "{e}");
        let view = DeclarativeHeadSpec {
            input_dim: 4,
            view_dependent: true,
            ..DeclarativeHeadSpec::new("v", 1)
        };
        let head = view.build(&mut Rng::new(0)).unwrap();
        let e = head
            .forward(&g, &g.input(Tensor::ones(&[2, 4])), None)
            .err()
            .unwrap();
        assert!(e.to_string().contains("no directions"), "{e}");
    }
}
