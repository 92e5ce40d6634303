//! Test support: a registry with SNeRL's `semantic` and `feature` heads for tests of the core
//! that cannot load the plugins that ship them (`plugins/semantic-field`,
//! `plugins/feature-field`). Not part of the API.

use serde::Deserialize;

use crate::components::{ComponentConfig, FieldHead};
use crate::heads::declarative::{DeclarativeHeadSpec, HeadActivation, HeadLossKind};
use crate::plugin::sdk::parse_config;
use crate::registry::{Entry, Kind, Registry};
use crate::rng::Rng;
use crate::Result;

/// Settings of the test heads: `classes` (semantic) or `dim` (feature) outputs, the trunk
/// width `input_dim` (set by the model), and the feature head's `loss` (`mse`, the reference
/// code's, as in the PyTorch fixtures; the plugin's default is the paper's `l1`).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TestHeadConfig {
    input_dim: usize,
    #[serde(default)]
    classes: Option<usize>,
    #[serde(default)]
    dim: Option<usize>,
    #[serde(default)]
    loss: HeadLossKind,
}

fn two_layer(name: &str, config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn FieldHead>> {
    let c: TestHeadConfig = parse_config(config, name)?;
    let (out, loss, weight, target) = match name {
        "semantic" => (c.classes, HeadLossKind::CrossEntropy, 0.004, "semantic"),
        _ => (c.dim, c.loss, 0.04, "features"),
    };
    let out = out.ok_or_else(|| {
        crate::Error::invalid(
            format!("<{name} config>"),
            name,
            "expected the output width (classes / dim)",
        )
    })?;
    let spec = DeclarativeHeadSpec {
        input_dim: c.input_dim,
        hidden: vec![c.input_dim],
        activation: HeadActivation::None,
        loss,
        weight,
        target_key: Some(target.into()),
        ..DeclarativeHeadSpec::new(name, out)
    };
    Ok(Box::new(spec.build(rng)?))
}

/// [`Registry::with_builtins`] plus `semantic` and `feature` heads shaped as the plugins'.
pub fn registry() -> Registry {
    let mut reg = Registry::with_builtins();
    for name in ["semantic", "feature"] {
        let entry = Entry::built_in(name, Kind::FieldHead, "test head (the plugin's shape)");
        reg.register_field_head(
            entry,
            std::rc::Rc::new(move |c, rng| two_layer(name, c, rng)),
        )
        .expect("new names");
    }
    reg
}
