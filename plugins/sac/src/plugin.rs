//! SAC as a dynamic plugin: the agent `sac`, created from a JSON config through the plugin
//! C ABI (`snerl_core::plugin`).
//!
//! The config is a [`SacConfig`] object plus, for the pixel encoder modes, `"encoder"`: the
//! pretrained encoder the agent copies, `{"checkpoint": PATH}` (a pretraining checkpoint) or
//! `{"random": EncoderConfig, "seed": S}` (a freshly initialised one).

use snerl_core::components::{Agent, ComponentConfig};
use snerl_core::model::{ConvEncoder, EncoderConfig};
use snerl_core::{Error, Result, Rng};

use crate::sac::{SacAgent, SacConfig};

/// The pretrained encoder named by an `"encoder"` config entry.
pub fn encoder_from_config(spec: &serde_json::Value) -> Result<ConvEncoder> {
    if let Some(path) = spec.get("checkpoint").and_then(|p| p.as_str()) {
        return snerl_core::train::load_encoder(std::path::Path::new(path));
    }
    if let Some(cfg) = spec.get("random") {
        let cfg: EncoderConfig = serde_json::from_value(cfg.clone())
            .map_err(|e| Error::invalid("sac config", "encoder.random", e.to_string()))?;
        let seed = spec.get("seed").and_then(|s| s.as_u64()).unwrap_or(0);
        return Ok(cfg.init("encoder", &mut Rng::new(seed)));
    }
    Err(Error::invalid("sac config", "encoder", format!("{spec}: expected {{\"checkpoint\": PATH}} or {{\"random\": EncoderConfig, \"seed\": S}}")))
}

/// Makes the agent from its config (see the module docs).
pub fn make_sac(config: &ComponentConfig) -> Result<Box<dyn Agent>> {
    let mut config = config.clone();
    let encoder = config.as_object_mut().and_then(|o| o.remove("encoder"));
    let sac = SacConfig::from_json(&config.to_string(), "sac config")?;
    let agent = match encoder {
        None | Some(serde_json::Value::Null) => SacAgent::new(sac)?,
        Some(spec) => SacAgent::with_encoder(sac, &encoder_from_config(&spec)?)?,
    };
    Ok(Box::new(agent))
}

snerl_core::export_plugin! {
    name: "snerl-sac",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: [],
    aux_losses: [],
    agents: ["sac" => make_sac: "Soft Actor-Critic (SNeRL's downstream agent): vectors, or frames through its own copies of a pretrained encoder (reference / finetune)"],
}
