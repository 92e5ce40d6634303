//! The `pixel` encoder: the single-view convolutional encoder of SAC-AE and CURL (Yarats et
//! al. 2019, `PixelEncoder`; Laskin et al. 2020), which CURL and the single-view baselines of
//! SNeRL's comparison use:
//! 4 convolutions of 32 filters 3x3 (the first with stride 2, no padding), ReLU; flatten;
//! `fc` to `latent_dim` (50); LayerNorm; tanh only with `tanh` (off: as CURL's critic, which
//! reads the LayerNorm output, `output_logits=True`; an agent's actor applies tanh itself).
//!
//! As an [`Encoder`] of the registry: the convolutions are the extractor; `combine` is `fc`
//! of each view (the camera matrix is not read: a single-view method has none to use); `pool`
//! averages the views (one view: itself), then LayerNorm and tanh. `combine` is affine, so
//! agents may keep one view-mean feature row per frame.

use serde::{Deserialize, Serialize};
use snerl_core::autograd::{Graph, Param, Var};
use snerl_core::components::{ComponentConfig, Encoder};
use snerl_core::nn::{
    join, Conv2d, Conv2dConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig, Module,
};
use snerl_core::plugin::sdk::parse_config;
use snerl_core::tensor::Activation;
use snerl_core::{Result, Rng};

/// The registry name.
pub const NAME: &str = "pixel";

/// Settings of the `pixel` encoder (all optional).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PixelEncoderConfig {
    /// Input image height and width (snerl's cameras: 128 x 128; CURL crops to 84 x 84).
    pub image_size: [usize; 2],
    /// Convolution layers (4, CURL's `num_layers`).
    pub conv_layers: usize,
    /// Filters per convolution (32, CURL's `num_filters`).
    pub filters: usize,
    /// Width of the latent (50, CURL's `encoder_feature_dim`).
    pub latent_dim: usize,
    /// tanh after the LayerNorm (off: CURL's critic reads the LayerNorm output and its actor
    /// the tanh, which the SAC agent applies).
    pub tanh: bool,
}

impl Default for PixelEncoderConfig {
    fn default() -> Self {
        PixelEncoderConfig {
            image_size: [128, 128],
            conv_layers: 4,
            filters: 32,
            latent_dim: 50,
            tanh: false,
        }
    }
}

impl PixelEncoderConfig {
    /// Spatial size after the convolutions.
    pub fn conv_output_size(&self) -> (usize, usize) {
        let [mut h, mut w] = self.image_size;
        for i in 0..self.conv_layers {
            let s = if i == 0 { 2 } else { 1 };
            (h, w) = ((h - 3) / s + 1, (w - 3) / s + 1);
        }
        (h, w)
    }

    /// The encoder, parameters named `{name}.convs.{i}`, `{name}.fc`, `{name}.ln`.
    pub fn init(&self, name: &str, rng: &mut Rng) -> PixelEncoder {
        let convs = (0..self.conv_layers)
            .map(|i| {
                let c_in = if i == 0 { 3 } else { self.filters };
                Conv2dConfig::new(c_in, self.filters, 3)
                    .with_stride(if i == 0 { 2 } else { 1 })
                    .init(&join(name, &format!("convs.{i}")), rng)
            })
            .collect();
        let (h, w) = self.conv_output_size();
        PixelEncoder {
            config: self.clone(),
            convs,
            fc: LinearConfig::new(self.filters * h * w, self.latent_dim)
                .init(&join(name, "fc"), rng),
            ln: LayerNormConfig::new(self.latent_dim).init(&join(name, "ln")),
        }
    }
}

/// The encoder (see the module docs).
#[derive(Clone, Debug)]
pub struct PixelEncoder {
    pub config: PixelEncoderConfig,
    pub convs: Vec<Conv2d>,
    pub fc: Linear,
    pub ln: LayerNorm,
}

/// Makes the encoder from its registry config; parameters named `encoder.*`.
pub fn make_pixel(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn Encoder>> {
    let config: PixelEncoderConfig = parse_config(config, "encoder pixel")?;
    Ok(Box::new(config.init("encoder", rng)))
}

impl Encoder for PixelEncoder {
    fn name(&self) -> &str {
        NAME
    }
    fn config(&self) -> ComponentConfig {
        serde_json::to_value(&self.config).expect("a config serialises")
    }
    fn image_size(&self) -> [usize; 2] {
        self.config.image_size
    }
    fn latent_dim(&self) -> usize {
        self.config.latent_dim
    }
    fn view_dim(&self) -> usize {
        self.config.latent_dim
    }
    fn feature_width(&self) -> usize {
        self.fc.d_in()
    }
    fn feature_map_shape(&self) -> Option<[usize; 3]> {
        let (h, w) = self.config.conv_output_size();
        Some([self.config.filters, h, w])
    }
    /// Images [N, 3, H, W] -> flattened convolution features [N, filters * h * w].
    fn extract(&self, g: &Graph, images: &Var) -> Result<Var> {
        let n = images.shape()[0];
        let h = self.convs.iter().fold(images.clone(), |h, conv| {
            conv.forward_act(g, &h, Activation::Relu)
        });
        Ok(h.reshape(&[n, self.fc.d_in()]))
    }
    /// `fc` of each view's features [B, V, F] -> [B, V, D]; the camera matrices are unused.
    fn combine(&self, g: &Graph, features: &Var, _cam_to_world: &Var) -> Result<Var> {
        let sh = features.shape().to_vec();
        let out = self
            .fc
            .forward(g, &features.reshape(&[sh[0] * sh[1], sh[2]]));
        Ok(out.reshape(&[sh[0], sh[1], self.config.latent_dim]))
    }
    /// The mean over views, LayerNorm, then tanh (when `tanh`).
    fn pool(&self, g: &Graph, per_view: &Var) -> Result<Var> {
        let z = self.ln.forward(g, &per_view.mean_axis(1, false));
        Ok(if self.config.tanh { z.tanh() } else { z })
    }
    fn combine_is_affine(&self) -> bool {
        true
    }
    fn extractor_params(&self) -> Vec<Param> {
        self.convs.iter().flat_map(Module::params).collect()
    }
    fn head_params(&self) -> Vec<Param> {
        let mut p = self.fc.params();
        p.extend(self.ln.params());
        p
    }
    fn copy(&self, prefix: &str, share_extractor: bool) -> Box<dyn Encoder> {
        let layer = |suffix: &str| join(prefix, suffix);
        let convs = if share_extractor {
            self.convs.clone()
        } else {
            let rename = |(i, c): (usize, &Conv2d)| c.renamed(&layer(&format!("convs.{i}")));
            self.convs.iter().enumerate().map(rename).collect()
        };
        Box::new(PixelEncoder {
            config: self.config.clone(),
            convs,
            fc: self.fc.renamed(&layer("fc")),
            ln: self.ln.renamed(&layer("ln")),
        })
    }
}

snerl_core::export_plugin! {
    name: "snerl-pixel-encoder",
    version: env!("CARGO_PKG_VERSION"),
    field_heads: [],
    aux_losses: [],
    agents: [],
    encoders: ["pixel" => make_pixel: "single-view encoder of SAC-AE / CURL: 4 conv 3x3 (32, first stride 2) -> fc -> LayerNorm; views averaged after fc, cameras unused"],
}
