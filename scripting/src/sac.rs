//! The SAC agent (`snerl_sac`) as seen from Python: `Sac` and `FrameStack`.
//!
//! Arrays cross as float32 numpy arrays (copied in; results are fresh arrays handed to numpy
//! without a copy). Engine errors (bad config, bad checkpoint) raise `ValueError` with the
//! Rust message, which names the file, the field and the expected value.

use std::collections::HashMap;
use std::path::PathBuf;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use snerl_core::components::{Agent, Encoder, Frames, Observation, Transition};
use snerl_core::model::{ConvEncoder, EncoderConfig};
use snerl_core::{Error, Graph, Rng, Tensor};
use snerl_sac::{EncoderMode, FrameStack, SacAgent, SacConfig};

fn to_py(e: Error) -> PyErr {
    match e {
        Error::Io { .. } => PyOSError::new_err(e.to_string()),
        other => PyValueError::new_err(other.to_string()),
    }
}

fn slice<'a>(a: &'a PyReadonlyArray1<'_, f32>, what: &str) -> PyResult<&'a [f32]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{what}: expected a contiguous float32 array")))
}

/// Contiguous u8 frames [B, K, V, H, W, 3] and poses [B, K, V, 4, 4] as the agent takes them
/// (`batched: false`: [K, V, H, W, 3] and [K, V, 4, 4], a batch of one).
fn frames<'a>(images: &'a PyReadonlyArrayDyn<'_, u8>, poses: &'a PyReadonlyArrayDyn<'_, f32>, what: &str, batched: bool) -> PyResult<Frames<'a>> {
    let mut sh = images.shape().to_vec();
    let mut pose_shape = poses.shape().to_vec();
    if !batched {
        sh.insert(0, 1);
        pose_shape.insert(0, 1);
    }
    if sh.len() != 6 || sh[5] != 3 {
        let want = if batched { "[B, K, V, H, W, 3]" } else { "[K, V, H, W, 3]" };
        return Err(PyValueError::new_err(format!("{what}: images of shape {:?}, expected {want} uint8", images.shape())));
    }
    let want = [sh[0], sh[1], sh[2], 4, 4];
    if pose_shape != want {
        return Err(PyValueError::new_err(format!("{what}: poses of shape {:?}, expected {want:?} float32", poses.shape())));
    }
    let images_slice = images.as_slice().map_err(|_| PyValueError::new_err(format!("{what}: images must be a contiguous uint8 array")))?;
    let poses_slice = poses.as_slice().map_err(|_| PyValueError::new_err(format!("{what}: poses must be a contiguous float32 array")))?;
    Ok(Frames { images: images_slice, poses: poses_slice, shape: [sh[0], sh[1], sh[2], sh[3], sh[4]] })
}

/// Soft Actor-Critic, in Rust.
///
/// `Sac(config_json, encoder=None)`: a JSON object of `SacConfig` fields (see docs/sac.md;
/// `frame_dim` and `action_dim` are required, unknown fields are an error). With
/// `encoder_mode` `none` observations are stacked vectors `[frame_stack * frame_dim]` (use
/// `FrameStack`): `act` / `observe`. With `reference` or `finetune`, `encoder` (a
/// `PixelEncoder`) is the pretrained encoder the agent copies, and observations are stacked
/// frames: `act_frames` / `observe_frames`.
#[pyclass(name = "Sac", module = "snerl._snerl", unsendable)]
pub struct PySac(SacAgent);

#[pymethods]
impl PySac {
    #[new]
    #[pyo3(signature = (config_json, encoder=None))]
    fn new(config_json: &str, encoder: Option<PyRef<'_, PyPixelEncoder>>) -> PyResult<Self> {
        let config = SacConfig::from_json(config_json, "sac config").map_err(to_py)?;
        let agent = match (config.encoder_mode, encoder) {
            (EncoderMode::None, None) => SacAgent::new(config),
            (EncoderMode::None, Some(_)) => return Err(PyValueError::new_err("Sac: an encoder was given but encoder_mode is none (vector observations); compute z with the encoder and pass vectors, or set encoder_mode")),
            (mode, None) => return Err(PyValueError::new_err(format!("Sac: encoder_mode {mode:?} needs the pretrained encoder (Sac(config, encoder=PixelEncoder.load(path)))"))),
            (_, Some(e)) => SacAgent::with_encoder(config, &e.0),
        };
        Ok(PySac(agent.map_err(to_py)?))
    }

    /// images uint8 [B, K, V, H, W, 3], poses float32 [B, K, V, 4, 4] -> action float32
    /// [B, A] (pixel encoder modes).
    #[pyo3(signature = (images, poses, deterministic=false))]
    fn act_frames<'py>(&mut self, py: Python<'py>, images: PyReadonlyArrayDyn<'py, u8>, poses: PyReadonlyArrayDyn<'py, f32>, deterministic: bool) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let f = frames(&images, &poses, "act_frames", true)?;
        let a = self.0.act(&Observation::Frames(f), deterministic).map_err(to_py)?;
        a.into_vec().into_pyarray(py).reshape([f.shape[0], self.0.config.action_dim])
    }

    /// Stores a transition of frames: observation images [K, V, H, W, 3] and poses
    /// [K, V, 4, 4], action [A], reward, the next observation's (the observation shifted by
    /// one frame), and whether the state is terminal. Each frame is stored once.
    #[allow(clippy::too_many_arguments)]
    fn observe_frames(&mut self, images: PyReadonlyArrayDyn<'_, u8>, poses: PyReadonlyArrayDyn<'_, f32>, action: PyReadonlyArray1<'_, f32>, reward: f32, next_images: PyReadonlyArrayDyn<'_, u8>, next_poses: PyReadonlyArrayDyn<'_, f32>, terminal: bool) -> PyResult<()> {
        let obs = frames(&images, &poses, "observe_frames", false)?;
        let next = frames(&next_images, &next_poses, "observe_frames (next)", false)?;
        let act = slice(&action, "action")?;
        let t = Transition { observation: Observation::Frames(obs), action: act, reward, next_observation: Observation::Frames(next), terminal };
        self.0.observe(&t).map_err(to_py)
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
        let a = self.0.act(&Observation::Vector(&Tensor::from_slice(data, &shape)), deterministic).map_err(to_py)?;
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
        let (obs, next) = (Tensor::from_slice(obs, &[o]), Tensor::from_slice(next, &[o]));
        let t = Transition { observation: Observation::Vector(&obs), action: act, reward, next_observation: Observation::Vector(&next), terminal };
        self.0.observe(&t).map_err(|e| PyValueError::new_err(format!("observe: {e}")))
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
        let (tensors, meta, _frames) = self.0.state();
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

/// A pretrained (or randomly initialised) multi-view encoder: frames -> z.
///
/// `PixelEncoder.load(path)`: the encoder of a pretraining checkpoint (SNeRL or NeRF-RL);
/// `PixelEncoder.random(config_json="{}", seed=0)`: a freshly initialised one (the
/// random-encoder baseline).
#[pyclass(name = "PixelEncoder", module = "snerl._snerl", unsendable)]
pub struct PyPixelEncoder(ConvEncoder);

#[pymethods]
impl PyPixelEncoder {
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        Ok(PyPixelEncoder(snerl_core::train::load_encoder(&path).map_err(to_py)?))
    }

    #[staticmethod]
    #[pyo3(signature = (config_json="{}", seed=0))]
    fn random(config_json: &str, seed: u64) -> PyResult<Self> {
        let cfg: EncoderConfig = serde_json::from_str(config_json).map_err(|e| PyValueError::new_err(format!("encoder config: {e}")))?;
        Ok(PyPixelEncoder(cfg.init("encoder", &mut Rng::new(seed))))
    }

    /// Width of z.
    #[getter]
    fn latent_dim(&self) -> usize {
        self.0.config.latent_dim
    }

    /// (height, width) of the images it reads.
    #[getter]
    fn image_size(&self) -> (usize, usize) {
        (self.0.config.image_size[0], self.0.config.image_size[1])
    }

    /// The encoder's config as JSON.
    #[getter]
    fn config_json(&self) -> String {
        serde_json::to_string(&self.0.config).expect("config serialises")
    }

    /// images uint8 [B, V, H, W, 3], cam_to_world float32 [B, V, 4, 4] -> z float32 [B, D]
    /// (no gradient).
    fn encode<'py>(&self, py: Python<'py>, images: PyReadonlyArrayDyn<'py, u8>, poses: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let sh = images.shape().to_vec();
        let [eh, ew] = self.0.config.image_size;
        if sh.len() != 5 || sh[4] != 3 || sh[2] != eh || sh[3] != ew {
            return Err(PyValueError::new_err(format!("PixelEncoder.encode: images of shape {sh:?}, expected [B, V, {eh}, {ew}, 3] uint8")));
        }
        if poses.shape() != [sh[0], sh[1], 4, 4] {
            return Err(PyValueError::new_err(format!("PixelEncoder.encode: poses of shape {:?}, expected [{}, {}, 4, 4] float32", poses.shape(), sh[0], sh[1])));
        }
        let im = images.as_slice().map_err(|_| PyValueError::new_err("PixelEncoder.encode: images must be contiguous"))?;
        let po = poses.as_slice().map_err(|_| PyValueError::new_err("PixelEncoder.encode: poses must be contiguous"))?;
        let (b, v) = (sh[0], sh[1]);
        let mut chw = Vec::with_capacity(im.len());
        snerl_sac::pixel_replay::push_chw(im, eh * ew, &mut chw);
        let g = Graph::no_grad();
        let images = g.constant(Tensor::from_vec(chw, &[b, v, 3, eh, ew]));
        let poses = g.constant(Tensor::from_slice(po, &[b, v, 4, 4]));
        let z = self.0.encode(&g, &images, &poses).value().clone();
        let d = self.0.config.latent_dim;
        z.into_vec().into_pyarray(py).reshape([b, d])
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
    m.add_class::<PyPixelEncoder>()?;
    m.add_class::<PyFrameStack>()
}

