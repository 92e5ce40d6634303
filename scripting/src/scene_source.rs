//! A Python object as the engine's [`SceneSource`], so that `Trainer` pretrains on scenes a
//! Python library decodes (`snerl.scene_sources.LeRobotScenes`: LeRobot's loader) without
//! converting them into a dataset first.
//!
//! The object (the protocol of `snerl.scene_sources`) has `name`, `meta` (`num_views`,
//! `image_size`, `near`, `far`, `has_semantic`, `features`), `__len__` and `scene(i)`
//! returning `{"rgb": u8 [V, H, W, 3], "cam_to_world": f32 [V, 4, 4], "intrinsics": f32
//! [V, 3, 3]}` (+ `"semantic": u8 [V, H, W]`). A step reads its scene several times (encoder
//! inputs, target pixels): the last scene is kept, so `scene` is called once a step.

use std::borrow::Cow;
use std::sync::{Arc, Mutex};

use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use snerl_core::data::{Camera, Mat3, Mat4, SceneSource, SourceView};
use snerl_core::{Error, Result};

use crate::errors::InputError;

struct OwnedView {
    rgb: Vec<u8>,
    semantic: Option<Vec<u8>>,
    camera: Camera,
}

/// A Python scene source (see the module docs).
pub struct PyScenes {
    obj: Py<PyAny>,
    name: String,
    scenes: usize,
    views: usize,
    size: (usize, usize),
    near: f32,
    far: f32,
    semantic: bool,
    last: Mutex<Option<(usize, Arc<Vec<OwnedView>>)>>,
}

impl PyScenes {
    /// Whether `obj` is a scene source rather than a dataset path.
    pub fn is_source(obj: &Bound<'_, PyAny>) -> bool {
        obj.hasattr("scene").unwrap_or(false)
    }

    /// Reads the source's sizes; a missing or wrong field is an `InputError` naming it.
    pub fn new(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        let name: String = obj.getattr("name")?.extract()?;
        let meta = obj.getattr("meta")?;
        let meta = meta.cast::<PyDict>().map_err(|_| {
            InputError::new_err(format!("{name}: meta: expected a dict of meta.json fields"))
        })?;
        let field = |key: &str| -> PyResult<Bound<'_, PyAny>> {
            meta.get_item(key)?
                .ok_or_else(|| InputError::new_err(format!("{name}: meta: field {key:?} missing")))
        };
        let [h, w]: [usize; 2] = field("image_size")?.extract()?;
        if !field("features")?.is_none() {
            return Err(InputError::new_err(format!(
                "{name}: meta: features: teacher features are read from snerl datasets only; \
                 convert the scenes (snerl import-lerobot) and run `snerl teacher run` on the result"
            )));
        }
        Ok(PyScenes {
            obj: obj.clone().unbind(),
            scenes: obj.len()?,
            views: field("num_views")?.extract()?,
            size: (h, w),
            near: field("near")?.extract()?,
            far: field("far")?.extract()?,
            semantic: field("has_semantic")?.extract()?,
            name,
            last: Mutex::new(None),
        })
    }

    fn scene_views(&self, scene: usize) -> Result<Arc<Vec<OwnedView>>> {
        let mut last = self.last.lock().expect("a scene read panicked");
        if let Some((i, views)) = last.as_ref() {
            if *i == scene {
                return Ok(views.clone());
            }
        }
        let views = Python::attach(|py| self.read(py, scene))
            .map_err(|e| Error::invalid(&self.name, format!("scene {scene}"), e.to_string()))?;
        let views = Arc::new(views);
        *last = Some((scene, views.clone()));
        Ok(views)
    }

    fn read(&self, py: Python<'_>, scene: usize) -> PyResult<Vec<OwnedView>> {
        let d = self.obj.bind(py).call_method1("scene", (scene,))?;
        let (v, (h, w)) = (self.views, self.size);
        let rgb = array::<u8>(&d, "rgb", &[v, h, w, 3], "u8")?;
        let poses = array::<f32>(&d, "cam_to_world", &[v, 4, 4], "float32")?;
        let ks = array::<f32>(&d, "intrinsics", &[v, 3, 3], "float32")?;
        let sem = if self.semantic {
            Some(array::<u8>(&d, "semantic", &[v, h, w], "u8")?)
        } else {
            None
        };
        Ok((0..v)
            .map(|i| OwnedView {
                rgb: rgb[i * h * w * 3..(i + 1) * h * w * 3].to_vec(),
                semantic: sem.as_ref().map(|s| s[i * h * w..(i + 1) * h * w].to_vec()),
                camera: Camera {
                    cam_to_world: mat4(&poses[i * 16..(i + 1) * 16]),
                    intrinsics: mat3(&ks[i * 9..(i + 1) * 9]),
                    height: h,
                    width: w,
                },
            })
            .collect())
    }
}

/// Entry `key` of a scene dict as a contiguous array of `shape`.
fn array<T: numpy::Element + Copy>(
    d: &Bound<'_, PyAny>,
    key: &str,
    shape: &[usize],
    dtype: &str,
) -> PyResult<Vec<T>> {
    let expected = || format!("{key}: expected a {dtype} array of shape {shape:?}");
    let item = d
        .get_item(key)
        .map_err(|_| InputError::new_err(format!("{}: missing", expected())))?;
    let a: PyReadonlyArrayDyn<'_, T> = item.extract().map_err(|_| {
        InputError::new_err(format!(
            "{}, got {}",
            expected(),
            item.repr()
                .map(|r| r.to_string())
                .unwrap_or_default()
                .chars()
                .take(80)
                .collect::<String>()
        ))
    })?;
    if a.shape() != shape {
        return Err(InputError::new_err(format!(
            "{}, got shape {:?}",
            expected(),
            a.shape()
        )));
    }
    Ok(a.as_array().iter().copied().collect())
}

fn mat4(v: &[f32]) -> Mat4 {
    std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c]))
}

fn mat3(v: &[f32]) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| v[r * 3 + c]))
}

impl SceneSource for PyScenes {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn num_scenes(&self) -> usize {
        self.scenes
    }
    fn num_views(&self) -> usize {
        self.views
    }
    fn image_size(&self) -> (usize, usize) {
        self.size
    }
    fn near(&self) -> f32 {
        self.near
    }
    fn far(&self) -> f32 {
        self.far
    }
    fn has_semantic(&self) -> bool {
        self.semantic
    }
    fn features_shape(&self) -> Option<(usize, usize, usize)> {
        None
    }
    fn view(&self, scene: usize, view: usize) -> Result<SourceView<'_>> {
        if scene >= self.scenes || view >= self.views {
            return Err(Error::Unsupported(format!(
                "{}: scene {scene} view {view} out of range: {} scenes of {} views",
                self.name, self.scenes, self.views
            )));
        }
        let views = self.scene_views(scene)?;
        let v = &views[view];
        Ok(SourceView {
            rgb: Cow::Owned(v.rgb.clone()),
            semantic: v.semantic.clone().map(Cow::Owned),
            features: None,
            camera: v.camera,
        })
    }
}
