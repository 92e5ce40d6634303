//! `meta.json` of a dataset (format v1, docs/datasets.md), parsed field by field so that a
//! missing or ill-typed field is reported by name (`shards[3].sha256: expected a string ...`).

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Map, Value};

use crate::{Error, Result};

/// The value of `format` in every v1 `meta.json`.
pub const FORMAT: &str = "snerl-dataset";
/// The `format_version` this reader understands.
pub const FORMAT_VERSION: u64 = 1;

/// One entry of `shards`: a shard file (relative to the dataset directory), its scene count
/// and the sha256 of the whole file.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardEntry {
    /// Path relative to the dataset directory, `/`-separated, e.g. `shards/episode-00000.safetensors`.
    pub file: String,
    /// Number of scenes `n` (the leading dimension of every tensor of the shard).
    pub scenes: usize,
    /// Lower-case hex sha256 of the file (64 characters).
    pub sha256: String,
}

/// `features`, when a teacher has run: the shard tensor `features` is then
/// f16 `[n, V, Gh, Gw, C]` with `C = dim`, `[Gh, Gw] = grid`.
#[derive(Debug, Clone, PartialEq)]
pub struct FeaturesMeta {
    /// Name of the teacher model.
    pub teacher: String,
    /// Channels `C` of the stored features.
    pub dim: usize,
    /// Grid resolution `[Gh, Gw]`.
    pub grid: [usize; 2],
    /// Storage dtype; always `"f16"` in v1.
    pub dtype: String,
    /// Optional PCA the stored features went through.
    pub pca: Option<Pca>,
}

/// PCA of teacher features: `mean` `[D]`, `basis` `[K][D]` as stored (rows as written).
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    pub mean: Vec<f32>,
    pub basis: Vec<Vec<f32>>,
}

/// `cameras`: layout name, one name per view, and a free-form `spec`.
#[derive(Debug, Clone, PartialEq)]
pub struct Cameras {
    pub layout: Option<String>,
    /// One name per view (`num_views` of them) when given.
    pub names: Vec<String>,
    pub spec: Value,
}

/// The parsed `meta.json`. Fields needed to read the data are required; descriptive ones
/// (`task`, `env_id`, `versions`, `cameras`, `scene_bounds`, `policy`, `seed`, `episodes`,
/// `steps_per_episode`, `action_repeat`, `white_background`) may be absent but must have the
/// right type when present. The whole document is kept in [`Meta::raw`].
#[derive(Debug, Clone)]
pub struct Meta {
    pub format: String,
    pub format_version: u64,
    pub task: Option<String>,
    pub env_id: Option<String>,
    /// Package versions (`snerl`, `mujoco`, ...).
    pub versions: BTreeMap<String, String>,
    /// `image_size` is `[H, W]` (rows, columns), the order of the image tensor dimensions.
    pub image_size: [usize; 2],
    /// `V`, views per scene.
    pub num_views: usize,
    pub cameras: Option<Cameras>,
    pub has_semantic: bool,
    /// Class names; semantic ids are indices into this list. May be empty without semantics.
    pub classes: Vec<String>,
    pub near: f32,
    pub far: f32,
    /// `[[xmin, ymin, zmin], [xmax, ymax, zmax]]` in world coordinates.
    pub scene_bounds: Option<[[f32; 3]; 2]>,
    /// Whether images were rendered over a white background (false when absent).
    pub white_background: bool,
    pub policy: Option<String>,
    pub seed: Option<i64>,
    pub episodes: Option<u64>,
    pub steps_per_episode: Option<u64>,
    pub action_repeat: Option<u64>,
    /// `S`, length of `state` per scene.
    pub state_dim: usize,
    /// `A`, length of `action` per scene.
    pub action_dim: usize,
    pub shards: Vec<ShardEntry>,
    pub features: Option<FeaturesMeta>,
    /// The whole document as read.
    pub raw: Value,
}

impl Meta {
    /// `(Gh, Gw, C)` of the teacher features, when the dataset has them.
    pub fn features_shape(&self) -> Option<(usize, usize, usize)> {
        self.features
            .as_ref()
            .map(|f| (f.grid[0], f.grid[1], f.dim))
    }

    /// Reads and checks `path` (a `meta.json`).
    pub fn read(path: &Path) -> Result<Meta> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let value: Value = serde_json::from_str(&text)
            .map_err(|e| Error::invalid(path, "meta.json", format!("not valid JSON: {e}")))?;
        Meta::from_value(path, value)
    }

    /// Checks an already parsed document; `path` only names the file in errors.
    pub fn from_value(path: &Path, value: Value) -> Result<Meta> {
        let obj = value.as_object().ok_or_else(|| {
            Error::invalid(
                path,
                "meta.json",
                format!("expected a JSON object, found {}", kind(&value)),
            )
        })?;
        let f = Fields {
            path,
            obj,
            prefix: String::new(),
        };

        let format = f.req_str("format")?;
        if format != FORMAT {
            return Err(f.err(
                "format",
                format!("expected \"{FORMAT}\", found \"{format}\""),
            ));
        }
        let format_version = f.req_u64("format_version")?;
        if format_version != FORMAT_VERSION {
            let why = if format_version > FORMAT_VERSION {
                "written by a newer snerl; "
            } else {
                ""
            };
            return Err(f.err(
                "format_version",
                format!("expected {FORMAT_VERSION}, found {format_version} ({why}this reader supports format_version {FORMAT_VERSION})"),
            ));
        }

        let image_size = f.req_usize_pair("image_size")?;
        if image_size[0] == 0 || image_size[1] == 0 {
            return Err(f.err(
                "image_size",
                format!("expected [H, W] with H, W >= 1, found {image_size:?}"),
            ));
        }
        let num_views = f.req_u64("num_views")? as usize;
        if num_views == 0 {
            return Err(f.err("num_views", "expected at least 1 view, found 0"));
        }
        let has_semantic = f.req_bool("has_semantic")?;
        let classes = match f.get("classes") {
            None if !has_semantic => Vec::new(),
            _ => f.req_str_list("classes")?,
        };
        if has_semantic && classes.is_empty() {
            return Err(f.err(
                "classes",
                "has_semantic is true: expected at least one class name, found none",
            ));
        }
        if classes.len() > 256 {
            return Err(f.err(
                "classes",
                format!(
                    "semantic ids are u8: expected at most 256 classes, found {}",
                    classes.len()
                ),
            ));
        }
        let near = f.req_f32("near")?;
        let far = f.req_f32("far")?;
        if near.is_nan() || near < 0.0 {
            return Err(f.err(
                "near",
                format!("expected a finite number >= 0, found {near}"),
            ));
        }
        if far.is_nan() || far <= near {
            return Err(f.err(
                "far",
                format!("expected a finite number > near ({near}), found {far}"),
            ));
        }
        let state_dim = f.req_u64("state_dim")? as usize;
        let action_dim = f.req_u64("action_dim")? as usize;

        let versions = match f.get("versions") {
            None | Some(Value::Null) => BTreeMap::new(),
            Some(Value::Object(m)) => {
                let mut out = BTreeMap::new();
                for (k, v) in m {
                    match v {
                        Value::String(s) => {
                            out.insert(k.clone(), s.clone());
                        }
                        other => {
                            return Err(f.err(
                                &format!("versions.{k}"),
                                format!("expected a string, found {}", kind(other)),
                            ))
                        }
                    }
                }
                out
            }
            Some(other) => {
                return Err(f.err(
                    "versions",
                    format!("expected an object, found {}", kind(other)),
                ))
            }
        };

        let cameras = match f.get("cameras") {
            None | Some(Value::Null) => None,
            Some(Value::Object(m)) => {
                let c = f.sub("cameras", m);
                let names = match c.get("names") {
                    None | Some(Value::Null) => Vec::new(),
                    _ => c.req_str_list("names")?,
                };
                if !names.is_empty() && names.len() != num_views {
                    return Err(c.err(
                        "names",
                        format!(
                            "expected num_views = {num_views} names, found {}",
                            names.len()
                        ),
                    ));
                }
                Some(Cameras {
                    layout: c.opt_str("layout")?,
                    names,
                    spec: c.get("spec").cloned().unwrap_or(Value::Null),
                })
            }
            Some(other) => {
                return Err(f.err(
                    "cameras",
                    format!("expected an object, found {}", kind(other)),
                ))
            }
        };

        let scene_bounds = match f.get("scene_bounds") {
            None | Some(Value::Null) => None,
            Some(v) => {
                let rows = v.as_array().filter(|a| a.len() == 2);
                let mut out = [[0f32; 3]; 2];
                let ok = rows.is_some_and(|rows| {
                    rows.iter().enumerate().all(|(i, r)| {
                        r.as_array().filter(|r| r.len() == 3).is_some_and(|r| {
                            r.iter().enumerate().all(|(j, x)| match x.as_f64() {
                                Some(x) if x.is_finite() => {
                                    out[i][j] = x as f32;
                                    true
                                }
                                _ => false,
                            })
                        })
                    })
                });
                if !ok {
                    return Err(f.err("scene_bounds", format!("expected [[xmin, ymin, zmin], [xmax, ymax, zmax]] (finite numbers), found {v}")));
                }
                Some(out)
            }
        };

        let white_background = f.opt_bool("white_background")?.unwrap_or(false);
        let task = f.opt_str("task")?;
        let env_id = f.opt_str("env_id")?;
        let policy = f.opt_str("policy")?;
        let seed =
            match f.get("seed") {
                None | Some(Value::Null) => None,
                Some(v) => Some(v.as_i64().ok_or_else(|| {
                    f.err("seed", format!("expected an integer, found {}", kind(v)))
                })?),
            };
        let episodes = f.opt_u64("episodes")?;
        let steps_per_episode = f.opt_u64("steps_per_episode")?;
        let action_repeat = f.opt_u64("action_repeat")?;

        let shards_v = f.req("shards")?;
        let shard_list = shards_v.as_array().ok_or_else(|| {
            f.err(
                "shards",
                format!(
                    "expected a list of {{file, scenes, sha256}}, found {}",
                    kind(shards_v)
                ),
            )
        })?;
        let mut shards = Vec::with_capacity(shard_list.len());
        for (i, s) in shard_list.iter().enumerate() {
            let name = format!("shards[{i}]");
            let m = s.as_object().ok_or_else(|| {
                f.err(
                    &name,
                    format!(
                        "expected an object {{file, scenes, sha256}}, found {}",
                        kind(s)
                    ),
                )
            })?;
            let e = f.sub(&name, m);
            let file = e.req_str("file")?;
            check_relative(&file)
                .map_err(|why| e.err("file", format!("{why}, found \"{file}\"")))?;
            if shards.iter().any(|s: &ShardEntry| s.file == file) {
                return Err(e.err("file", format!("\"{file}\" is listed twice")));
            }
            let scenes = e.req_u64("scenes")? as usize;
            let sha256 = e.req_str("sha256")?.to_ascii_lowercase();
            if sha256.len() != 64 || !sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(e.err(
                    "sha256",
                    format!("expected 64 hex digits, found \"{sha256}\""),
                ));
            }
            shards.push(ShardEntry {
                file,
                scenes,
                sha256,
            });
        }

        let features = match f.get("features") {
            None | Some(Value::Null) => None,
            Some(Value::Object(m)) => {
                let e = f.sub("features", m);
                let teacher = e.req_str("teacher")?;
                let dim = e.req_u64("dim")? as usize;
                if dim == 0 {
                    return Err(e.err("dim", "expected at least 1 channel, found 0"));
                }
                let grid = e.req_usize_pair("grid")?;
                if grid[0] == 0 || grid[1] == 0 {
                    return Err(e.err(
                        "grid",
                        format!("expected [Gh, Gw] with Gh, Gw >= 1, found {grid:?}"),
                    ));
                }
                let dtype = e.req_str("dtype")?;
                if dtype != "f16" {
                    return Err(e.err("dtype", format!("expected \"f16\", found \"{dtype}\"")));
                }
                let pca = match e.get("pca") {
                    None | Some(Value::Null) => None,
                    Some(Value::Object(p)) => {
                        let p = e.sub("pca", p);
                        let mean = p.req_f32_list("mean")?;
                        let basis_v = p.req("basis")?;
                        let rows = basis_v.as_array().ok_or_else(|| {
                            p.err(
                                "basis",
                                format!(
                                    "expected a list of lists of numbers, found {}",
                                    kind(basis_v)
                                ),
                            )
                        })?;
                        let mut basis = Vec::with_capacity(rows.len());
                        for (r, row) in rows.iter().enumerate() {
                            basis.push(f32_list(row).ok_or_else(|| {
                                p.err(
                                    &format!("basis[{r}]"),
                                    format!("expected a list of numbers, found {}", kind(row)),
                                )
                            })?);
                        }
                        Some(Pca { mean, basis })
                    }
                    Some(other) => {
                        return Err(e.err(
                            "pca",
                            format!(
                                "expected null or an object {{mean, basis}}, found {}",
                                kind(other)
                            ),
                        ))
                    }
                };
                Some(FeaturesMeta {
                    teacher,
                    dim,
                    grid,
                    dtype,
                    pca,
                })
            }
            Some(other) => {
                return Err(f.err(
                    "features",
                    format!("expected null or an object, found {}", kind(other)),
                ))
            }
        };

        Ok(Meta {
            format,
            format_version,
            task,
            env_id,
            versions,
            image_size,
            num_views,
            cameras,
            has_semantic,
            classes,
            near,
            far,
            scene_bounds,
            white_background,
            policy,
            seed,
            episodes,
            steps_per_episode,
            action_repeat,
            state_dim,
            action_dim,
            shards,
            features,
            raw: value.clone(),
        })
    }

    /// Total scenes over all listed shards.
    pub fn num_scenes(&self) -> usize {
        self.shards.iter().map(|s| s.scenes).sum()
    }
}

/// A shard path must stay inside the dataset directory.
fn check_relative(file: &str) -> std::result::Result<(), &'static str> {
    if file.is_empty() {
        return Err("expected a non-empty relative path");
    }
    if file.starts_with('/') || file.starts_with('\\') || file.contains(':') {
        return Err("expected a path relative to the dataset directory");
    }
    if file.split(['/', '\\']).any(|c| c == ".." || c.is_empty()) {
        return Err("expected a path inside the dataset directory (no '..' or empty components)");
    }
    Ok(())
}

/// A JSON value's kind and a short rendering, for messages.
fn kind(v: &Value) -> String {
    let s = v.to_string();
    let short = if s.len() > 40 {
        format!(
            "{}...",
            &s[..s.char_indices().nth(37).map_or(s.len(), |(i, _)| i)]
        )
    } else {
        s
    };
    match v {
        Value::Null => "null".into(),
        Value::Bool(_) => format!("a boolean ({short})"),
        Value::Number(_) => format!("a number ({short})"),
        Value::String(_) => format!("a string ({short})"),
        Value::Array(_) => format!("a list ({short})"),
        Value::Object(_) => format!("an object ({short})"),
    }
}

fn f32_list(v: &Value) -> Option<Vec<f32>> {
    v.as_array()?
        .iter()
        .map(|x| x.as_f64().map(|x| x as f32))
        .collect()
}

/// Field access on one JSON object, with the dotted path of that object for messages.
struct Fields<'a> {
    path: &'a Path,
    obj: &'a Map<String, Value>,
    prefix: String,
}

impl<'a> Fields<'a> {
    fn sub(&self, name: &str, obj: &'a Map<String, Value>) -> Fields<'a> {
        Fields {
            path: self.path,
            obj,
            prefix: format!("{}{name}.", self.prefix),
        }
    }

    fn err(&self, key: &str, message: impl Into<String>) -> Error {
        Error::invalid(self.path, format!("{}{key}", self.prefix), message)
    }

    fn get(&self, key: &str) -> Option<&'a Value> {
        self.obj.get(key)
    }

    fn req(&self, key: &str) -> Result<&'a Value> {
        self.obj
            .get(key)
            .ok_or_else(|| self.err(key, "required field is missing"))
    }

    fn req_str(&self, key: &str) -> Result<String> {
        let v = self.req(key)?;
        v.as_str()
            .map(str::to_owned)
            .ok_or_else(|| self.err(key, format!("expected a string, found {}", kind(v))))
    }

    fn opt_str(&self, key: &str) -> Result<Option<String>> {
        match self.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(_) => self.req_str(key).map(Some),
        }
    }

    fn req_u64(&self, key: &str) -> Result<u64> {
        let v = self.req(key)?;
        v.as_u64().ok_or_else(|| {
            self.err(
                key,
                format!("expected a non-negative integer, found {}", kind(v)),
            )
        })
    }

    fn opt_u64(&self, key: &str) -> Result<Option<u64>> {
        match self.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(_) => self.req_u64(key).map(Some),
        }
    }

    fn req_f32(&self, key: &str) -> Result<f32> {
        let v = self.req(key)?;
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x as f32),
            _ => Err(self.err(key, format!("expected a finite number, found {}", kind(v)))),
        }
    }

    fn req_bool(&self, key: &str) -> Result<bool> {
        let v = self.req(key)?;
        v.as_bool()
            .ok_or_else(|| self.err(key, format!("expected true or false, found {}", kind(v))))
    }

    fn opt_bool(&self, key: &str) -> Result<Option<bool>> {
        match self.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(_) => self.req_bool(key).map(Some),
        }
    }

    fn req_usize_pair(&self, key: &str) -> Result<[usize; 2]> {
        let v = self.req(key)?;
        match v
            .as_array()
            .map(|a| a.iter().map(Value::as_u64).collect::<Option<Vec<_>>>())
        {
            Some(Some(a)) if a.len() == 2 => Ok([a[0] as usize, a[1] as usize]),
            _ => Err(self.err(
                key,
                format!(
                    "expected a list of two non-negative integers, found {}",
                    kind(v)
                ),
            )),
        }
    }

    fn req_str_list(&self, key: &str) -> Result<Vec<String>> {
        let v = self.req(key)?;
        match v.as_array().map(|a| {
            a.iter()
                .map(|x| x.as_str().map(str::to_owned))
                .collect::<Option<Vec<_>>>()
        }) {
            Some(Some(a)) => Ok(a),
            _ => Err(self.err(
                key,
                format!("expected a list of strings, found {}", kind(v)),
            )),
        }
    }

    fn req_f32_list(&self, key: &str) -> Result<Vec<f32>> {
        let v = self.req(key)?;
        f32_list(v).ok_or_else(|| {
            self.err(
                key,
                format!("expected a list of numbers, found {}", kind(v)),
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn doc() -> Value {
        json!({
            "format": "snerl-dataset", "format_version": 1, "task": "window-open", "env_id": "window-open-v3",
            "versions": {"snerl": "0.1.0"}, "image_size": [8, 6], "num_views": 2,
            "cameras": {"layout": "hemisphere", "names": ["a", "b"], "spec": {}},
            "has_semantic": true, "classes": ["background", "table"], "near": 0.05, "far": 1.2,
            "scene_bounds": [[-0.5, -0.5, -0.1], [0.5, 0.5, 0.6]], "white_background": true,
            "policy": "mixed", "seed": 0, "episodes": 1, "steps_per_episode": 3, "action_repeat": 1,
            "state_dim": 39, "action_dim": 4,
            "shards": [{"file": "shards/episode-00000.safetensors", "scenes": 3, "sha256": "ab".repeat(32)}],
            "features": null
        })
    }

    fn parse(v: Value) -> Result<Meta> {
        Meta::from_value(Path::new("d/meta.json"), v)
    }

    fn err_of(v: Value) -> String {
        parse(v).unwrap_err().to_string()
    }

    #[test]
    fn parses_the_documented_example() {
        let m = parse(doc()).unwrap();
        assert_eq!(m.image_size, [8, 6]);
        assert_eq!(m.num_views, 2);
        assert_eq!(m.classes.len(), 2);
        assert_eq!(m.shards[0].scenes, 3);
        assert_eq!(m.num_scenes(), 3);
        assert!(m.white_background);
        assert!(m.features.is_none());
        assert_eq!(m.scene_bounds.unwrap()[1], [0.5, 0.5, 0.6]);
    }

    #[test]
    fn missing_and_ill_typed_fields_are_named() {
        let mut v = doc();
        v.as_object_mut().unwrap().remove("near");
        let e = err_of(v);
        assert!(
            e.contains("d/meta.json: near: required field is missing"),
            "{e}"
        );

        let mut v = doc();
        v["num_views"] = json!("3");
        let e = err_of(v);
        assert!(
            e.contains("num_views: expected a non-negative integer, found a string"),
            "{e}"
        );

        let mut v = doc();
        v["shards"][0]["sha256"] = json!(12);
        let e = err_of(v);
        assert!(e.contains("shards[0].sha256: expected a string"), "{e}");

        let mut v = doc();
        v["shards"][0]["file"] = json!("../x.safetensors");
        assert!(err_of(v).contains("shards[0].file"));

        let mut v = doc();
        v["features"] =
            json!({"teacher": "t", "dim": 4, "grid": [2, 2], "dtype": "f32", "pca": null});
        assert!(err_of(v).contains("features.dtype: expected \"f16\""));
    }

    #[test]
    fn wrong_format_and_version() {
        let mut v = doc();
        v["format"] = json!("other");
        assert!(err_of(v).contains("format: expected \"snerl-dataset\""));
        let mut v = doc();
        v["format_version"] = json!(2);
        let e = err_of(v);
        assert!(e.contains("format_version: expected 1, found 2"), "{e}");
    }

    #[test]
    fn semantic_ranges() {
        let mut v = doc();
        v["classes"] = json!([]);
        assert!(err_of(v).contains("classes"));
        let mut v = doc();
        v["has_semantic"] = json!(false);
        v.as_object_mut().unwrap().remove("classes");
        assert!(parse(v).unwrap().classes.is_empty());
        let mut v = doc();
        v["far"] = json!(0.01);
        assert!(err_of(v).contains("far: expected a finite number > near"));
        let mut v = doc();
        v["cameras"]["names"] = json!(["a"]);
        assert!(err_of(v).contains("cameras.names: expected num_views = 2 names"));
    }
}
