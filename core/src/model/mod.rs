//! The SNeRL model: an encoder from the registry (views + poses -> z; by default the
//! built-in [`crate::encoders::ConvEncoder`]), the latent-conditioned field
//! ([`crate::field::NerfField`]), a set of field heads composited with shared weights, an
//! optional fine network (hierarchical sampling), auxiliary losses, and the loss of one
//! pretraining step:
//!
//! `L = sum_heads weight_h L_h (coarse, and fine when present) + sum_aux weight_a L_a`
//!
//! with the paper's weights from the heads: RGB 1, semantic 0.004, feature 0.04. With the RGB
//! head alone this is NeRF-RL (the RGB-only baseline): the same pipeline minus the plugins.

#[cfg(test)]
mod tests;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

pub use crate::encoders::{ConvEncoder, EncoderConfig};

use crate::autograd::{Graph, Param, Var};
use crate::components::{
    AuxInputs, AuxLoss, ComponentConfig, Encoder, Field, FieldHead, RayTargets,
};
use crate::error::Result;
use crate::field::{FieldConfig, NerfField};
use crate::registry::Registry;
use crate::render::{self, CompositeInput};
use crate::rng::Rng;
use crate::tensor::Tensor;
use crate::Device;

/// Everything that defines a model (saved in checkpoints as JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// The encoder, found by name in the registry: `{"name": "multiview-conv", ...its
    /// config}`; without a name, the built-in multi-view encoder's [`EncoderConfig`].
    /// The trainer sets `image_size` from the dataset.
    pub encoder: ComponentConfig,
    pub field: FieldConfig,
    /// Head configs (`{"name": "rgb"}`, `{"name": "semantic", "classes": 5}`,
    /// `{"name": "feature", "dim": 384}`), in compositing order.
    pub heads: Vec<ComponentConfig>,
    /// Auxiliary loss configs (built by the registry; e.g. `{"name": "self-predictive"}`).
    pub aux: Vec<ComponentConfig>,
    /// Stratified samples per ray (64).
    pub samples: usize,
    /// Extra samples per ray from hierarchical sampling with a fine network (reference: 128;
    /// 0: coarse only).
    pub fine_samples: usize,
    /// Stratified jitter of the coarse samples during training.
    pub perturb: bool,
    /// Composite RGB over a white background.
    pub white_background: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            encoder: default_encoder(),
            field: FieldConfig::default(),
            heads: vec![serde_json::json!({"name": "rgb"})],
            aux: vec![],
            samples: 64,
            fine_samples: 0,
            perturb: true,
            white_background: true,
        }
    }
}

/// The default encoder spec: `multiview-conv` at the paper's sizes.
fn default_encoder() -> ComponentConfig {
    EncoderConfig::default().spec()
}

impl ModelConfig {
    /// The encoder spec with `image_size` set (what the trainer does with the dataset's).
    pub fn set_image_size(&mut self, size: [usize; 2]) {
        if !self.encoder.is_object() {
            self.encoder = serde_json::json!({});
        }
        self.encoder["image_size"] = serde_json::json!(size);
    }

    /// The config without plugin components: RGB head only, no auxiliary loss (NeRF-RL).
    pub fn without_plugins(&self) -> ModelConfig {
        ModelConfig {
            heads: self
                .heads
                .iter()
                .filter(|h| h.get("name").and_then(|n| n.as_str()) == Some("rgb"))
                .cloned()
                .collect(),
            aux: vec![],
            ..self.clone()
        }
    }

    /// Names of the heads.
    pub fn head_names(&self) -> Vec<String> {
        self.heads
            .iter()
            .map(|h| {
                h.get("name")
                    .and_then(|n| n.as_str())
                    .unwrap_or("")
                    .to_string()
            })
            .collect()
    }
}

/// A field with its heads (the coarse or the fine network).
pub struct Branch {
    pub field: NerfField,
    pub heads: Vec<Box<dyn FieldHead>>,
    /// `(exposed, inner)`: head parameters whose own names lack the branch prefix (registry
    /// heads name theirs `heads.{name}...` whatever the branch), shown as `{branch}.{name}`
    /// when the model has a fine network so coarse and fine do not clash. The exposed
    /// parameter is the one optimised and saved; [`Branch::sync_values`] copies its value
    /// into the head's own before a forward pass, [`Branch::sync_grads`] moves the gradient back.
    pub aliases: Vec<(Param, Param)>,
}

impl Branch {
    /// A branch, aliasing head parameters outside `prefix.` to `prefix.{name}` when `alias`.
    pub fn new(
        field: NerfField,
        heads: Vec<Box<dyn FieldHead>>,
        prefix: &str,
        alias: bool,
    ) -> Self {
        let mut aliases = Vec::new();
        if alias {
            for h in &heads {
                for q in h.params() {
                    if !q.name().starts_with(&format!("{prefix}.")) {
                        let exposed = Param::new(format!("{prefix}.{}", q.name()), q.value());
                        aliases.push((exposed, q));
                    }
                }
            }
        }
        Branch {
            field,
            heads,
            aliases,
        }
    }

    pub fn params(&self) -> Vec<Param> {
        let mut p = self.field.params();
        for h in &self.heads {
            for q in h.params() {
                p.push(
                    self.aliases
                        .iter()
                        .find(|(_, inner)| inner.name() == q.name())
                        .map_or(q, |(e, _)| e.clone()),
                );
            }
        }
        p
    }

    /// Copies each exposed parameter's value into the head's own (before a forward pass).
    pub fn sync_values(&self) {
        for (e, inner) in &self.aliases {
            inner.set_value(e.value());
        }
    }

    /// Moves the heads' own gradients onto the exposed parameters (after backward).
    pub fn sync_grads(&self) {
        for (e, inner) in &self.aliases {
            if let Some(g) = inner.grad() {
                e.accumulate_grad(&g);
            }
            inner.zero_grad();
        }
    }
}

/// Composited outputs of one branch along a set of rays.
pub struct BranchOutput {
    /// `[R, C]` per head name.
    pub maps: BTreeMap<String, Var>,
    /// Compositing weights `[R, S]` and the depths `[R, S]` they belong to.
    pub weights: Tensor,
    pub depths: Tensor,
    /// Accumulated opacity `[R]`.
    pub acc: Tensor,
}

/// Rays to render: origins and directions `[R, 3]` (row-major), bounds.
pub struct RaySet<'a> {
    pub origins: &'a [f32],
    pub directions: &'a [f32],
    pub near: f32,
    pub far: f32,
}

impl RaySet<'_> {
    /// The origins and directions `[R, 3]` on `device`.
    pub fn on(&self, device: &Device) -> (Tensor, Tensor) {
        let tensor = |v: &[f32]| Tensor::from_vec(v.to_vec(), &[self.len(), 3]).to_device(device);
        (tensor(self.origins), tensor(self.directions))
    }

    /// The `depths` `[R, S]` along these rays placed on `device` (the depths uploaded when
    /// they live elsewhere).
    pub fn place(&self, depths: &Tensor, device: &Device) -> render::Samples {
        let (origins, directions) = self.on(device);
        render::place_samples(&origins, &directions, &depths.to_device(device))
    }

    pub fn len(&self) -> usize {
        self.origins.len() / 3
    }
    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
}

/// Losses of one step: the total and each weighted part by name.
pub struct StepLoss {
    pub total: Var,
    /// Unweighted parts (`rgb`, `semantic`, `feature`, `rgb_coarse`, ..., aux names).
    pub parts: BTreeMap<String, f32>,
}

/// The model.
pub struct SnerlModel {
    pub config: ModelConfig,
    pub encoder: Box<dyn Encoder>,
    pub coarse: Branch,
    pub fine: Option<Branch>,
    pub aux: Vec<Box<dyn AuxLoss>>,
}

impl SnerlModel {
    /// Builds the model with the built-in components ([`Registry::with_builtins`]).
    pub fn new(config: &ModelConfig, rng: &mut Rng) -> Result<Self> {
        Self::with_registry(config, &Registry::with_builtins(), rng)
    }

    /// Builds the model; the encoder, every head and auxiliary loss are found by name in `registry`
    /// (a name it does not hold is an error listing what it holds). Heads get the trunk width,
    /// aux losses the per-view encoding width, as `input_dim` unless their config sets it.
    /// Parameter creation order (hence values for a seed) is: encoder, coarse field, coarse
    /// heads, fine field, fine heads, aux.
    pub fn with_registry(config: &ModelConfig, registry: &Registry, rng: &mut Rng) -> Result<Self> {
        let encoder = registry.encoder_from_spec(&config.encoder, rng)?;
        if config.field.latent_dim != encoder.latent_dim() {
            return Err(crate::Error::invalid(
                "<model config>",
                "field.latent_dim",
                format!(
                    "{}, expected the encoder's latent width {}",
                    config.field.latent_dim,
                    encoder.latent_dim()
                ),
            ));
        }
        let branch = |name: &str, rng: &mut Rng| -> Result<Branch> {
            let field = config.field.init(name, rng);
            let heads = config
                .heads
                .iter()
                .map(|h| {
                    registry.field_head(
                        component_name(h, "heads")?,
                        &with_input_dim(h, config.field.width),
                        rng,
                    )
                })
                .collect::<Result<_>>()?;
            Ok(Branch::new(field, heads, name, config.fine_samples > 0))
        };
        let coarse = branch("coarse", rng)?;
        let fine = if config.fine_samples > 0 {
            Some(branch("fine", rng)?)
        } else {
            None
        };
        let aux = config
            .aux
            .iter()
            .map(|a| {
                registry.aux_loss(
                    component_name(a, "aux")?,
                    &with_input_dim(a, encoder.view_dim()),
                    rng,
                )
            })
            .collect::<Result<_>>()?;
        Ok(SnerlModel {
            config: config.clone(),
            encoder,
            coarse,
            fine,
            aux,
        })
    }

    /// After a backward pass: moves aliased head parameters' gradients onto the exposed
    /// parameters (see [`Branch::aliases`]); a no-op without aliases.
    pub fn sync_grads(&self) {
        self.coarse.sync_grads();
        if let Some(f) = &self.fine {
            f.sync_grads();
        }
    }

    /// Moves every parameter to `device` (the heads' own copies follow at the next render).
    pub fn to_device(&self, device: &Device) {
        crate::autograd::move_params(&self.params(), device);
    }

    /// The device the parameters live on ([`SnerlModel::to_device`] moves them together).
    pub fn device(&self) -> Device {
        crate::autograd::params_device(&self.params())
    }

    /// The target keys of heads that read their targets on the host
    /// ([`FieldHead::target_on_host`]).
    pub fn targets_on_host(&self) -> std::collections::BTreeSet<String> {
        let fine = self.fine.iter().flat_map(|f| &f.heads);
        self.coarse
            .heads
            .iter()
            .chain(fine)
            .filter(|h| h.target_on_host())
            .map(|h| h.target_key().to_string())
            .collect()
    }

    /// Every trainable parameter, in a fixed order.
    pub fn params(&self) -> Vec<Param> {
        let mut p = self.encoder.params();
        p.extend(self.coarse.params());
        if let Some(f) = &self.fine {
            p.extend(f.params());
        }
        self.aux.iter().for_each(|a| p.extend(a.params()));
        p
    }

    /// Renders rays with one branch at their `samples` (on z's device: [`RaySet::place`]).
    pub fn render_branch(
        &self,
        g: &Graph,
        branch: &Branch,
        z: &Var,
        samples: &render::Samples,
    ) -> Result<BranchOutput> {
        branch.sync_values();
        let (r, s) = (samples.depths.shape()[0], samples.depths.shape()[1]);
        let (points, dirs) = (&samples.points, &samples.directions);
        let out = branch.field.forward(g, points, z);
        let density = out.density.reshape(&[r, s]);
        let background = |h: &dyn FieldHead| {
            (self.config.white_background && h.target_key() == "rgb").then_some(1.0)
        };
        // A head that is linear after a hidden activation, on detached weights, composites
        // that activation and applies the rest per ray (exact, see FieldHead::linear_tail);
        // heads linear in the trunk feature itself share one composite of it.
        let tail = |h: &dyn FieldHead| {
            h.linear_tail()
                .filter(|_| h.detach_weights() && background(h).is_none())
        };
        let shares_feature = |h: &dyn FieldHead| tail(h).is_some() && h.tail_is_input();
        // What is composited: (values [R, S, C], detach weights, background); `slot[i]` is
        // head i's entry.
        let mut composited: Vec<(Var, bool, Option<f32>)> = Vec::new();
        let mut slot = Vec::with_capacity(branch.heads.len());
        let mut feature_slot = None;
        for h in &branch.heads {
            let h = h.as_ref();
            if shares_feature(h) {
                let k = *feature_slot.get_or_insert_with(|| {
                    let width = out.feature.shape()[1];
                    composited.push((out.feature.reshape(&[r, s, width]), true, None));
                    composited.len() - 1
                });
                slot.push(k);
                continue;
            }
            let d = h.view_dependent().then_some(dirs);
            let v = match tail(h) {
                Some(hidden) => h
                    .forward_hidden(g, &out.feature, d)?
                    .reshape(&[r, s, hidden]),
                None => h
                    .forward(g, &out.feature, d)?
                    .reshape(&[r, s, h.output_dim()]),
            };
            slot.push(composited.len());
            composited.push((v, h.detach_weights(), background(h)));
        }
        let inputs: Vec<CompositeInput<'_>> = composited
            .iter()
            .map(|(values, detach_weights, background)| CompositeInput {
                values,
                detach_weights: *detach_weights,
                background: *background,
            })
            .collect();
        let c = render::composite(&density, &samples.intervals, &inputs);
        let acc = c.acc.reshape(&[r, 1]);
        let maps = branch
            .heads
            .iter()
            .zip(&slot)
            .map(|(h, &k)| {
                let m = &c.maps[k];
                let map = if tail(h.as_ref()).is_some() {
                    h.project(g, m, &acc)?
                } else {
                    m.clone()
                };
                Ok((h.name().to_string(), map))
            })
            .collect::<Result<_>>()?;
        Ok(BranchOutput {
            maps,
            weights: c.weights,
            depths: samples.depths.clone(),
            acc: c.acc,
        })
    }

    /// Renders rays: the coarse branch at stratified depths (jittered from `rng` when given and
    /// `perturb` is on) and, with a fine network, the fine branch at the coarse depths merged
    /// with `fine_samples` drawn from the coarse weights. Returns (coarse, fine).
    pub fn render(
        &self,
        g: &Graph,
        z: &Var,
        rays: &RaySet<'_>,
        mut rng: Option<&mut Rng>,
    ) -> Result<(BranchOutput, Option<BranchOutput>)> {
        let jitter = if self.config.perturb {
            rng.as_deref_mut()
        } else {
            None
        };
        let depths =
            render::stratified_depths(rays.len(), self.config.samples, rays.near, rays.far, jitter);
        // Sample placement runs where z is; only the stratified depths and the uniform draws
        // of hierarchical sampling come from the host (from the seeded stream).
        let device = z.value().device();
        let (origins, directions) = rays.on(&device);
        let coarse_samples =
            render::place_samples(&origins, &directions, &depths.to_device(&device));
        let coarse = self.render_branch(g, &self.coarse, z, &coarse_samples)?;
        let fine = self.fine.as_ref().map(|fine| {
            let jitter = if self.config.perturb { rng } else { None };
            let all = render::hierarchical_depths(
                &coarse_samples.depths,
                &coarse.weights,
                self.config.fine_samples,
                jitter,
            );
            let fine_samples = render::place_samples(&origins, &directions, &all);
            self.render_branch(g, fine, z, &fine_samples)
        });
        Ok((coarse, fine.transpose()?))
    }

    /// z `[D]` of one scene from its views: images `[1, V, 3, H, W]`, poses `[1, V, 4, 4]`;
    /// also returns the per-view encodings `[1, V, M]`.
    pub fn encode(&self, g: &Graph, images: &Var, poses: &Var) -> Result<(Var, Var)> {
        let per_view = self.encoder.encode_views(g, images, poses)?;
        let z = self.encoder.pool(g, &per_view)?;
        Ok((z, per_view))
    }

    /// The loss of one step on one scene: its input views -> z, the rays, every head's loss
    /// (coarse and fine) against `targets`, and the auxiliary losses.
    pub fn loss(
        &self,
        g: &Graph,
        images: &Tensor,
        poses: &Tensor,
        rays: &RaySet<'_>,
        targets: &RayTargets,
        rng: Option<&mut Rng>,
    ) -> Result<StepLoss> {
        let (zb, per_view) =
            self.encode(g, &g.constant(images.clone()), &g.constant(poses.clone()))?;
        let z = zb.reshape(&[self.encoder.latent_dim()]);
        // Forked, not drawn: the streams of rendering stay as they are with or without aux.
        let aux_seed = rng.as_deref().map_or(0, |r| r.fork(AUX_STREAM).next_u64());
        let mut parts = BTreeMap::new();
        let mut total: Option<Var> = None;
        let mut add = |name: String, l: Var, weight: f32, total: &mut Option<Var>| {
            parts.insert(name, l.item());
            let wl = l.mul_scalar(weight);
            *total = Some(match total.take() {
                None => wl,
                Some(t) => t.add(&wl),
            });
        };
        // A model without heads (an image autoencoder: CNN-AE) renders nothing.
        let rendered = if self.coarse.heads.is_empty() {
            None
        } else {
            Some(self.render(g, &z, rays, rng)?)
        };
        let branches: Vec<(&Branch, &BranchOutput, &str)> = match &rendered {
            None => vec![],
            Some((coarse, Some(f))) => vec![
                (self.fine.as_ref().unwrap(), f, ""),
                (&self.coarse, coarse, "_coarse"),
            ],
            Some((coarse, None)) => vec![(&self.coarse, coarse, "")],
        };
        for (branch, out, suffix) in branches {
            for h in &branch.heads {
                let target = targets.get(h.target_key()).ok_or_else(|| {
                    crate::Error::Unsupported(format!(
                        "head {}: no target {:?} in the batch (does the dataset have it?)",
                        h.name(),
                        h.target_key()
                    ))
                })?;
                let l = h.loss(g, &out.maps[h.name()], target)?;
                add(format!("{}{suffix}", h.name()), l, h.weight(), &mut total);
            }
        }
        for a in &self.aux {
            let l = a.loss(
                g,
                &AuxInputs {
                    per_view: &per_view,
                    z: &zb,
                    poses,
                    images,
                    seed: aux_seed,
                },
            )?;
            add(a.name().to_string(), l, a.weight(), &mut total);
        }
        let total = total.ok_or_else(|| {
            crate::Error::invalid(
                "<model config>",
                "heads",
                "no heads and no auxiliary losses: nothing to train",
            )
        })?;
        parts.insert("total".into(), total.item());
        Ok(StepLoss { total, parts })
    }
}

/// The stream the auxiliary losses' per-step seed is forked from.
const AUX_STREAM: u64 = 0xA0C5;

/// The `name` of a component config in the model config's list `list`.
fn component_name<'a>(config: &'a ComponentConfig, list: &str) -> Result<&'a str> {
    config.get("name").and_then(|n| n.as_str()).ok_or_else(|| {
        crate::Error::invalid(
            "<model config>",
            list,
            format!("expected every entry to have a \"name\" string, found {config}"),
        )
    })
}

/// The component's config as its factory takes it: without `name`, with `input_dim`.
fn with_input_dim(config: &ComponentConfig, dim: usize) -> ComponentConfig {
    let mut c = config.clone();
    if let Some(obj) = c.as_object_mut() {
        obj.entry("input_dim").or_insert(dim.into());
        obj.remove("name");
    }
    c
}
