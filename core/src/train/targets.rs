//! What heads train against: per-ray targets by key, each from a [`TargetSource`].
//!
//! A head names its target by [`FieldHead::target_key`](crate::components::FieldHead); the
//! trainer asks the source of that key for the rays of each batch. Built in: `rgb` (the
//! pixel colours), `semantic` (class ids) and `features` (the teacher's grid, read
//! bilinearly). A head that trains on something else (depth, normals, a second teacher)
//! brings its own source: [`super::Trainer::add_target_source`].

use std::collections::BTreeSet;

use crate::components::RayTargets;
use crate::data::{f16_to_f32, RayBatch, SceneSource};
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Per-ray targets of one key.
pub trait TargetSource {
    /// The key heads name (`rgb`, `semantic`, `features`, ...).
    fn key(&self) -> &str;
    /// Why `ds` cannot give this target (no labels, no teacher features), if it cannot.
    fn unavailable(&self, _ds: &dyn SceneSource) -> Option<String> {
        None
    }
    /// The targets of the batch's rays: [R, C] (or [R]), in the rays' order.
    fn targets(&self, ds: &dyn SceneSource, batch: &RayBatch) -> Result<Tensor>;
}

/// `rgb` [R, 3]: the target pixels' colours in [0, 1].
pub struct RgbTarget;

impl TargetSource for RgbTarget {
    fn key(&self) -> &str {
        "rgb"
    }
    fn targets(&self, _ds: &dyn SceneSource, batch: &RayBatch) -> Result<Tensor> {
        Ok(Tensor::from_vec(batch.rgb.clone(), &[batch.len(), 3]))
    }
}

/// `semantic` [R]: the target pixels' class ids (as f32).
pub struct SemanticTarget;

impl TargetSource for SemanticTarget {
    fn key(&self) -> &str {
        "semantic"
    }
    fn unavailable(&self, ds: &dyn SceneSource) -> Option<String> {
        (!ds.has_semantic()).then(|| {
            "the scenes have no semantic labels (a dataset's meta.json has_semantic is false)"
                .into()
        })
    }
    fn targets(&self, _ds: &dyn SceneSource, batch: &RayBatch) -> Result<Tensor> {
        let sem = batch.semantic.as_ref().ok_or_else(|| {
            Error::Unsupported("semantic targets: the batch has no labels".into())
        })?;
        Ok(Tensor::from_vec(
            sem.iter().map(|&c| c as f32).collect(),
            &[batch.len()],
        ))
    }
}

/// `features` [R, C]: the teacher's features at each ray's pixel, read bilinearly from the
/// stored grid ([`bilinear_feature`]).
pub struct FeatureTarget;

impl TargetSource for FeatureTarget {
    fn key(&self) -> &str {
        "features"
    }
    fn unavailable(&self, ds: &dyn SceneSource) -> Option<String> {
        ds.features_shape()
            .is_none()
            .then(|| "the dataset has no teacher features (run `snerl teacher run DATASET`)".into())
    }
    fn targets(&self, ds: &dyn SceneSource, batch: &RayBatch) -> Result<Tensor> {
        let (gh, gw, c) = ds.features_shape().ok_or_else(|| {
            Error::Unsupported("features targets: the dataset has no teacher features".into())
        })?;
        let view = ds.view(batch.scene, batch.target_view)?;
        let bits = view
            .features
            .ok_or_else(|| Error::Unsupported("features targets: none stored".into()))?;
        let feats: Vec<f32> = bits.iter().map(|&b| f16_to_f32(b)).collect();
        let (h, w) = ds.image_size();
        let mut out = Vec::with_capacity(batch.len() * c);
        for &p in &batch.pixel_index {
            let (v, u) = (p as usize / w, p as usize % w);
            bilinear_feature(&feats, (gh, gw, c), (h, w), (u, v), &mut out);
        }
        Ok(Tensor::from_vec(out, &[batch.len(), c]))
    }
}

/// The sources a trainer draws targets from, one per key.
pub struct TargetSources(Vec<Box<dyn TargetSource>>);

impl TargetSources {
    /// `rgb`, `semantic` and `features`.
    pub fn builtin() -> Self {
        TargetSources(vec![
            Box::new(RgbTarget),
            Box::new(SemanticTarget),
            Box::new(FeatureTarget),
        ])
    }

    /// Adds `source`; a key already served is an error.
    pub fn add(&mut self, source: Box<dyn TargetSource>) -> Result<()> {
        if self.get(source.key()).is_some() {
            return Err(Error::Unsupported(format!(
                "a target source for {:?} is already registered",
                source.key()
            )));
        }
        self.0.push(source);
        Ok(())
    }

    fn get(&self, key: &str) -> Option<&dyn TargetSource> {
        self.0.iter().find(|s| s.key() == key).map(|s| s.as_ref())
    }

    /// The keys served, in registration order.
    pub fn keys(&self) -> Vec<&str> {
        self.0.iter().map(|s| s.key()).collect()
    }

    /// Checks that `ds` can feed every `(head, key)` whose key has a source (a key without
    /// one may get it later, [`TargetSources::add`]; a step then names it).
    pub fn check_data(&self, ds: &dyn SceneSource, wanted: &[(String, String)]) -> Result<()> {
        for (head, key) in wanted {
            let Some(source) = self.get(key) else {
                continue;
            };
            if let Some(why) = source.unavailable(ds) {
                return Err(Error::invalid(
                    ds.name(),
                    key.as_str(),
                    format!("head {head} trains on {key:?}, but {why}"),
                ));
            }
        }
        Ok(())
    }

    /// The targets of `keys` for the rays of `batch`.
    pub fn targets(
        &self,
        ds: &dyn SceneSource,
        batch: &RayBatch,
        keys: &BTreeSet<String>,
    ) -> Result<RayTargets> {
        keys.iter()
            .map(|k| {
                let source = self.get(k).ok_or_else(|| {
                    Error::Unsupported(format!(
                        "a head trains on target {k:?}, which no target source provides (sources: {}); add one with Trainer::add_target_source",
                        self.keys().join(", ")
                    ))
                })?;
                Ok((k.clone(), source.targets(ds, batch)?))
            })
            .collect()
    }
}

/// Appends the teacher feature of pixel `(u, v)` of an `h x w` image, read bilinearly from the
/// `[gh, gw, c]` grid `feats` as the reference does (the grid resized to the image size,
/// `F.interpolate(mode="bilinear", align_corners=False)`): grid coordinate
/// `gx = (u + 0.5) * gw / w - 0.5` clamped to `[0, gw - 1]`, the same for `gy`.
pub fn bilinear_feature(
    feats: &[f32],
    (gh, gw, c): (usize, usize, usize),
    (h, w): (usize, usize),
    (u, v): (usize, usize),
    out: &mut Vec<f32>,
) {
    let coord = |p: usize, g: usize, n: usize| -> (usize, usize, f32) {
        let x = ((p as f64 + 0.5) * g as f64 / n as f64 - 0.5).clamp(0.0, (g - 1) as f64);
        let i0 = (x.floor() as usize).min(g - 1);
        let i1 = (i0 + 1).min(g - 1);
        (i0, i1, (x - i0 as f64) as f32)
    };
    let (x0, x1, fx) = coord(u, gw, w);
    let (y0, y1, fy) = coord(v, gh, h);
    let at = |y: usize, x: usize| &feats[(y * gw + x) * c..(y * gw + x + 1) * c];
    let (a, b, cc, d) = (at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1));
    for k in 0..c {
        let top = a[k] * (1.0 - fx) + b[k] * fx;
        let bot = cc[k] * (1.0 - fx) + d[k] * fx;
        out.push(top * (1.0 - fy) + bot * fy);
    }
}
