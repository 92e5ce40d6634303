//! The Rust dataset reader (`snerl_core::data`) as seen from Python: `Dataset`, `RaySampler`,
//! `Rng` and the `DatasetError` exception.
//!
//! Memory: per-view images (`rgb`, `semantic`, `features`) and per-scene vectors (`state`,
//! `action`) are **read-only numpy views of the memory-mapped shard**, no copy; each keeps
//! its `Dataset` alive (it is the array's `base`), so the mapping outlives every view. Small
//! matrices (`cam_to_world`, `intrinsics`) are copied, and computed results (rays, sampled
//! batches, `images`) are fresh arrays whose Rust buffers are handed to numpy without a copy.
//!
//! Errors: `Error::Invalid` and `Error::Io` raise `DatasetError` (a `ValueError`) with the
//! Rust message (file, tensor, index, expectation); a scene, view or pixel index out of range
//! raises `IndexError`; a sampler configuration the dataset cannot serve raises `ValueError`.

use numpy::ndarray::{ArrayView, Dimension, IntoDimension};
use numpy::{Element, IntoPyArray, PyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods};
use pyo3::exceptions::{PyIndexError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use snerl_core::data::{Dataset, Problem, RayBatch, RaySampler, Report, SamplerConfig, TargetView};
use snerl_core::Rng;

use crate::errors::dataset_to_py as to_py;

/// `index` as an index into `0..len`, else `IndexError` naming `what`.
fn index(index: i64, len: usize, what: &str) -> PyResult<usize> {
    match usize::try_from(index) {
        Ok(i) if i < len => Ok(i),
        _ => Err(PyIndexError::new_err(format!(
            "{what} index {index} out of range: 0..{len}"
        ))),
    }
}

/// A read-only numpy view of `data` (shaped `shape`) whose base is `owner`.
///
/// Safety (upheld by every caller): `data` lies in a shard mapping owned by `owner`'s
/// `Dataset`, which is frozen (never mutated or re-mapped) and lives while the array does.
fn view<'py, T: Element, D: Dimension>(
    owner: &Bound<'py, PyDataset>,
    data: &[T],
    shape: impl IntoDimension<Dim = D>,
) -> PyResult<Bound<'py, PyArray<T, D>>> {
    let v = ArrayView::from_shape(shape, data)
        .map_err(|e| PyRuntimeError::new_err(format!("internal: view shape: {e}")))?;
    // SAFETY: see above; the mapping is read-only, so the array is marked non-writeable.
    let arr = unsafe { PyArray::borrow_from_array(&v, owner.clone().into_any()) };
    arr.getattr("flags")?.setattr("writeable", false)?;
    Ok(arr)
}

/// Two arrays, e.g. `(origins, directions)`.
type Pair<'py, A> = (Bound<'py, A>, Bound<'py, A>);

/// A Rust vector handed to numpy (no copy), reshaped to `[n, k]`.
fn rows<T: Element>(py: Python<'_>, data: Vec<T>, k: usize) -> PyResult<Bound<'_, PyArray2<T>>> {
    let n = data.len() / k;
    data.into_pyarray(py).reshape([n, k])
}

/// A snerl dataset (format v1, docs/datasets.md) opened by the Rust reader: `meta.json` plus
/// every listed shard, memory-mapped. Scenes are numbered globally `0..num_scenes` in the
/// order of `meta.json`'s shards; views are `0..num_views`.
///
/// Opening checks the structure (meta fields, tensor presence, dtypes, shapes) and raises
/// `DatasetError` naming file and tensor; `validate()` / `check()` check the content.
#[pyclass(name = "Dataset", module = "snerl._snerl", frozen)]
pub struct PyDataset(Dataset);

impl PyDataset {
    fn scene_index(&self, scene: i64) -> PyResult<usize> {
        index(scene, self.0.num_scenes(), "scene")
    }

    fn at(&self, scene: i64, view: i64) -> PyResult<(usize, usize)> {
        Ok((
            self.scene_index(scene)?,
            index(view, self.0.num_views(), "view")?,
        ))
    }
}

fn problem_dict<'py>(py: Python<'py>, p: &Problem) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("path", p.path.to_string_lossy())?;
    d.set_item("tensor", &p.tensor)?;
    d.set_item("scene", p.scene)?;
    d.set_item("global_scene", p.global_scene)?;
    d.set_item("view", p.view)?;
    d.set_item("message", &p.message)?;
    d.set_item("text", p.to_string())?;
    Ok(d)
}

#[pymethods]
impl PyDataset {
    /// Opens the dataset directory `path`.
    #[new]
    fn new(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        py.detach(|| Dataset::open(&path))
            .map(PyDataset)
            .map_err(to_py)
    }

    /// The dataset directory.
    #[getter]
    fn path(&self) -> String {
        self.0.dir().to_string_lossy().into_owned()
    }

    /// Total number of scenes (all shards).
    #[getter]
    fn num_scenes(&self) -> usize {
        self.0.num_scenes()
    }

    /// `V`, views per scene.
    #[getter]
    fn num_views(&self) -> usize {
        self.0.num_views()
    }

    /// Number of shards (episodes) listed in meta.json.
    #[getter]
    fn num_shards(&self) -> usize {
        self.0.shards().len()
    }

    /// `(H, W)`.
    #[getter]
    fn image_size(&self) -> (usize, usize) {
        self.0.image_size()
    }

    /// Class names (semantic ids index this list).
    #[getter]
    fn classes(&self) -> Vec<String> {
        self.0.classes().to_vec()
    }

    #[getter]
    fn has_semantic(&self) -> bool {
        self.0.has_semantic()
    }

    #[getter]
    fn has_features(&self) -> bool {
        self.0.has_features()
    }

    #[getter]
    fn near(&self) -> f32 {
        self.0.near()
    }

    #[getter]
    fn far(&self) -> f32 {
        self.0.far()
    }

    /// `S`.
    #[getter]
    fn state_dim(&self) -> usize {
        self.0.state_dim()
    }

    /// `A`.
    #[getter]
    fn action_dim(&self) -> usize {
        self.0.action_dim()
    }

    /// meta.json as a dict (parsed again from the reader's JSON value on each access).
    #[getter]
    fn meta<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (self.0.meta().raw.to_string(),))
    }

    /// `(shard_index, index_within_shard)` of global scene `scene`.
    fn location(&self, scene: i64) -> PyResult<(usize, usize)> {
        let loc = self.0.locate(self.scene_index(scene)?).map_err(to_py)?;
        Ok((loc.shard, loc.local))
    }

    /// The shard file holding global scene `scene`.
    fn shard_path(&self, scene: i64) -> PyResult<String> {
        let (shard, _) = self.location(scene)?;
        Ok(self.0.shards()[shard].path().to_string_lossy().into_owned())
    }

    /// RGB `(H, W, 3)` uint8, row 0 at the top (read-only view of the mapping).
    fn rgb<'py>(
        slf: &Bound<'py, Self>,
        scene: i64,
        view: i64,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let me = slf.get();
        let (s, v) = me.at(scene, view)?;
        let (h, w) = me.0.image_size();
        self::view(slf, me.0.rgb(s, v).map_err(to_py)?, [h, w, 3])
    }

    /// Class ids `(H, W)` uint8 (read-only view), or None without semantics.
    fn semantic<'py>(
        slf: &Bound<'py, Self>,
        scene: i64,
        view: i64,
    ) -> PyResult<Option<Bound<'py, PyArray2<u8>>>> {
        let me = slf.get();
        let (s, v) = me.at(scene, view)?;
        let (h, w) = me.0.image_size();
        match me.0.semantic(s, v).map_err(to_py)? {
            Some(data) => Ok(Some(self::view(slf, data, [h, w])?)),
            None => Ok(None),
        }
    }

    /// Teacher features `(Gh, Gw, C)` float16 (read-only view), or None when absent.
    fn features<'py>(
        slf: &Bound<'py, Self>,
        scene: i64,
        view: i64,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        let me = slf.get();
        let (s, v) = me.at(scene, view)?;
        let (Some(bits), Some((gh, gw, c))) =
            (me.0.features(s, v).map_err(to_py)?, me.0.features_shape())
        else {
            return Ok(None);
        };
        let raw = self::view(slf, bits, [gh, gw, c])?;
        let f16 = slf.py().import("numpy")?.getattr("float16")?;
        Ok(Some(raw.call_method1("view", (f16,))?))
    }

    /// Camera-to-world pose `(4, 4)` float32 (a copy).
    fn cam_to_world<'py>(
        &self,
        py: Python<'py>,
        scene: i64,
        view: i64,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (s, v) = self.at(scene, view)?;
        let m = self.0.cam_to_world(s, v).map_err(to_py)?;
        rows(py, m.concat(), 4)
    }

    /// Intrinsics `(3, 3)` float32 in pixels (a copy).
    fn intrinsics<'py>(
        &self,
        py: Python<'py>,
        scene: i64,
        view: i64,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (s, v) = self.at(scene, view)?;
        let m = self.0.intrinsics(s, v).map_err(to_py)?;
        rows(py, m.concat(), 3)
    }

    /// All `H * W` rays of a view: `(origins, directions)`, each `(H*W, 3)` float32, row-major
    /// (pixel `(u, v)` at index `v * W + u`), directions unit length.
    fn view_rays<'py>(
        &self,
        py: Python<'py>,
        scene: i64,
        view: i64,
    ) -> PyResult<Pair<'py, PyArray2<f32>>> {
        let (s, v) = self.at(scene, view)?;
        let r = py.detach(|| self.0.view_rays(s, v)).map_err(to_py)?;
        Ok((rows(py, r.origins, 3)?, rows(py, r.directions, 3)?))
    }

    /// The ray through the centre of pixel (column `u`, row `v`): `(origin, direction)`,
    /// each `(3,)` float32.
    fn ray<'py>(
        &self,
        py: Python<'py>,
        scene: i64,
        view: i64,
        u: i64,
        v: i64,
    ) -> PyResult<Pair<'py, PyArray1<f32>>> {
        let (s, vi) = self.at(scene, view)?;
        let (h, w) = self.0.image_size();
        let (u, v) = (index(u, w, "pixel column u")?, index(v, h, "pixel row v")?);
        let r = self.0.ray(s, vi, u, v).map_err(to_py)?;
        Ok((
            r.origin.to_vec().into_pyarray(py),
            r.direction.to_vec().into_pyarray(py),
        ))
    }

    /// Images of `views` of a scene as float32 in [0, 1], `(K, H, W, 3)` (a new array).
    fn images<'py>(
        &self,
        py: Python<'py>,
        scene: i64,
        views: Vec<i64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let s = self.scene_index(scene)?;
        let vs = views
            .iter()
            .map(|&v| index(v, self.0.num_views(), "view"))
            .collect::<PyResult<Vec<_>>>()?;
        let (h, w) = self.0.image_size();
        let data = py.detach(|| self.0.images_f32(s, &vs)).map_err(to_py)?;
        Ok(data
            .into_pyarray(py)
            .reshape([vs.len(), h, w, 3])?
            .into_any())
    }

    /// State vector `(S,)` float32 of a scene (read-only view).
    fn state<'py>(slf: &Bound<'py, Self>, scene: i64) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let me = slf.get();
        let sc = me.0.scene(me.scene_index(scene)?).map_err(to_py)?;
        let data = sc.state().map_err(to_py)?;
        self::view(slf, data, [data.len()])
    }

    /// Action `(A,)` float32 taken after a scene (read-only view).
    fn action<'py>(slf: &Bound<'py, Self>, scene: i64) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let me = slf.get();
        let sc = me.0.scene(me.scene_index(scene)?).map_err(to_py)?;
        let data = sc.action().map_err(to_py)?;
        self::view(slf, data, [data.len()])
    }

    fn reward(&self, scene: i64) -> PyResult<f32> {
        self.0
            .scene(self.scene_index(scene)?)
            .and_then(|s| s.reward())
            .map_err(to_py)
    }

    fn success(&self, scene: i64) -> PyResult<bool> {
        self.0
            .scene(self.scene_index(scene)?)
            .and_then(|s| s.success())
            .map_err(to_py)
    }

    /// Episode index stored with a scene.
    fn episode(&self, scene: i64) -> PyResult<i32> {
        self.0
            .scene(self.scene_index(scene)?)
            .and_then(|s| s.episode())
            .map_err(to_py)
    }

    /// Step index within its episode.
    fn step(&self, scene: i64) -> PyResult<i32> {
        self.0
            .scene(self.scene_index(scene)?)
            .and_then(|s| s.step())
            .map_err(to_py)
    }

    /// Full content check (checksums, poses, intrinsics, labels, indices): a list of problem
    /// dicts with keys path, tensor, scene (within the shard), global_scene, view, message and
    /// text (the one-line form); empty when the dataset is good.
    fn validate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let report = py.detach(|| self.0.validate());
        problem_list(py, &report)
    }

    /// `validate()`, raising `DatasetError` (every problem in the message) unless it is clean.
    fn check(&self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| self.0.validate().into_result()).map_err(to_py)
    }

    fn __repr__(&self) -> String {
        let (h, w) = self.0.image_size();
        format!(
            "Dataset({:?}, {} scenes in {} shards, {} views, {h}x{w})",
            self.0.dir().display().to_string(),
            self.0.num_scenes(),
            self.0.shards().len(),
            self.0.num_views()
        )
    }
}

/// The engine's seeded generator (PCG-64); one seed fixes a stream.
#[pyclass(name = "Rng", module = "snerl._snerl")]
pub struct PyRng(Rng);

#[pymethods]
impl PyRng {
    #[new]
    fn new(seed: u64) -> Self {
        PyRng(Rng::new(seed))
    }

    /// An independent generator for `stream`, derived without advancing this one.
    fn fork(&self, stream: u64) -> Self {
        PyRng(self.0.fork(stream))
    }

    fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform integer in `0..n`.
    fn below(&mut self, n: usize) -> PyResult<usize> {
        if n == 0 {
            return Err(PyValueError::new_err("below(0): n must be positive"));
        }
        Ok(self.0.below(n))
    }

    /// Uniform in `[lo, hi)`.
    #[pyo3(signature = (lo=0.0, hi=1.0))]
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        self.0.uniform(lo, hi)
    }
}

fn target_name(t: TargetView) -> &'static str {
    match t {
        TargetView::Any => "any",
        TargetView::Input => "input",
        TargetView::HeldOut => "held-out",
    }
}

/// Draws pretraining batches: a scene (uniform, or over `scenes`), `input_views` input views
/// (None = all), a target view (`target`: "any", "input" or "held-out") and `rays` pixels of
/// it, from the central `centre_crop` fraction of the image when set.
#[pyclass(name = "RaySampler", module = "snerl._snerl")]
pub struct PySampler(RaySampler);

fn batch_dict<'py>(py: Python<'py>, b: RayBatch) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("origins", rows(py, b.origins, 3)?)?;
    d.set_item("directions", rows(py, b.directions, 3)?)?;
    d.set_item("rgb", rows(py, b.rgb, 3)?)?;
    d.set_item("semantic", b.semantic.map(|s| s.into_pyarray(py)))?;
    d.set_item("pixels", rows(py, b.pixels, 2)?)?;
    d.set_item("pixel_index", b.pixel_index.into_pyarray(py))?;
    d.set_item("scene", b.scene)?;
    d.set_item(
        "input_views",
        b.input_views
            .into_iter()
            .map(|v| v as i64)
            .collect::<Vec<_>>()
            .into_pyarray(py),
    )?;
    d.set_item("target_view", b.target_view)?;
    d.set_item("near", b.near)?;
    d.set_item("far", b.far)?;
    Ok(d)
}

#[pymethods]
impl PySampler {
    #[new]
    #[pyo3(signature = (rays, input_views=None, target="any", centre_crop=None, with_replacement=false, scenes=None))]
    fn new(
        rays: usize,
        input_views: Option<usize>,
        target: &str,
        centre_crop: Option<f32>,
        with_replacement: bool,
        scenes: Option<Vec<usize>>,
    ) -> PyResult<Self> {
        let target = match target {
            "any" => TargetView::Any,
            "input" => TargetView::Input,
            "held-out" | "held_out" => TargetView::HeldOut,
            other => {
                return Err(PyValueError::new_err(format!(
                    "target: expected 'any', 'input' or 'held-out', got {other:?}"
                )))
            }
        };
        let s = RaySampler::new(SamplerConfig {
            rays,
            input_views,
            target,
            centre_crop,
            with_replacement,
        });
        Ok(PySampler(match scenes {
            Some(sc) => s.with_scenes(sc),
            None => s,
        }))
    }

    #[getter]
    fn rays(&self) -> usize {
        self.0.config.rays
    }

    #[getter]
    fn input_views(&self) -> Option<usize> {
        self.0.config.input_views
    }

    #[getter]
    fn target(&self) -> &'static str {
        target_name(self.0.config.target)
    }

    #[getter]
    fn with_replacement(&self) -> bool {
        self.0.config.with_replacement
    }

    /// The centre-crop fraction (None = whole image); settable, e.g. after warm-up.
    #[getter]
    fn centre_crop(&self) -> Option<f32> {
        self.0.config.centre_crop
    }

    #[setter]
    fn set_centre_crop(&mut self, fraction: Option<f32>) {
        self.0.set_centre_crop(fraction);
    }

    /// Raises ValueError when this configuration cannot sample from `ds`.
    fn check(&self, ds: &Bound<'_, PyDataset>) -> PyResult<()> {
        self.0.check(&ds.get().0).map_err(to_py)
    }

    /// One batch as a dict of fresh numpy arrays: origins, directions, rgb (float32 in [0, 1])
    /// `(N, 3)`; semantic `(N,)` uint32 or None; pixels `(N, 2)` float32 pixel centres
    /// `(u + 0.5, v + 0.5)`; pixel_index `(N,)` uint32 `v * W + u`; input_views `(K,)` int64
    /// sorted; scene and target_view ints; near and far floats.
    fn sample<'py>(
        &self,
        py: Python<'py>,
        ds: &Bound<'py, PyDataset>,
        mut rng: PyRefMut<'py, PyRng>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let dataset = &ds.get().0;
        let rng = &mut rng.0;
        let batch = py.detach(|| self.0.sample(dataset, rng)).map_err(to_py)?;
        batch_dict(py, batch)
    }

    fn __repr__(&self) -> String {
        let c = &self.0.config;
        format!(
            "RaySampler(rays={}, input_views={:?}, target={:?}, centre_crop={:?}, with_replacement={})",
            c.rays,
            c.input_views,
            target_name(c.target),
            c.centre_crop,
            c.with_replacement
        )
    }
}

/// Every problem of the dataset directory `path` (`snerl dataset check`): a list of dicts as
/// `Dataset.validate()` returns; a directory that does not open is its one problem.
#[pyfunction]
fn validate_dataset<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyList>> {
    let report = py.detach(|| snerl_core::data::check_dir(&path));
    problem_list(py, &report)
}

/// Every problem of the dataset directory `path`, raised as one `DatasetError`: the first
/// problem, how many more there are and the command that lists them (what `Dataset(path)`
/// raises for its own checks). For writers that must not touch a corrupt dataset.
#[pyfunction]
fn check_dataset(py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
    py.detach(|| snerl_core::data::check_dir(&path).into_first_error())
        .map_err(to_py)
}

/// A report's problems as a list of dicts (see `Dataset.validate`).
fn problem_list<'py>(py: Python<'py>, report: &Report) -> PyResult<Bound<'py, PyList>> {
    let items = report
        .problems
        .iter()
        .map(|p| problem_dict(py, p))
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, items)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(validate_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(check_dataset, m)?)?;
    m.add_class::<PyDataset>()?;
    m.add_class::<PySampler>()?;
    m.add_class::<PyRng>()?;
    Ok(())
}
