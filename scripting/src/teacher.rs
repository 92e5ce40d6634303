//! The DINO teacher (`snerl_core::teacher`) as seen from Python: `DinoTeacher`.
//!
//! Errors (missing or malformed weights, bad settings, wrong image shapes) raise `ValueError`
//! with the engine's message (file, tensor, expected shape; how to obtain weights).

use numpy::{IntoPyArray, PyArray4, PyArrayMethods, PyReadonlyArray4, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use snerl_core::components::Teacher;
use std::collections::BTreeMap;

use crate::errors::to_py;

use snerl_core::teacher::{
    DinoConfig, DinoTeacher, Facet, PosInterp, Vit, IMAGENET_MEAN, IMAGENET_STD, REFERENCE_MEAN,
    REFERENCE_STD,
};
use snerl_core::Tensor;

/// A frozen DINO ViT read out the SNeRL way (docs/teacher.md): images in [0, 1] -> features
/// on the token grid. `arch`: `dino_vits8`, `dino_vits16` or `tiny` (the test network);
/// `weights`: a timm safetensors file (default: `$SNERL_DINO_WEIGHTS`, then the Hugging Face
/// cache); `random_seed`: random weights instead of a file (for timing only).
#[pyclass(name = "DinoTeacher", module = "snerl._snerl", frozen)]
pub struct PyDinoTeacher(DinoTeacher);

#[pymethods]
impl PyDinoTeacher {
    #[new]
    #[pyo3(signature = (arch="dino_vits8", weights=None, stride=4, facet="key", layer=None, mean=None, std=None, pos_interp="extractor", random_seed=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        arch: &str,
        weights: Option<std::path::PathBuf>,
        stride: usize,
        facet: &str,
        layer: Option<usize>,
        mean: Option<[f32; 3]>,
        std: Option<[f32; 3]>,
        pos_interp: &str,
        random_seed: Option<u64>,
    ) -> PyResult<Self> {
        let base = DinoConfig::snerl(arch).map_err(to_py)?;
        let pos_interp = match pos_interp {
            "extractor" => PosInterp::Extractor,
            "size" => PosInterp::Size,
            other => {
                return Err(PyValueError::new_err(format!(
                    "pos_interp {other:?}: expected \"extractor\" or \"size\""
                )))
            }
        };
        let config = DinoConfig {
            stride,
            facet: Facet::parse(facet).map_err(to_py)?,
            layer,
            mean: mean.unwrap_or(base.mean),
            std: std.unwrap_or(base.std),
            pos_interp,
            weights,
            arch: base.arch,
        };
        let teacher = py.detach(|| match random_seed {
            Some(seed) => {
                DinoTeacher::with_vit(config.clone(), Vit::random(config.arch.clone(), seed))
            }
            None => DinoTeacher::load(config),
        });
        teacher.map(PyDinoTeacher).map_err(to_py)
    }

    /// Short description (`dino_vits8-s4-key11-ref`: arch, stride, facet and layer, input normalisation), recorded as meta.json's `features.teacher`.
    #[getter]
    fn name(&self) -> String {
        self.0.name().to_string()
    }

    /// Channels `C` of the features.
    #[getter]
    fn feature_dim(&self) -> usize {
        self.0.feature_dim()
    }

    /// Token grid `(Gh, Gw)` for `height x width` images.
    fn grid(&self, height: usize, width: usize) -> (usize, usize) {
        self.0.grid(height, width)
    }

    /// The settings as a dict (arch, patch, stride, facet, layer, mean, std, pos_interp).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.0.config();
        let d = PyDict::new(py);
        d.set_item("arch", &c.arch.name)?;
        d.set_item("patch", c.arch.patch)?;
        d.set_item("stride", c.stride)?;
        d.set_item("facet", c.facet.name())?;
        d.set_item("layer", c.layer())?;
        d.set_item("mean", c.mean.to_vec())?;
        d.set_item("std", c.std.to_vec())?;
        d.set_item(
            "pos_interp",
            if c.pos_interp == PosInterp::Extractor {
                "extractor"
            } else {
                "size"
            },
        )?;
        Ok(d)
    }

    /// images float32 `[B, 3, H, W]` in [0, 1] -> features float32 `[B, Gh, Gw, C]`.
    fn features<'py>(
        &self,
        py: Python<'py>,
        images: PyReadonlyArray4<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray4<f32>>> {
        let shape = images.shape().to_vec();
        let x = Tensor::from_vec(images.as_array().iter().copied().collect(), &shape);
        self.run(py, x)
    }

    /// rgb uint8 `[B, H, W, 3]` (the dataset's layout) -> features float32 `[B, Gh, Gw, C]`.
    fn features_rgb<'py>(
        &self,
        py: Python<'py>,
        rgb: PyReadonlyArray4<'py, u8>,
    ) -> PyResult<Bound<'py, PyArray4<f32>>> {
        let s = rgb.shape().to_vec();
        if s[3] != 3 {
            return Err(PyValueError::new_err(format!(
                "rgb must be [B, H, W, 3] uint8, got shape {s:?}"
            )));
        }
        let (b, h, w) = (s[0], s[1], s[2]);
        let src = rgb.as_array();
        let mut data = vec![0.0f32; b * 3 * h * w];
        // HWC bytes -> CHW floats in [0, 1].
        for ((n, y, x, c), v) in src
            .indexed_iter()
            .map(|((n, y, x, c), v)| ((n, y, x, c), *v))
        {
            data[((n * 3 + c) * h + y) * w + x] = v as f32 / 255.0;
        }
        self.run(py, Tensor::from_vec(data, &[b, 3, h, w]))
    }
}

impl PyDinoTeacher {
    fn run<'py>(&self, py: Python<'py>, x: Tensor) -> PyResult<Bound<'py, PyArray4<f32>>> {
        let f = py.detach(|| self.0.features(&x)).map_err(to_py)?;
        let shape = [f.shape()[0], f.shape()[1], f.shape()[2], f.shape()[3]];
        f.into_vec().into_pyarray(py).reshape(shape)
    }
}

/// The named input normalisations, `{name: (mean, std)}`: `ref` (the reference code's) and
/// `imagenet` (the DINO extractor's own); the names teacher names end in.
#[pyfunction]
fn teacher_normalisations() -> BTreeMap<&'static str, ([f32; 3], [f32; 3])> {
    BTreeMap::from([
        ("ref", (REFERENCE_MEAN, REFERENCE_STD)),
        ("imagenet", (IMAGENET_MEAN, IMAGENET_STD)),
    ])
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(teacher_normalisations, m)?)?;
    m.add_class::<PyDinoTeacher>()
}
