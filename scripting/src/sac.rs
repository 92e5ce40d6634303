//! The SAC agent (`snerl_sac`) as seen from Python: `Sac` and `FrameStack`.
//!
//! Arrays cross as float32 numpy arrays (copied in; results are fresh arrays handed to numpy
//! without a copy). Engine errors (bad config, bad checkpoint) raise `ValueError` with the
//! Rust message, which names the file, the field and the expected value.

use std::collections::HashMap;
use std::path::PathBuf;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use snerl_core::components::Agent;
use snerl_core::{Error, Tensor};
use snerl_sac::{FrameStack, SacAgent, SacConfig};

fn to_py(e: Error) -> PyErr {
    match e {
        Error::Io { .. } => PyOSError::new_err(e.to_string()),
        other => PyValueError::new_err(other.to_string()),
    }
}

fn slice<'a>(a: &'a PyReadonlyArray1<'_, f32>, what: &str) -> PyResult<&'a [f32]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{what}: expected a contiguous float32 array")))
}

/// Soft Actor-Critic on vector observations (Meta-World state or z), in Rust.
///
/// `Sac(config_json)`: a JSON object of `SacConfig` fields (see docs/sac.md; `frame_dim` and
/// `action_dim` are required, unknown fields are an error). Observations are stacked frames,
/// `[frame_stack * frame_dim]` (use `FrameStack`).
#[pyclass(name = "Sac", module = "snerl._snerl", unsendable)]
pub struct PySac(SacAgent);

#[pymethods]
impl PySac {
    #[new]
    fn new(config_json: &str) -> PyResult<Self> {
        let config = SacConfig::from_json(config_json, "sac config").map_err(to_py)?;
        Ok(PySac(SacAgent::new(config).map_err(to_py)?))
    }

    /// The full configuration (defaults filled in) as JSON.
    #[getter]
    fn config_json(&self) -> String {
        self.0.config.to_json()
    }

    /// observation float32 [B, O] -> action float32 [B, A] in [-1, 1] (random during the
    /// initial random steps unless `deterministic`).
    #[pyo3(signature = (observation, deterministic=false))]
    fn act<'py>(&mut self, py: Python<'py>, observation: PyReadonlyArray2<'py, f32>, deterministic: bool) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let shape = observation.shape().to_vec();
        let o = self.0.config.obs_dim();
        if shape[1] != o {
            return Err(PyValueError::new_err(format!("act: observation of shape {shape:?}, expected [B, {o}] (frame_stack x frame_dim)")));
        }
        let data = observation.as_slice().map_err(|_| PyValueError::new_err("act: expected a contiguous float32 array"))?;
        let a = self.0.act(&Tensor::from_slice(data, &shape), deterministic);
        a.into_vec().into_pyarray(py).reshape([shape[0], self.0.config.action_dim])
    }

    /// Stores a transition: observation [O], action [A], reward, next observation [O]
    /// (the observation shifted by one frame), and whether the state is terminal.
    fn observe(&mut self, observation: PyReadonlyArray1<'_, f32>, action: PyReadonlyArray1<'_, f32>, reward: f32, next_observation: PyReadonlyArray1<'_, f32>, terminal: bool) -> PyResult<()> {
        let (o, a) = (self.0.config.obs_dim(), self.0.config.action_dim);
        let (obs, act, next) = (slice(&observation, "observation")?, slice(&action, "action")?, slice(&next_observation, "next_observation")?);
        for (what, got, want) in [("observation", obs.len(), o), ("action", act.len(), a), ("next_observation", next.len(), o)] {
            if got != want {
                return Err(PyValueError::new_err(format!("observe: {what} of width {got}, expected {want}")));
            }
        }
        if obs[o / self.0.config.frame_stack..] != next[..o - o / self.0.config.frame_stack] {
            return Err(PyValueError::new_err("observe: next_observation is not observation shifted by one frame (stack frames with FrameStack)"));
        }
        self.0.observe(&Tensor::from_slice(obs, &[o]), &Tensor::from_slice(act, &[a]), reward, &Tensor::from_slice(next, &[o]), terminal);
        Ok(())
    }

    /// One update; returns its metrics (critic_loss, q1, batch_reward, alpha, and on actor
    /// updates actor_loss, alpha_loss, entropy).
    fn update(&mut self) -> PyResult<HashMap<String, f32>> {
        if self.0.replay.is_empty() {
            return Err(PyValueError::new_err("update: the replay buffer is empty"));
        }
        Ok(self.0.update().into_iter().collect())
    }

    /// Updates to run before the next environment step (0 during the initial random steps).
    fn updates_due(&self) -> usize {
        self.0.updates_due()
    }

    /// Writes networks, targets, optimiser states, temperature, replay buffer and counters
    /// (safetensors, atomically).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.0.save(&path).map_err(to_py)
    }

    /// Restores what `save` wrote; the configuration must be the same.
    fn load(&mut self, path: PathBuf) -> PyResult<()> {
        self.0.load(&path).map_err(to_py)
    }

    /// Every checkpointed tensor by name (float32 arrays) and the metadata (strings).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyDict>, HashMap<String, String>)> {
        let (tensors, meta) = self.0.state();
        let d = PyDict::new(py);
        for (name, t) in tensors {
            let shape = t.shape().to_vec();
            d.set_item(name, t.into_vec().into_pyarray(py).reshape(shape)?)?;
        }
        Ok((d, meta))
    }

    #[getter]
    fn alpha(&self) -> f32 {
        self.0.alpha()
    }

    #[getter]
    fn updates(&self) -> u64 {
        self.0.updates()
    }

    #[getter]
    fn observed(&self) -> u64 {
        self.0.observed()
    }

    #[getter]
    fn replay_len(&self) -> usize {
        self.0.replay.len()
    }
}

/// The last `k` frames of an episode, oldest first: `reset(frame)` fills every slot with the
/// first frame, `push(frame)` drops the oldest; both return the stacked [k * frame_dim].
#[pyclass(name = "FrameStack", module = "snerl._snerl")]
pub struct PyFrameStack(FrameStack, usize);

#[pymethods]
impl PyFrameStack {
    #[new]
    fn new(k: usize, frame_dim: usize) -> PyResult<Self> {
        if k == 0 || frame_dim == 0 {
            return Err(PyValueError::new_err(format!("FrameStack: expected k >= 1 and frame_dim >= 1, got {k} and {frame_dim}")));
        }
        Ok(PyFrameStack(FrameStack::new(k, frame_dim), frame_dim))
    }

    fn reset<'py>(&mut self, py: Python<'py>, frame: PyReadonlyArray1<'py, f32>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let f = self.checked(&frame)?;
        Ok(self.0.reset(f).to_vec().into_pyarray(py))
    }

    fn push<'py>(&mut self, py: Python<'py>, frame: PyReadonlyArray1<'py, f32>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let f = self.checked(&frame)?;
        Ok(self.0.push(f).to_vec().into_pyarray(py))
    }
}

impl PyFrameStack {
    fn checked<'a>(&self, frame: &'a PyReadonlyArray1<'_, f32>) -> PyResult<&'a [f32]> {
        let f = slice(frame, "frame")?;
        if f.len() != self.1 {
            return Err(PyValueError::new_err(format!("FrameStack: frame of width {}, expected {}", f.len(), self.1)));
        }
        Ok(f)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySac>()?;
    m.add_class::<PyFrameStack>()
}
