//! A paper-size multi-view pixel batch on the wgpu device, larger than one binding on
//! lavapipe (128 MiB): 128 transitions x 3 views, 3 stacked frames of 128 x 128 RGB, uploaded
//! as bytes (226 MB as f32), then the first convolution of the encoder (32 filters, 3 x 3,
//! stride 2: 195 MB out), a ReLU, a bias-broadcast add and the sum of everything. Each op runs
//! in parts (`backend/wgpu/split.rs`); the example compares with the CPU and prints the
//! largest differences and both times.
//!
//!   cargo run --release -p snerl-core --features wgpu --example wgpu_large_batch

use std::time::Instant;

use snerl_core::backend::wgpu::WgpuDevice;
use snerl_core::data::pixels::chw_tensor;
use snerl_core::tensor::Conv2dGeometry;
use snerl_core::{Device, Tensor};

const TRANSITIONS: usize = 128;
const VIEWS: usize = 3;
const FRAMES: usize = 3;
const SIZE: usize = 128;

fn forward(bytes: &[u8], device: &Device) -> (Tensor, Tensor) {
    let images = TRANSITIONS * VIEWS * FRAMES;
    let x = chw_tensor(bytes, [images, SIZE, SIZE], device).reshape(&[
        TRANSITIONS * VIEWS,
        3 * FRAMES,
        SIZE,
        SIZE,
    ]);
    let w = Tensor::from_vec(
        (0..32 * 9 * 9)
            .map(|i| ((i as f32) * 0.37).sin() * 0.1)
            .collect(),
        &[32, 9, 3, 3],
    )
    .to_device(device);
    let b =
        Tensor::from_vec((0..32).map(|i| i as f32 * 0.01).collect(), &[32, 1, 1]).to_device(device);
    let g = Conv2dGeometry {
        stride: 2,
        padding: 0,
    };
    let y = x.conv2d(&w, None, g).relu().add(&b);
    let total = y.sum_all();
    (y, total)
}

fn main() {
    let dev = WgpuDevice::new().unwrap_or_else(|e| panic!("{e}"));
    let gpu = Device::Wgpu(dev.clone());
    println!(
        "{}: largest binding {} MiB, largest buffer {} MiB",
        dev.adapter_name(),
        dev.max_binding_elements() * 4 >> 20,
        dev.max_buffer_elements() * 4 >> 20
    );
    let n = TRANSITIONS * VIEWS * FRAMES * SIZE * SIZE * 3;
    let bytes: Vec<u8> = (0..n).map(|i| ((i * 2_654_435_761) >> 13) as u8).collect();
    println!(
        "batch: {} MB as f32, conv output {} MB",
        n * 4 / 1_000_000,
        TRANSITIONS * VIEWS * 32 * 63 * 63 * 4 / 1_000_000
    );

    let t0 = Instant::now();
    let (y_cpu, sum_cpu) = forward(&bytes, &Device::Cpu);
    let cpu_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let (y_gpu, sum_gpu) = forward(&bytes, &gpu);
    let (got, want) = (sum_gpu.item(), sum_cpu.item());
    let gpu_s = t0.elapsed().as_secs_f64();

    let y_gpu = y_gpu.to_vec();
    let worst = y_gpu
        .iter()
        .zip(y_cpu.data())
        .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
        .fold(0.0f32, f32::max);
    println!(
        "conv + relu + bias: largest relative difference {worst:.2e} over {} values",
        y_gpu.len()
    );
    println!(
        "sum: {got} (wgpu) vs {want} (cpu), relative difference {:.2e}",
        ((got - want) / want).abs()
    );
    println!(
        "time: {gpu_s:.1} s on {} vs {cpu_s:.1} s on the CPU",
        dev.adapter_name()
    );
    assert!(worst < 1e-4, "the parts do not add up to the CPU's result");
}
