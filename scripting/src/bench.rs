//! Benchmark workloads for `snerl bench` (timed in Python, next to their PyTorch peers).

use pyo3::prelude::*;
use snerl_core::bench::{GemmProbe, TrunkStep};
use snerl_core::field::TrunkConfig;

/// One training step of the NeRF trunk (see `snerl_core::bench::TrunkStep`).
#[pyclass(name = "TrunkStep", unsendable)]
pub struct PyTrunkStep(TrunkStep);

#[pymethods]
impl PyTrunkStep {
    /// A trunk of `depth` layers of `width` over `pe_dim + latent_dim` inputs, skip at
    /// `skips`, output `output_dim`, on `points` points.
    #[new]
    #[pyo3(signature = (points, pe_dim=63, latent_dim=63, width=256, depth=8, skips=vec![4], output_dim=4, seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        points: usize,
        pe_dim: usize,
        latent_dim: usize,
        width: usize,
        depth: usize,
        skips: Vec<usize>,
        output_dim: usize,
        seed: u64,
    ) -> Self {
        let config = TrunkConfig {
            pe_dim,
            latent_dim,
            width,
            depth,
            skips,
            output_dim: Some(output_dim),
        };
        PyTrunkStep(TrunkStep::new(config, points, seed))
    }

    /// Runs one step (forward, backward, Adam); returns the loss.
    fn step(&mut self, py: Python<'_>) -> f32 {
        let _ = py;
        self.0.step()
    }

    /// FLOPs of one step in the plain dense formulation.
    #[getter]
    fn dense_flops(&self) -> f64 {
        self.0.dense_flops()
    }
}

/// The engine's matrix-product rate on `m x k` by `k x n`, with operands made once (see
/// `snerl_core::bench::GemmProbe`).
#[pyclass(name = "GemmProbe", unsendable)]
pub struct PyGemmProbe(GemmProbe);

#[pymethods]
impl PyGemmProbe {
    /// Products of `m x k` by `k x n` on `device` ("cpu" or "wgpu").
    #[new]
    #[pyo3(signature = (m, k, n, device="cpu"))]
    fn new(m: usize, k: usize, n: usize, device: &str) -> PyResult<Self> {
        Ok(PyGemmProbe(GemmProbe::on(
            m,
            k,
            n,
            &crate::device::parse(device)?,
        )))
    }

    /// FLOP/s: the best of `repeats` products after a warm-up.
    #[pyo3(signature = (repeats=2))]
    fn flops_per_s(&self, repeats: usize) -> f64 {
        self.0.flops_per_s(repeats)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTrunkStep>()?;
    m.add_class::<PyGemmProbe>()
}
