use super::*;
use crate::autograd::gradcheck::check_gradients;
use crate::autograd::{Graph, Var};
use crate::rng::Rng;

fn setup(r: usize, s: usize, seed: u64) -> (Tensor, Tensor, Tensor, Tensor, Tensor) {
    let mut rng = Rng::new(seed);
    // Densities on both sides of zero (relu kinks avoided by keeping |s| >= 0.05).
    let sig = rng
        .normal_tensor(&[r, s], 0.5, 1.5)
        .map(|v| if v.abs() < 0.05 { v + 0.1 } else { v });
    let depths = stratified_depths(r, s, 2.0, 6.0, Some(&mut rng));
    let dirs: Vec<f32> = (0..r * 3).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let mut dists = intervals(&depths, &dirs);
    // A finite last interval so finite differences see it too.
    let mut d = dists.to_vec();
    (0..r).for_each(|i| d[i * s + s - 1] = 0.3);
    dists = Tensor::from_vec(d, &[r, s]);
    let rgb = rng.uniform_tensor(&[r, s, 3], 0.0, 1.0);
    let sem = rng.normal_tensor(&[r, s, 4], 0.0, 1.0);
    (sig, dists, rgb, sem, depths)
}

fn run(fused: bool, _g: &Graph, v: &[Var], dists: &Tensor) -> Vec<Var> {
    let heads = [
        CompositeInput {
            values: &v[1],
            detach_weights: false,
            background: Some(1.0),
        },
        CompositeInput {
            values: &v[2],
            detach_weights: true,
            background: None,
        },
    ];
    if fused {
        composite(&v[0], dists, &heads).maps
    } else {
        composite_reference(&v[0], dists, &heads)
    }
}

#[test]
fn fused_composite_equals_primitive_ops_values_and_gradients() {
    let (sig, dists, rgb, sem, _) = setup(37, 19, 1);
    let mut results = Vec::new();
    for fused in [true, false] {
        let g = Graph::new();
        let vars: Vec<Var> = [&sig, &rgb, &sem]
            .iter()
            .map(|t| g.input((*t).clone()))
            .collect();
        let maps = run(fused, &g, &vars, &dists);
        let mut rng = Rng::new(9);
        let w0 = g.constant(rng.normal_tensor(maps[0].shape(), 0.0, 1.0));
        let w1 = g.constant(rng.normal_tensor(maps[1].shape(), 0.0, 1.0));
        let loss = maps[0].mul(&w0).sum().add(&maps[1].mul(&w1).sum());
        let values: Vec<Tensor> = maps.iter().map(|m| m.value().clone()).collect();
        let grads = g.backward(&loss);
        let gs: Vec<Tensor> = vars.iter().map(|v| grads.get(v).unwrap().clone()).collect();
        results.push((values, gs));
    }
    let ((v1, g1), (v2, g2)) = (&results[0], &results[1]);
    for (a, b) in v1.iter().zip(v2) {
        assert!(
            a.max_abs_diff(b) < 1e-5,
            "values differ by {}",
            a.max_abs_diff(b)
        );
    }
    for (i, (a, b)) in g1.iter().zip(g2).enumerate() {
        let scale = b.data().iter().fold(1.0f32, |m, v| m.max(v.abs()));
        assert!(
            a.max_abs_diff(b) < 1e-4 * scale,
            "gradient {i} differs by {} (scale {scale})",
            a.max_abs_diff(b)
        );
    }
}

#[test]
fn fused_composite_matches_finite_differences() {
    let (sig, dists, rgb, sem, _) = setup(3, 7, 2);
    let f = |_g: &Graph, v: &[Var]| {
        let maps = run(true, _g, v, &dists);
        Var::concat(&[&maps[0], &maps[1]], 1)
    };
    // Attached head only for the density: the detached head's weights carry no gradient, so
    // check it separately with its own function (finite differences see through detach).
    let check = check_gradients(
        |_, v| {
            let heads = [CompositeInput {
                values: &v[1],
                detach_weights: false,
                background: Some(1.0),
            }];
            composite(&v[0], &dists, &heads).maps[0].clone()
        },
        &[sig.clone(), rgb.clone()],
        1e-2,
        1e-3,
        1e-2,
    );
    assert!(check.worst_ratio <= 1.0, "{check:?}");
    // Head values of a detached head still get w * g.
    let check = check_gradients(
        |g, v| f(g, &[g.constant(sig.clone()), v[0].clone(), v[1].clone()]),
        &[rgb, sem],
        1e-2,
        1e-3,
        1e-2,
    );
    assert!(check.worst_ratio <= 1.0, "{check:?}");
}

#[test]
fn detached_head_sends_no_gradient_to_density() {
    let (sig, dists, _, sem, _) = setup(4, 5, 3);
    let g = Graph::new();
    let s = g.input(sig);
    let x = g.input(sem);
    let out = composite(
        &s,
        &dists,
        &[CompositeInput {
            values: &x,
            detach_weights: true,
            background: None,
        }],
    );
    let grads = g.backward(&out.maps[0].sum());
    assert!(grads
        .get(&s)
        .map_or(true, |t| t.data().iter().all(|&v| v == 0.0)));
    assert!(grads.get(&x).is_some());
}

#[test]
fn opaque_samples_keep_finite_gradients_and_white_background() {
    // Huge densities: alpha = 1 at the first sample, transmittance 1e-10 afterwards.
    let g = Graph::new();
    let s = g.input(Tensor::full(&[2, 4], 1e4));
    let x = g.input(Tensor::full(&[2, 4, 3], 0.25));
    let dists = Tensor::full(&[2, 4], 1.0);
    let out = composite(
        &s,
        &dists,
        &[CompositeInput {
            values: &x,
            detach_weights: false,
            background: Some(1.0),
        }],
    );
    assert!(out.maps[0]
        .value()
        .data()
        .iter()
        .all(|&v| (v - 0.25).abs() < 1e-5));
    let grads = g.backward(&out.maps[0].sum());
    assert!(grads.get(&s).unwrap().data().iter().all(|v| v.is_finite()));
    // Empty space: only the background.
    let g = Graph::no_grad();
    let out = composite(
        &g.constant(Tensor::full(&[1, 3], -1.0)),
        &Tensor::full(&[1, 3], 1.0),
        &[CompositeInput {
            values: &g.constant(Tensor::zeros(&[1, 3, 3])),
            detach_weights: false,
            background: Some(1.0),
        }],
    );
    assert_eq!(out.maps[0].value().data(), &[1.0, 1.0, 1.0]);
    assert_eq!(out.acc.data(), &[0.0]);
}

#[test]
fn stratified_depths_stay_in_their_intervals_and_pdf_samples_follow_weights() {
    let mut rng = Rng::new(4);
    let z = stratified_depths(5, 8, 1.0, 3.0, Some(&mut rng));
    let base = stratified_depths(1, 8, 1.0, 3.0, None);
    for row in z.data().chunks(8) {
        assert!(row.windows(2).all(|w| w[0] <= w[1]));
        assert!(row.iter().all(|&v| (1.0..=3.0).contains(&v)));
    }
    assert_eq!(base.data()[0], 1.0);
    assert_eq!(base.data()[7], 3.0);
    // All weight in one bin: the samples land in it.
    let bins = Tensor::from_vec(vec![0.0, 1.0, 2.0, 3.0], &[1, 4]);
    let weights = Tensor::from_vec(vec![0.0, 10.0, 0.0], &[1, 3]);
    let t = sample_pdf(&bins, &weights, &pdf_draws(1, 64, Some(&mut rng)));
    let inside = t
        .data()
        .iter()
        .filter(|&&v| (1.0..=2.0).contains(&v))
        .count();
    assert!(inside >= 60, "{inside} of 64 in the heavy bin");
    let merged = merge_sorted(&z.slice(0, 0, 1), &t);
    assert!(merged.data().windows(2).all(|w| w[0] <= w[1]));
}
