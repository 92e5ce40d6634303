//! The SNeRL multi-view encoder (paper appendix B.1, the reference's `PixelEncoder`):
//! per view, 4 convolutions of 32 filters 3x3 (the first with stride 2, no padding), ReLU;
//! flatten; a linear layer to `feature_dim`; concatenate the flattened 4x4 camera matrix; a
//! linear layer to the mid-level encoding (`mid_dim`); mean over views; a linear layer to `z`;
//! LayerNorm (no tanh in pretraining: the reference's `output_logits=True`; its SAC actor
//! applies tanh itself). Views share every weight.
//!
//! Registered as the built-in encoder [`NAME`] (`multiview-conv`); its config is an
//! [`EncoderConfig`].

use serde::{Deserialize, Serialize};

use crate::autograd::{Graph, Param, Var};
use crate::components::{ComponentConfig, Encoder};
use crate::error::Result;
use crate::nn::{
    join, Conv2d, Conv2dConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig, Module,
};
use crate::rng::Rng;
use crate::tensor::Activation;

/// The registry name of the multi-view convolutional encoder.
pub const NAME: &str = "multiview-conv";

/// Makes the encoder from its registry config (an [`EncoderConfig`]; unknown keys are
/// errors); parameters named `encoder.*`.
pub fn make_conv_encoder(config: &ComponentConfig, rng: &mut Rng) -> Result<Box<dyn Encoder>> {
    let config: EncoderConfig = crate::components::parse_config(config, "encoder multiview-conv")?;
    Ok(Box::new(config.init("encoder", rng)))
}

/// Sizes of a [`ConvEncoder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderConfig {
    /// Input image height and width.
    pub image_size: [usize; 2],
    /// Convolution layers (4).
    pub conv_layers: usize,
    /// Filters per convolution (32).
    pub filters: usize,
    /// Width after the flattened convolution features (63 in the reference).
    pub feature_dim: usize,
    /// Width of the per-view (mid-level) encoding, before pooling (63).
    pub mid_dim: usize,
    /// Width of `z` (63).
    pub latent_dim: usize,
    /// Apply tanh after the LayerNorm (reference pretraining: no, `output_logits=True`).
    pub tanh: bool,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        EncoderConfig {
            image_size: [128, 128],
            conv_layers: 4,
            filters: 32,
            feature_dim: 63,
            mid_dim: 63,
            latent_dim: 63,
            tanh: false,
        }
    }
}

impl EncoderConfig {
    /// This config as a model config's encoder spec (`{"name": "multiview-conv", ...}`).
    pub fn spec(&self) -> ComponentConfig {
        let mut spec = serde_json::to_value(self).expect("an encoder config serialises");
        spec["name"] = NAME.into();
        spec
    }

    /// Spatial size after the convolutions.
    pub fn conv_output_size(&self) -> (usize, usize) {
        let [mut h, mut w] = self.image_size;
        for i in 0..self.conv_layers {
            let s = if i == 0 { 2 } else { 1 };
            h = (h - 3) / s + 1;
            w = (w - 3) / s + 1;
        }
        (h, w)
    }

    /// Width of the flattened convolution features of one view, `filters * h * w` (`fc`'s
    /// input).
    pub fn conv_feature_width(&self) -> usize {
        let (h, w) = self.conv_output_size();
        self.filters * h * w
    }

    pub fn init(&self, name: &str, rng: &mut Rng) -> ConvEncoder {
        let convs = (0..self.conv_layers)
            .map(|i| {
                let c_in = if i == 0 { 3 } else { self.filters };
                Conv2dConfig::new(c_in, self.filters, 3)
                    .with_stride(if i == 0 { 2 } else { 1 })
                    .init(&join(name, &format!("convs.{i}")), rng)
            })
            .collect();
        ConvEncoder {
            config: self.clone(),
            convs,
            fc: LinearConfig::new(self.conv_feature_width(), self.feature_dim)
                .init(&join(name, "fc"), rng),
            mlp1: LinearConfig::new(self.feature_dim + 16, self.mid_dim)
                .init(&join(name, "mlp1"), rng),
            mlp2: LinearConfig::new(self.mid_dim, self.latent_dim).init(&join(name, "mlp2"), rng),
            ln: LayerNormConfig::new(self.latent_dim).init(&join(name, "ln")),
        }
    }
}

/// The encoder; parameter names follow the reference (`convs.{i}`, `fc`, `mlp1`, `mlp2`, `ln`).
#[derive(Clone, Debug)]
pub struct ConvEncoder {
    pub config: EncoderConfig,
    pub convs: Vec<Conv2d>,
    pub fc: Linear,
    pub mlp1: Linear,
    pub mlp2: Linear,
    pub ln: LayerNorm,
}

impl ConvEncoder {
    /// The convolutions (ReLU after each) on images [N, 3, H, W] in [0, 1], flattened:
    /// [N, filters * h * w]. Their weights enter `g` as parameters.
    pub fn conv_features(&self, g: &Graph, images: &Var) -> Var {
        let n = images.shape()[0];
        let h = self.convs.iter().fold(images.clone(), |h, conv| {
            conv.forward_act(g, &h, Activation::Relu)
        });
        let width = h.value().numel() / n.max(1);
        h.reshape(&[n, width])
    }

    /// Flattened convolution features [B * V, F] of `b` scenes of `v` views and their
    /// `cam_to_world` [B * V, 16] -> per-view encodings [B, V, M] (`fc`, then `mlp1` over
    /// `[fc, pose]`).
    pub fn encode_conv_features(
        &self,
        g: &Graph,
        conv: &Var,
        pose: &Var,
        b: usize,
        v: usize,
    ) -> Var {
        let f = self.fc.forward(g, conv);
        // mlp1 over [f, pose] through split weight blocks (no concatenation).
        let w = g.param(&self.mlp1.weight);
        let bias = self.mlp1.bias.as_ref().map(|p| g.param(p));
        let fd = self.config.feature_dim;
        let (w_f, w_p) = (w.slice(1, 0, fd), w.slice(1, fd, fd + 16));
        let mid = Var::linear(
            &[&f, pose],
            &[&w_f, &w_p],
            bias.as_ref(),
            Activation::Identity,
        );
        mid.reshape(&[b, v, self.config.mid_dim])
    }

    /// Per-view encodings [B, V, M] -> the LayerNorm output [B, D] (mean over views, `mlp2`,
    /// `ln`), before any tanh.
    pub fn pool_layer_norm(&self, g: &Graph, per_view: &Var) -> Var {
        let pooled = per_view.mean_axis(1, false);
        self.ln.forward(g, &self.mlp2.forward(g, &pooled))
    }

    /// The LayerNorm output [N, D] from the view means of the flattened convolution features
    /// [N, F] and of the `cam_to_world` [N, 16] of N scenes: every layer between the
    /// convolutions and the mean over views (`fc`, `mlp1`) is affine, so
    /// `mean_v mlp1([fc(c_v), p_v]) = mlp1([fc(mean_v c_v), mean_v p_v])`, and `fc` (the
    /// widest layer) runs once per scene instead of once per view. The same function as
    /// [`ConvEncoder::pool_layer_norm`] after [`ConvEncoder::encode_conv_features`], up to
    /// rounding (test below).
    pub fn layer_norm_from_view_means(&self, g: &Graph, conv_mean: &Var, pose_mean: &Var) -> Var {
        let n = conv_mean.shape()[0];
        let pooled = self.encode_conv_features(g, conv_mean, pose_mean, n, 1);
        self.pool_layer_norm(g, &pooled)
    }

    /// Parameters of the convolutions (frozen in SAC's `reference` encoder mode).
    pub fn conv_params(&self) -> Vec<Param> {
        self.convs.iter().flat_map(Module::params).collect()
    }

    /// Parameters after the convolutions: `fc`, `mlp1`, `mlp2`, `ln` (what the reference code
    /// trains with the critic).
    pub fn head_params(&self) -> Vec<Param> {
        let mut p = self.fc.params();
        p.extend(self.mlp1.params());
        p.extend(self.mlp2.params());
        p.extend(self.ln.params());
        p
    }

    /// A copy with fresh parameters (same values) named `{name}.{...}` instead of the
    /// original's prefix; `share_convs` keeps the convolution parameters themselves (tied
    /// weights: the SAC actor's encoder shares the critic's convolutions).
    pub fn renamed(&self, name: &str, share_convs: bool) -> ConvEncoder {
        let layer = |suffix: &str| join(name, suffix);
        let convs = if share_convs {
            self.convs.clone()
        } else {
            let rename = |(i, c): (usize, &Conv2d)| c.renamed(&layer(&format!("convs.{i}")));
            self.convs.iter().enumerate().map(rename).collect()
        };
        ConvEncoder {
            config: self.config.clone(),
            convs,
            fc: self.fc.renamed(&layer("fc")),
            mlp1: self.mlp1.renamed(&layer("mlp1")),
            mlp2: self.mlp2.renamed(&layer("mlp2")),
            ln: self.ln.renamed(&layer("ln")),
        }
    }
}

impl Encoder for ConvEncoder {
    fn name(&self) -> &str {
        NAME
    }

    fn config(&self) -> ComponentConfig {
        serde_json::to_value(&self.config).expect("an encoder config serialises")
    }

    fn image_size(&self) -> [usize; 2] {
        self.config.image_size
    }

    fn latent_dim(&self) -> usize {
        self.config.latent_dim
    }

    fn view_dim(&self) -> usize {
        self.config.mid_dim
    }

    fn feature_width(&self) -> usize {
        self.config.conv_feature_width()
    }

    fn feature_map_shape(&self) -> Option<[usize; 3]> {
        let (h, w) = self.config.conv_output_size();
        Some([self.config.filters, h, w])
    }

    fn extract(&self, g: &Graph, images: &Var) -> Result<Var> {
        Ok(self.conv_features(g, images))
    }

    fn combine(&self, g: &Graph, features: &Var, cam_to_world: &Var) -> Result<Var> {
        let sh = features.shape().to_vec();
        let (b, v) = (sh[0], sh[1]);
        let conv = features.reshape(&[b * v, sh[2]]);
        Ok(self.encode_conv_features(g, &conv, &cam_to_world.reshape(&[b * v, 16]), b, v))
    }

    fn pool(&self, g: &Graph, per_view: &Var) -> Result<Var> {
        let z = self.pool_layer_norm(g, per_view);
        Ok(if self.config.tanh { z.tanh() } else { z })
    }

    /// `fc` and `mlp1` are linear layers, so the mean over views commutes with them.
    fn combine_is_affine(&self) -> bool {
        true
    }

    fn extractor_params(&self) -> Vec<Param> {
        self.conv_params()
    }

    fn head_params(&self) -> Vec<Param> {
        ConvEncoder::head_params(self)
    }

    fn copy(&self, prefix: &str, share_extractor: bool) -> Box<dyn Encoder> {
        Box::new(self.renamed(prefix, share_extractor))
    }
}
