//! Small synthetic datasets in format v1, for tests, examples and smoke runs.
//!
//! [`SynthDataset::new`] builds a valid dataset in memory (meta as JSON, shards as named raw
//! tensors); a test may break one thing (drop a tensor, change a dtype, poke a NaN, edit a
//! meta field) before [`SynthDataset::write`] puts it on disk. `write` fills in each listed
//! shard's sha256 from the bytes it writes.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::View;
use serde_json::{json, Value};

use super::dataset::{Mat3, Mat4};
use super::shard::{f32_to_f16, Dtype};
use super::validate::sha256_hex;
use crate::{Error, Result};

/// Sizes of a synthetic dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSpec {
    pub episodes: usize,
    pub scenes_per_episode: usize,
    pub views: usize,
    pub height: usize,
    pub width: usize,
    /// Number of semantic classes; 0 = no `semantic` tensor (`has_semantic: false`).
    pub classes: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// `(Gh, Gw, C)` of teacher features, or none.
    pub features: Option<(usize, usize, usize)>,
}

impl Default for SynthSpec {
    fn default() -> Self {
        SynthSpec {
            episodes: 2,
            scenes_per_episode: 3,
            views: 3,
            height: 8,
            width: 10,
            classes: 4,
            state_dim: 5,
            action_dim: 4,
            features: None,
        }
    }
}

/// A tensor to be written: dtype, shape and little-endian bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

impl RawTensor {
    pub fn u8(shape: Vec<usize>, data: Vec<u8>) -> Self {
        RawTensor {
            dtype: Dtype::U8,
            shape,
            data,
        }
    }

    pub fn f32(shape: Vec<usize>, data: &[f32]) -> Self {
        RawTensor {
            dtype: Dtype::F32,
            shape,
            data: data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    pub fn i32(shape: Vec<usize>, data: &[i32]) -> Self {
        RawTensor {
            dtype: Dtype::I32,
            shape,
            data: data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// From f16 bits.
    pub fn f16(shape: Vec<usize>, data: &[u16]) -> Self {
        RawTensor {
            dtype: Dtype::F16,
            shape,
            data: data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// Sets f32 element `index` (flat, C order).
    pub fn set_f32(&mut self, index: usize, value: f32) {
        assert_eq!(self.dtype, Dtype::F32);
        self.data[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes());
    }

    /// Sets i32 element `index`.
    pub fn set_i32(&mut self, index: usize, value: i32) {
        assert_eq!(self.dtype, Dtype::I32);
        self.data[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes());
    }

    /// Reinterprets as f32 values (for dtype-changing tests: keeps the shape).
    pub fn to_f32_values(&self) -> Vec<f32> {
        match self.dtype {
            Dtype::U8 => self.data.iter().map(|&b| b as f32).collect(),
            Dtype::F32 => self
                .data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            Dtype::I32 => self
                .data
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
            _ => unimplemented!("to_f32_values of {:?}", self.dtype),
        }
    }
}

impl View for &RawTensor {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// One shard to be written: its file (relative to the dataset directory) and tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthShard {
    pub file: String,
    pub tensors: BTreeMap<String, RawTensor>,
    /// Header `__metadata__` (the snerl writer's `{"format": "snerl-dataset", "episode": "<e>"}`).
    pub metadata: Option<HashMap<String, String>>,
}

/// A whole dataset in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthDataset {
    pub spec: SynthSpec,
    pub meta: Value,
    pub shards: Vec<SynthShard>,
}

/// The synthetic camera of `view` in scene `scene`: a ring of cameras 1 unit from the z axis,
/// 0.6 up, looking at `(0, 0, 0.1)` (world z up), field of view 60 degrees, principal point at
/// the image centre. Returns `(cam_to_world, intrinsics)`.
pub fn synth_camera(spec: &SynthSpec, scene: usize, view: usize) -> (Mat4, Mat3) {
    let angle = std::f64::consts::TAU * view as f64 / spec.views as f64 + 0.05 * scene as f64;
    let eye = [angle.cos(), angle.sin(), 0.6];
    let target = [0.0, 0.0, 0.1];
    let (m, k) = look_at(eye, target, spec.width, spec.height, 60f64.to_radians());
    (m, k)
}

/// Pose looking from `eye` at `target` (world z up, camera looks along its -z) and pinhole
/// intrinsics with horizontal field of view `fov_x` for a `w x h` image.
pub fn look_at(eye: [f64; 3], target: [f64; 3], w: usize, h: usize, fov_x: f64) -> (Mat4, Mat3) {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let unit = |a: [f64; 3]| {
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        [a[0] / n, a[1] / n, a[2] / n]
    };
    let z = unit(sub(eye, target));
    let x = unit(cross([0.0, 0.0, 1.0], z));
    let y = cross(z, x);
    let mut m = [[0f32; 4]; 4];
    for r in 0..3 {
        m[r] = [x[r] as f32, y[r] as f32, z[r] as f32, eye[r] as f32];
    }
    m[3] = [0.0, 0.0, 0.0, 1.0];
    let f = (w as f64 / 2.0 / (fov_x / 2.0).tan()) as f32;
    let k = [
        [f, 0.0, w as f32 / 2.0],
        [0.0, f, h as f32 / 2.0],
        [0.0, 0.0, 1.0],
    ];
    (m, k)
}

/// Colour of pixel (u, v) of (scene, view) in a synthetic dataset.
pub fn synth_rgb(spec: &SynthSpec, scene: usize, view: usize, u: usize, v: usize) -> [u8; 3] {
    [
        (u * 255 / spec.width.max(1)) as u8,
        (v * 255 / spec.height.max(1)) as u8,
        ((scene * 37 + view * 91) % 256) as u8,
    ]
}

/// Class id of pixel (u, v) of (scene, view): vertical stripes shifted per scene and view.
pub fn synth_class(spec: &SynthSpec, scene: usize, view: usize, u: usize, _v: usize) -> u8 {
    ((u + scene + view) % spec.classes.max(1)) as u8
}

impl SynthDataset {
    /// A valid dataset of `spec`'s sizes; global scene `g` is scene `g % scenes_per_episode`
    /// of episode `g / scenes_per_episode`.
    pub fn new(spec: &SynthSpec) -> Self {
        let (n, v, h, w) = (spec.scenes_per_episode, spec.views, spec.height, spec.width);
        let mut shards = Vec::new();
        for ep in 0..spec.episodes {
            let mut t = BTreeMap::new();
            let g0 = ep * n;
            let mut rgb = Vec::with_capacity(n * v * h * w * 3);
            let mut sem = Vec::with_capacity(n * v * h * w);
            let mut poses = Vec::with_capacity(n * v * 16);
            let mut ks = Vec::with_capacity(n * v * 9);
            for s in 0..n {
                for view in 0..v {
                    for y in 0..h {
                        for x in 0..w {
                            rgb.extend_from_slice(&synth_rgb(spec, g0 + s, view, x, y));
                            sem.push(synth_class(spec, g0 + s, view, x, y));
                        }
                    }
                    let (m, k) = synth_camera(spec, g0 + s, view);
                    poses.extend(m.iter().flatten());
                    ks.extend(k.iter().flatten());
                }
            }
            t.insert("rgb".into(), RawTensor::u8(vec![n, v, h, w, 3], rgb));
            if spec.classes > 0 {
                t.insert("semantic".into(), RawTensor::u8(vec![n, v, h, w], sem));
            }
            t.insert(
                "cam_to_world".into(),
                RawTensor::f32(vec![n, v, 4, 4], &poses),
            );
            t.insert("intrinsics".into(), RawTensor::f32(vec![n, v, 3, 3], &ks));
            let state: Vec<f32> = (0..n * spec.state_dim)
                .map(|i| (g0 * 1000 + i) as f32 * 0.01)
                .collect();
            t.insert(
                "state".into(),
                RawTensor::f32(vec![n, spec.state_dim], &state),
            );
            let action: Vec<f32> = (0..n * spec.action_dim)
                .map(|i| ((i % 7) as f32 - 3.0) / 3.0)
                .collect();
            t.insert(
                "action".into(),
                RawTensor::f32(vec![n, spec.action_dim], &action),
            );
            let reward: Vec<f32> = (0..n).map(|s| s as f32 * 0.5).collect();
            t.insert("reward".into(), RawTensor::f32(vec![n], &reward));
            t.insert(
                "success".into(),
                RawTensor::u8(vec![n], (0..n).map(|s| (s + 1 == n) as u8).collect()),
            );
            t.insert(
                "episode".into(),
                RawTensor::i32(vec![n], &vec![ep as i32; n]),
            );
            t.insert(
                "step".into(),
                RawTensor::i32(vec![n], &(0..n as i32).collect::<Vec<_>>()),
            );
            if let Some((gh, gw, c)) = spec.features {
                let f: Vec<u16> = (0..n * v * gh * gw * c)
                    .map(|i| f32_to_f16(((i % 97) as f32 * 0.1).sin()))
                    .collect();
                t.insert("features".into(), RawTensor::f16(vec![n, v, gh, gw, c], &f));
            }
            let metadata = HashMap::from([
                ("format".to_string(), super::meta::FORMAT.to_string()),
                ("episode".to_string(), ep.to_string()),
            ]);
            shards.push(SynthShard {
                file: format!("shards/episode-{ep:05}.safetensors"),
                tensors: t,
                metadata: Some(metadata),
            });
        }

        let shard_list: Vec<Value> = shards
            .iter()
            .map(|s| json!({"file": s.file, "scenes": n, "sha256": "0".repeat(64)}))
            .collect();
        let classes: Vec<String> = (0..spec.classes)
            .map(|i| {
                if i == 0 {
                    "background".to_string()
                } else {
                    format!("class-{i}")
                }
            })
            .collect();
        let features = match spec.features {
            Some((gh, gw, c)) => {
                json!({"teacher": "synthetic", "dim": c, "grid": [gh, gw], "dtype": "f16", "pca": null})
            }
            None => Value::Null,
        };
        let meta = json!({
            "format": super::meta::FORMAT,
            "format_version": super::meta::FORMAT_VERSION,
            "task": "synthetic",
            "env_id": "synthetic-v0",
            "versions": {"snerl": crate::VERSION},
            "image_size": [h, w],
            "num_views": v,
            "cameras": {"layout": "ring", "names": (0..v).map(|i| format!("ring-{i}")).collect::<Vec<_>>(), "spec": {}},
            "has_semantic": spec.classes > 0,
            "classes": classes,
            "near": 0.05,
            "far": 2.5,
            "scene_bounds": [[-0.5, -0.5, -0.1], [0.5, 0.5, 0.6]],
            "white_background": true,
            "policy": "synthetic",
            "seed": 0,
            "episodes": spec.episodes,
            "steps_per_episode": n,
            "action_repeat": 1,
            "state_dim": spec.state_dim,
            "action_dim": spec.action_dim,
            "shards": shard_list,
            "features": features,
        });
        SynthDataset {
            spec: spec.clone(),
            meta,
            shards,
        }
    }

    /// A shard's tensor, for editing. Panics if absent.
    pub fn tensor_mut(&mut self, shard: usize, name: &str) -> &mut RawTensor {
        self.shards[shard]
            .tensors
            .get_mut(name)
            .unwrap_or_else(|| panic!("no tensor {name} in shard {shard}"))
    }

    /// Writes `dir/shards/*.safetensors` and `dir/meta.json` (creating directories). Each
    /// `meta.shards[i]` whose `file` names a written shard gets that file's sha256.
    pub fn write(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        let mut meta = self.meta.clone();
        for shard in &self.shards {
            let path = dir.join(&shard.file);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
            }
            let bytes = safetensors::tensor::serialize(
                shard.tensors.iter().map(|(k, v)| (k.as_str(), v)),
                shard.metadata.clone(),
            )
            .map_err(|e| Error::invalid(&path, "safetensors", format!("cannot serialize: {e}")))?;
            std::fs::write(&path, &bytes).map_err(|e| Error::io(&path, e))?;
            if let Some(list) = meta.get_mut("shards").and_then(Value::as_array_mut) {
                for entry in list
                    .iter_mut()
                    .filter(|e| e.get("file").and_then(Value::as_str) == Some(shard.file.as_str()))
                {
                    entry["sha256"] = Value::String(sha256_hex(&bytes));
                }
            }
        }
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join("meta.json");
        let text = serde_json::to_string_pretty(&meta).expect("JSON values serialize");
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
        Ok(())
    }
}
