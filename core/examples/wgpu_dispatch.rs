//! The cost of one small kernel on the wgpu device: a chain of 2,000 elementwise ops on
//! 1,024 floats (each op's work is negligible, so the time is dispatch and submission),
//! read back at the end. Prints microseconds per kernel; compare
//! `SNERL_WGPU_KERNELS_PER_SUBMIT=1` (a submission per kernel) with the default.
//!
//!   cargo run --release -p snerl-core --features wgpu --example wgpu_dispatch

use std::time::Instant;

use snerl_core::backend::wgpu::WgpuDevice;
use snerl_core::{Device, Tensor};

fn main() {
    let dev = WgpuDevice::new().unwrap_or_else(|e| panic!("{e}"));
    let gpu = Device::Wgpu(dev.clone());
    let per_submit =
        std::env::var("SNERL_WGPU_KERNELS_PER_SUBMIT").unwrap_or_else(|_| "64 (default)".into());
    let x = Tensor::from_vec(vec![0.5; 1024], &[1024]).to_device(&gpu);
    let chain = |n: usize| {
        let mut y = x.clone();
        for _ in 0..n {
            y = y.mul_scalar(1.0001);
        }
        y.to_vec()[0]
    };
    chain(100); // compile the kernel, fill the pool
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t0 = Instant::now();
        let v = chain(2000);
        best = best.min(t0.elapsed().as_secs_f64());
        assert!(v.is_finite());
    }
    println!(
        "{}: {:.1} us per kernel (2,000 chained elementwise kernels, best of 5), {per_submit} kernels per submission",
        dev.adapter_name(),
        best / 2000.0 * 1e6
    );
}
