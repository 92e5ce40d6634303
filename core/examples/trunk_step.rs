//! Where a NeRF-trunk training step spends its time (forward, backward, Adam), at the
//! paper's size: `cargo run --release -p snerl-core --example trunk_step`.
use snerl_core::field::TrunkConfig;
use snerl_core::nn::Module;
use snerl_core::optim::{Adam, AdamConfig};
use snerl_core::{Graph, Rng};
use std::time::Instant;

fn main() {
    if std::env::var_os("SNERL_MALLOC_DEFAULTS").is_none() {
        snerl_core::alloc::retain_freed_memory();
    }
    let cfg = TrunkConfig {
        output_dim: Some(4),
        ..Default::default()
    };
    let mut rng = Rng::new(0);
    let trunk = cfg.init("trunk", &mut rng);
    let mut opt = Adam::new(trunk.params(), AdamConfig::adam(5e-4));
    let n = 65536;
    let pe = rng.uniform_tensor(&[n, 63], -1.0, 1.0);
    let z = rng.uniform_tensor(&[63], -1.0, 1.0);
    let target = rng.uniform_tensor(&[n, 4], 0.0, 1.0);
    for it in 0..4 {
        let t0 = Instant::now();
        let g = Graph::new();
        let zv = g.input(z.clone());
        let y = trunk.forward(&g, &g.constant(pe.clone()), &zv);
        let loss = y.mse(&g.constant(target.clone()));
        let t1 = Instant::now();
        g.backward(&loss);
        let t2 = Instant::now();
        opt.step();
        opt.zero_grad();
        let t3 = Instant::now();
        println!(
            "iter {it}: fwd {:.0} ms, bwd {:.0} ms, adam {:.0} ms, total {:.0} ms",
            (t1 - t0).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            (t3 - t2).as_secs_f64() * 1e3,
            (t3 - t0).as_secs_f64() * 1e3
        );
    }
}
