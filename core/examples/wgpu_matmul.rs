//! Throughput of the wgpu backend's tiled matmul next to faer on the CPU (a benchmark, not a
//! test): `cargo run --release -p snerl-core --features wgpu --example wgpu_matmul`.

use snerl_core::backend::wgpu::WgpuDevice;
use snerl_core::{Device, Tensor};

fn tensor(shape: &[usize], seed: f32) -> Tensor {
    let n: usize = shape.iter().product();
    Tensor::from_vec(
        (0..n)
            .map(|i| 2.0 * ((i as f32 + 1.0) * 0.7548 + seed).sin())
            .collect(),
        shape,
    )
}

fn main() {
    let dev = WgpuDevice::new().unwrap_or_else(|e| panic!("{e}"));
    let g = Device::Wgpu(dev.clone());
    let l = dev.limits();
    println!(
        "{:?}; max storage binding {} B, max buffer {} B, {} workgroups per dimension",
        dev.adapter_info().device_type,
        l.max_storage_buffer_binding_size,
        l.max_buffer_size,
        l.max_compute_workgroups_per_dimension
    );
    for n in [256usize, 512, 1024] {
        let a = tensor(&[n, n], 0.1).to_device(&g);
        let b = tensor(&[n, n], 0.2).to_device(&g);
        a.matmul(&b).to_vec(); // compile and warm up
        let reps = 3;
        let t = std::time::Instant::now();
        let mut c = a.clone();
        for _ in 0..reps {
            c = a.matmul(&b);
        }
        c.to_vec();
        let s = t.elapsed().as_secs_f64() / reps as f64;
        let (ca, cb) = (a.to_device(&Device::Cpu), b.to_device(&Device::Cpu));
        let t = std::time::Instant::now();
        for _ in 0..reps {
            c = ca.matmul(&cb);
        }
        let cpu = t.elapsed().as_secs_f64() / reps as f64;
        let gflops = |s: f64| 2.0 * (n as f64).powi(3) / s / 1e9;
        println!(
            "{n}x{n}x{n} matmul: {}: {:.1} ms, {:.2} GFLOP/s; cpu (faer): {:.1} ms, {:.1} GFLOP/s",
            dev.adapter_name(),
            s * 1e3,
            gflops(s),
            cpu * 1e3,
            gflops(cpu)
        );
    }
}
