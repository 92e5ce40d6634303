//! The agents as a dynamic plugin: `sac`, `curl` and `drqv2`, each created from a JSON config through the plugin
//! C ABI (`snerl_core::plugin`).
//!
//! The config is a [`SacConfig`] object plus, for the pixel encoder modes, `"encoder"`: the
//! encoder the agent copies, any encoder of the registry
//! ([`snerl_core::encoder_source::EncoderSource`]: `{"checkpoint": PATH}` or `{"random":
//! SPEC, "seed": S}`), and `"device"`: `"cpu"` (default) or `"wgpu"` ([`crate::device`]).

use snerl_core::components::{Agent, ComponentConfig};
use snerl_core::encoder_source::EncoderSource;
use snerl_core::Result;

use crate::drqv2::{DrqV2Agent, DrqV2Config};
use crate::sac::{SacAgent, SacConfig};

/// Makes CURL (Laskin et al. 2020): SAC in the `finetune` mode with the contrastive loss on
/// random crops; its config is a [`SacConfig`] whose `encoder_mode` defaults to `finetune`
/// and `curl` to true (`frame_size`, the frames' size before the crops, is required).
pub fn make_curl(config: &ComponentConfig) -> Result<Box<dyn Agent>> {
    let mut config = config.clone();
    if let Some(o) = config.as_object_mut() {
        o.entry("encoder_mode").or_insert("finetune".into());
        o.entry("curl").or_insert(true.into());
    }
    make_sac(&config)
}

/// Makes the agent from its config (see the module docs).
pub fn make_sac(config: &ComponentConfig) -> Result<Box<dyn Agent>> {
    let mut config = config.clone();
    let encoder = config.as_object_mut().and_then(|o| o.remove("encoder"));
    let device = crate::device::take(&mut config, "sac config")?;
    let sac = SacConfig::from_json(&config.to_string(), "sac config")?;
    let agent = match encoder {
        None | Some(serde_json::Value::Null) => SacAgent::new(sac)?,
        Some(spec) => {
            let encoder = EncoderSource::from_config(&spec, "sac config")?.build()?;
            SacAgent::with_encoder(sac, encoder.as_ref())?
        }
    };
    agent.to_device(&device);
    Ok(Box::new(agent))
}

/// Makes DrQ-v2 from its config (a [`DrqV2Config`] object, plus `"device"`).
pub fn make_drqv2(config: &ComponentConfig) -> Result<Box<dyn Agent>> {
    let mut config = config.clone();
    let device = crate::device::take(&mut config, "drqv2 config")?;
    let agent = DrqV2Agent::new(DrqV2Config::from_json(&config.to_string(), "drqv2 config")?)?;
    agent.to_device(&device);
    Ok(Box::new(agent))
}

snerl_core::export_plugin! {
    name: "snerl-sac",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: [],
    aux_losses: [],
    agents: [
        "sac" => make_sac: "Soft Actor-Critic (SNeRL's downstream agent): vectors, or frames through its own copies of a pretrained encoder (reference / finetune)",
        "curl" => make_curl: "CURL: SAC trained end to end on random crops with a contrastive loss (bilinear, momentum encoder)",
        "drqv2" => make_drqv2: "DrQ-v2: DDPG on randomly shifted frames with n-step returns and scheduled exploration noise, its own encoder trained by the critic",
    ],
}
