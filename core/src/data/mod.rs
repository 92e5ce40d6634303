//! Reading snerl datasets (format v1, see docs/datasets.md): memory-mapped shards,
//! validation, and the ray sampler used in pretraining.
//!
//! - [`Dataset::open`] reads `meta.json` ([`Meta`]), maps every listed shard ([`Shard`]),
//!   checks tensor presence, dtypes and shapes and every small tensor (poses, intrinsics,
//!   indices); the first use of a shard's scenes checks its checksum and class ids. Accessors
//!   give zero-copy views per scene/view.
//! - [`Dataset::validate`] (and [`check_dir`], for a directory that may not even open) runs
//!   every check and returns a [`Report`] of every [`Problem`], each naming file, tensor and
//!   (scene, view). It is the one validator: Python's `snerl dataset check` calls it.
//! - [`camera`]: the camera convention ([`Camera`], [`camera_ray`], [`project`]);
//! - [`rays`]: the pretraining [`RaySampler`] producing [`RayBatch`]es, drawing from the
//!   engine's [`crate::Rng`] (through the [`RandomSource`] trait).
//! - [`source`]: [`SceneSource`], what pretraining reads scenes from: a [`Dataset`], or a
//!   source a front end brings (frames decoded by another library's loader).
//! - [`synth`]: small valid synthetic datasets (tests, examples).

pub mod camera;
pub mod dataset;
pub mod meta;
pub mod pixels;
pub mod rays;
pub mod shard;
pub mod source;
pub mod synth;
pub mod validate;

pub use camera::{camera_ray, project, Camera, Ray, Rays};
pub use dataset::{check_dir, Dataset, Mat3, Mat4, Scene, SceneLocation};
pub use meta::{Cameras, FeaturesMeta, Meta, Pca, ShardEntry, FORMAT, FORMAT_VERSION};
pub use rays::{
    crop_window, sample_pixels, RandomSource, RayBatch, RaySampler, SamplerConfig, SplitMix64,
    TargetView,
};
pub use shard::{f16_to_f32, f32_to_f16, Dtype, Shard, TensorInfo};
pub use source::{SceneSource, SourceView};
pub use validate::{Contents, Problem, Report};
