//! What a convolutional encoder's training step costs: forward and backward (weight and
//! input gradients) of DrQ-v2's encoder (4 convolutions of 32 filters 3x3, the
//! first stride 2; batch 256, 3 stacked RGB frames) at a frame size:
//! `cargo run --release -p snerl-core --example conv_step -- [SIZE] [BATCH]` (default 128 256).
use snerl_core::tensor::Conv2dGeometry;
use snerl_core::{Rng, Tensor};
use std::time::Instant;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn main() {
    snerl_core::alloc::retain_freed_memory();
    let mut args = std::env::args()
        .skip(1)
        .map(|a| a.parse::<usize>().expect("SIZE BATCH"));
    let size = args.next().unwrap_or(128);
    let batch = args.next().unwrap_or(256);
    let mut rng = Rng::new(0);
    let layers: Vec<(Tensor, Tensor, Conv2dGeometry)> = (0..4)
        .map(|i| {
            let cin = if i == 0 { 9 } else { 32 };
            let w = rng.uniform_tensor(&[32, cin, 3, 3], -0.1, 0.1);
            let b = rng.uniform_tensor(&[32], -0.1, 0.1);
            let stride = if i == 0 { 2 } else { 1 };
            (w, b, Conv2dGeometry { stride, padding: 0 })
        })
        .collect();
    let x0 = rng.uniform_tensor(&[batch, 9, size, size], -0.5, 0.5);
    println!(
        "DrQ-v2 encoder, batch {batch}, {size}x{size}, {} threads",
        rayon::current_num_threads()
    );
    for round in 0..3 {
        let (mut fwd, mut backward, mut gflop) = (0.0, 0.0, 0.0);
        let mut x = x0.clone();
        let mut first = 0.0;
        let mut inputs = vec![];
        for (w, b, g) in &layers {
            let t = Instant::now();
            let y = x.conv2d(w, Some(b), *g);
            fwd += ms(t);
            let s = y.shape();
            let layer = 2.0 * (s[0] * s[1] * s[2] * s[3] * w.numel() / w.shape()[0]) as f64 / 1e9;
            if inputs.is_empty() {
                first = layer;
            }
            gflop += layer;
            inputs.push(x);
            x = y;
        }
        let mut gy = x;
        for (i, (w, _, g)) in layers.iter().enumerate().rev() {
            // The autograd op's call: the first layer's input (the frames) needs no gradient.
            let t = Instant::now();
            let (dx, dw, _) = inputs[i].conv2d_backward(w, &gy, *g, i > 0);
            backward += ms(t);
            assert_eq!(dw.shape(), w.shape());
            if let Some(dx) = dx {
                gy = dx;
            }
        }
        println!(
            "round {round}: forward {fwd:.0} ms ({:.0} GFLOP/s), backward {backward:.0} ms \
             ({:.0} GFLOP/s); forward {gflop:.1} GFLOP",
            gflop / fwd * 1e3,
            // Backward: a weight gradient per layer, an input gradient for all but the first.
            (2.0 * gflop - first) / backward * 1e3
        );
    }
}
