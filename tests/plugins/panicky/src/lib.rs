//! A field head `panicky` (feature [N, W] -> sum over W, [N, 1]) that panics in the step its
//! config names: `{"panic_in": "create" | "forward" | "backward" | "loss" | "none"}`. The host
//! must get an error for each and carry on.

use serde::Deserialize;
use snerl_core::autograd::{Graph, Param, Var};
use snerl_core::components::{ComponentConfig, FieldHead};
use snerl_core::plugin::sdk::parse_config;
use snerl_core::{Result, Rng, Tensor};

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct Config {
    panic_in: String,
}

struct Panicky {
    panic_in: String,
}

impl FieldHead for Panicky {
    fn name(&self) -> &str {
        "panicky"
    }
    fn output_dim(&self) -> usize {
        1
    }
    fn view_dependent(&self) -> bool {
        false
    }
    fn detach_weights(&self) -> bool {
        true
    }
    fn target_key(&self) -> &str {
        "panicky"
    }
    fn weight(&self) -> f32 {
        1.0
    }
    fn forward(&self, g: &Graph, feature: &Var, _: Option<&Tensor>) -> Result<Var> {
        assert!(
            self.panic_in != "forward",
            "panicky: told to panic in forward"
        );
        let y = feature.sum_axis(-1, true);
        if self.panic_in == "backward" {
            let v = y.value().clone();
            return Ok(g.custom(&[&y], v, |_, _| {
                panic!("panicky: told to panic in backward")
            }));
        }
        Ok(y)
    }
    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Result<Var> {
        assert!(self.panic_in != "loss", "panicky: told to panic in loss");
        Ok(rendered.mse(&g.constant(target.reshape(rendered.shape()))))
    }
    fn params(&self) -> Vec<Param> {
        vec![]
    }
}

fn make(config: &ComponentConfig, _: &mut Rng) -> Result<Box<dyn FieldHead>> {
    let config: Config = parse_config(config, "panicky")?;
    assert!(
        config.panic_in != "create",
        "panicky: told to panic in create"
    );
    Ok(Box::new(Panicky {
        panic_in: config.panic_in,
    }))
}

snerl_core::export_plugin! {
    name: "panicky",
    version: "0.0.1",
    field_heads: ["panicky" => make: "test head that panics on request"],
    aux_losses: [],
}
