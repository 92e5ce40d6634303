use super::*;
use crate::autograd::gradcheck::check_gradients;
use serde_json::json;

fn small_encoder() -> EncoderConfig {
    EncoderConfig {
        image_size: [16, 16],
        conv_layers: 4,
        filters: 4,
        feature_dim: 6,
        mid_dim: 5,
        latent_dim: 7,
        tanh: true,
    }
}

#[test]
fn encoder_shapes_and_shared_views() {
    let cfg = EncoderConfig {
        image_size: [32, 32],
        ..EncoderConfig::default()
    };
    assert_eq!(cfg.conv_output_size(), (9, 9));
    assert_eq!(EncoderConfig::default().conv_output_size(), (57, 57)); // the reference's OUT_DIM_128[4]
    let enc = cfg.init("encoder", &mut Rng::new(0));
    let names: Vec<String> = enc.params().iter().map(|p| p.name().to_string()).collect();
    assert_eq!(names[0], "encoder.convs.0.weight");
    assert!(names.contains(&"encoder.ln.weight".to_string()));
    let g = Graph::no_grad();
    let mut rng = Rng::new(1);
    let img = rng.uniform_tensor(&[2, 3, 3, 32, 32], 0.0, 1.0);
    let pose = rng.normal_tensor(&[2, 3, 4, 4], 0.0, 1.0);
    let per_view = enc
        .encode_views(&g, &g.constant(img.clone()), &g.constant(pose.clone()))
        .unwrap();
    assert_eq!(per_view.shape(), &[2, 3, 63]);
    let z = enc.pool(&g, &per_view).unwrap();
    assert_eq!(z.shape(), &[2, 63]);
    // LayerNorm output (no tanh by default): zero mean, unit variance across dimensions.
    for row in z.value().data().chunks(63) {
        let mean = row.iter().sum::<f32>() / 63.0;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 63.0;
        assert!(
            mean.abs() < 1e-4 && (var - 1.0).abs() < 1e-3,
            "{mean} {var}"
        );
    }
    // Views share weights and the pool is a mean: permuting views leaves z unchanged.
    let perm = |t: &Tensor| Tensor::concat(&[&t.slice(1, 2, 3), &t.slice(1, 0, 2)], 1);
    let z2 = enc
        .encode(&g, &g.constant(perm(&img)), &g.constant(perm(&pose)))
        .unwrap();
    assert!(z.value().max_abs_diff(z2.value()) < 1e-5);
}

#[test]
fn encoder_gradients_match_finite_differences() {
    let enc = small_encoder().init("e", &mut Rng::new(2));
    let mut rng = Rng::new(3);
    let img = rng.uniform_tensor(&[1, 2, 3, 16, 16], 0.0, 1.0);
    let pose = rng.normal_tensor(&[1, 2, 4, 4], 0.0, 1.0);
    let check = check_gradients(
        |g, v| enc.encode(g, &v[0], &v[1]).unwrap(),
        &[img, pose],
        1e-2,
        2e-3,
        2e-2,
    );
    assert!(check.worst_ratio <= 1.0, "{check:?}");
    // And every parameter receives a gradient.
    let g = Graph::new();
    let z = enc
        .encode(
            &g,
            &g.constant(rng.uniform_tensor(&[1, 2, 3, 16, 16], 0.0, 1.0)),
            &g.constant(rng.normal_tensor(&[1, 2, 4, 4], 0.0, 1.0)),
        )
        .unwrap();
    g.backward(&z.pow(2.0).sum());
    for p in enc.params() {
        assert!(p.grad().is_some(), "{} got no gradient", p.name());
    }
}

#[test]
fn view_means_give_the_per_view_encoding_in_value_and_gradient() {
    let enc = small_encoder().init("e", &mut Rng::new(4));
    let mut rng = Rng::new(5);
    let (b, v) = (3, 3);
    let conv_width = enc.config.conv_feature_width();
    let conv = rng.uniform_tensor(&[b * v, conv_width], 0.0, 1.0);
    let pose = rng.normal_tensor(&[b * v, 16], 0.0, 1.0);
    let weights = rng.normal_tensor(&[b, enc.config.latent_dim], 0.0, 1.0);
    let run = |mean_first: bool| {
        let g = Graph::new();
        let (c, p) = (g.constant(conv.clone()), g.constant(pose.clone()));
        let z = if mean_first {
            let mean = |x: &Var, w: usize| x.reshape(&[b, v, w]).mean_axis(1, false);
            enc.layer_norm_from_view_means(&g, &mean(&c, conv_width), &mean(&p, 16))
        } else {
            enc.pool_layer_norm(&g, &enc.encode_conv_features(&g, &c, &p, b, v))
        };
        for p in enc.params() {
            p.zero_grad();
        }
        g.backward(&z.mul(&g.constant(weights.clone())).sum());
        let grads: Vec<Tensor> = enc
            .head_params()
            .iter()
            .map(|p| p.grad().unwrap())
            .collect();
        (z.value().clone(), grads)
    };
    let (z_view, g_view) = run(false);
    let (z_mean, g_mean) = run(true);
    assert!(z_view.max_abs_diff(&z_mean) < 1e-5);
    for (a, b) in g_view.iter().zip(&g_mean) {
        let scale = a.data().iter().fold(1e-6f32, |m, x| m.max(x.abs()));
        assert!(a.max_abs_diff(b) / scale < 1e-5);
    }
}

pub(crate) fn tiny_config(heads: Vec<ComponentConfig>) -> ModelConfig {
    ModelConfig {
        encoder: EncoderConfig {
            image_size: [16, 16],
            filters: 4,
            feature_dim: 8,
            mid_dim: 8,
            latent_dim: 8,
            ..EncoderConfig::default()
        }
        .spec(),
        field: FieldConfig {
            latent_dim: 8,
            width: 16,
            depth: 4,
            skips: vec![2],
            ..FieldConfig::default()
        },
        heads,
        samples: 8,
        ..ModelConfig::default()
    }
}

fn snerl_heads() -> Vec<ComponentConfig> {
    vec![
        json!({"name": "rgb"}),
        json!({"name": "semantic", "classes": 3}),
        json!({"name": "feature", "dim": 5}),
    ]
}

fn rays(r: usize, rng: &mut Rng) -> (Vec<f32>, Vec<f32>) {
    let o: Vec<f32> = (0..r).flat_map(|_| [0.0, 0.0, 3.0]).collect();
    let d: Vec<f32> = (0..r)
        .flat_map(|_| {
            let v = [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), -1.0f32];
            let n = (v[0] * v[0] + v[1] * v[1] + 1.0).sqrt();
            [v[0] / n, v[1] / n, v[2] / n]
        })
        .collect();
    (o, d)
}

#[test]
fn nerf_rl_is_snerl_minus_plugins() {
    let snerl_cfg = tiny_config(snerl_heads());
    let nerf_cfg = snerl_cfg.without_plugins();
    assert_eq!(nerf_cfg.head_names(), ["rgb"]);
    assert_eq!(nerf_cfg, tiny_config(vec![json!({"name": "rgb"})]));
    let snerl =
        SnerlModel::with_registry(&snerl_cfg, &crate::testing::registry(), &mut Rng::new(5))
            .unwrap();
    let nerf = SnerlModel::with_registry(&nerf_cfg, &crate::testing::registry(), &mut Rng::new(5))
        .unwrap();
    // Same seed: every NeRF-RL parameter is the SNeRL parameter of the same name.
    let by_name: BTreeMap<String, Param> = snerl
        .params()
        .into_iter()
        .map(|p| (p.name().to_string(), p))
        .collect();
    for p in nerf.params() {
        assert_eq!(
            by_name[p.name()].value().data(),
            p.value().data(),
            "{}",
            p.name()
        );
    }
    assert!(snerl.params().len() > nerf.params().len());
    // The RGB loss is the same computation in both.
    let mut rng = Rng::new(6);
    let (o, d) = rays(12, &mut rng);
    let images = rng.uniform_tensor(&[1, 2, 3, 16, 16], 0.0, 1.0);
    let poses = rng.normal_tensor(&[1, 2, 4, 4], 0.0, 1.0);
    let mut targets = RayTargets::new();
    targets.insert("rgb".into(), rng.uniform_tensor(&[12, 3], 0.0, 1.0));
    targets.insert(
        "semantic".into(),
        Tensor::from_vec((0..12).map(|i| (i % 3) as f32).collect(), &[12]),
    );
    targets.insert("features".into(), rng.normal_tensor(&[12, 5], 0.0, 1.0));
    let rs = RaySet {
        origins: &o,
        directions: &d,
        near: 2.0,
        far: 4.0,
    };
    let g = Graph::no_grad();
    let a = snerl
        .loss(&g, &images, &poses, &rs, &targets, None)
        .unwrap();
    let b = nerf.loss(&g, &images, &poses, &rs, &targets, None).unwrap();
    assert_eq!(a.parts["rgb"], b.parts["rgb"]);
    assert_eq!(b.parts.keys().collect::<Vec<_>>(), ["rgb", "total"]);
    let expect = a.parts["rgb"] + 0.004 * a.parts["semantic"] + 0.04 * a.parts["feature"];
    assert!((a.parts["total"] - expect).abs() < 1e-5);
}

#[test]
fn semantic_and_feature_losses_do_not_shape_the_density_and_fine_network_renders() {
    let mut cfg = tiny_config(snerl_heads());
    cfg.fine_samples = 8;
    let model =
        SnerlModel::with_registry(&cfg, &crate::testing::registry(), &mut Rng::new(7)).unwrap();
    let mut rng = Rng::new(8);
    let (o, d) = rays(6, &mut rng);
    let images = rng.uniform_tensor(&[1, 2, 3, 16, 16], 0.0, 1.0);
    let poses = rng.normal_tensor(&[1, 2, 4, 4], 0.0, 1.0);
    let rs = RaySet {
        origins: &o,
        directions: &d,
        near: 2.0,
        far: 4.0,
    };
    let g = Graph::new();
    let (zb, _) = model
        .encode(&g, &g.constant(images), &g.constant(poses))
        .unwrap();
    let z = zb.reshape(&[8]);
    let (coarse, fine) = model.render(&g, &z, &rs, Some(&mut rng)).unwrap();
    let fine = fine.unwrap();
    assert_eq!(fine.depths.shape(), &[6, 16]);
    assert_eq!(coarse.maps["semantic"].shape(), &[6, 3]);
    // Only the semantic loss: no gradient reaches the density layer.
    g.backward(
        &coarse.maps["semantic"]
            .sum()
            .add(&fine.maps["feature"].sum()),
    );
    assert!(model
        .coarse
        .field
        .density
        .weight
        .grad()
        .map_or(true, |t| t.data().iter().all(|&v| v == 0.0)));
    assert!(model.coarse.heads[1].params()[0].grad().is_some());
}

#[test]
fn renamed_encoder_copies_values_under_new_names() {
    use crate::components::Encoder;
    let cfg = EncoderConfig {
        image_size: [16, 16],
        filters: 4,
        feature_dim: 8,
        mid_dim: 8,
        latent_dim: 8,
        ..EncoderConfig::default()
    };
    let e = cfg.init("encoder", &mut Rng::new(1));
    let copy = e.renamed("critic.encoder", false);
    let tied = copy.renamed("actor.encoder", true);
    let names = |enc: &ConvEncoder| {
        enc.params()
            .iter()
            .map(|p| p.name().to_string())
            .collect::<Vec<_>>()
    };
    let expected: Vec<String> = names(&e)
        .iter()
        .map(|n| n.replacen("encoder.", "critic.encoder.", 1))
        .collect();
    assert_eq!(names(&copy), expected);
    assert!(
        names(&tied)
            .iter()
            .all(|n| n.starts_with("critic.encoder.convs.") || n.starts_with("actor.encoder.")),
        "{:?}",
        names(&tied)
    );
    assert!(tied
        .head_params()
        .iter()
        .all(|p| p.name().starts_with("actor.encoder.") && !p.name().contains("encoder.encoder")));
    for (a, b) in e.params().iter().zip(copy.params()) {
        assert_eq!(a.value().to_vec(), b.value().to_vec());
        assert!(!a.ptr_eq(&b));
    }
    assert!(tied
        .conv_params()
        .iter()
        .zip(copy.conv_params())
        .all(|(a, b)| a.ptr_eq(&b)));
}

#[test]
fn heads_of_every_kind_render_as_compositing_their_per_sample_outputs() {
    use crate::heads::declarative::{DeclarativeHeadSpec, HeadActivation};
    // rgb (per sample), semantic and feature (affine: one shared composite of the trunk
    // feature, both layers per ray), a ReLU head (hidden composited, output layer per ray),
    // a sigmoid head (per sample).
    let model_cfg = tiny_config(snerl_heads());
    let mut model =
        SnerlModel::with_registry(&model_cfg, &crate::testing::registry(), &mut Rng::new(11))
            .unwrap();
    let mut rng = Rng::new(12);
    let width = model_cfg.field.width;
    let relu = DeclarativeHeadSpec {
        input_dim: width,
        hidden: vec![4],
        ..DeclarativeHeadSpec::new("relu_tail", 2)
    };
    let sig = DeclarativeHeadSpec {
        output_activation: HeadActivation::Sigmoid,
        ..relu.clone()
    };
    let sig = DeclarativeHeadSpec {
        name: "sigmoid".into(),
        ..sig
    };
    model
        .coarse
        .heads
        .push(Box::new(relu.build(&mut rng).unwrap()));
    model
        .coarse
        .heads
        .push(Box::new(sig.build(&mut rng).unwrap()));
    let flags: Vec<(bool, bool)> = model
        .coarse
        .heads
        .iter()
        .map(|h| (h.linear_tail().is_some(), h.tail_is_input()))
        .collect();
    assert_eq!(
        flags,
        [
            (false, false),
            (true, true),
            (true, true),
            (true, false),
            (false, false)
        ]
    );

    let (o, d) = rays(5, &mut rng);
    let rs = RaySet {
        origins: &o,
        directions: &d,
        near: 2.0,
        far: 4.0,
    };
    let g = Graph::no_grad();
    let z = g.constant(rng.uniform_tensor(&[model.encoder.latent_dim()], -1.0, 1.0));
    let depths = render::stratified_depths(5, model_cfg.samples, 2.0, 4.0, None);
    let out = model
        .render_branch(
            &g,
            &model.coarse,
            &z,
            &rs.place(&depths, &crate::Device::Cpu),
        )
        .unwrap();

    let (r, s) = (5, model_cfg.samples);
    let (points, dirs) = render::sample_points(&o, &d, &depths);
    let field = model.coarse.field.forward(&g, &points, &z);
    let w = out.weights.data();
    for h in &model.coarse.heads {
        let per_sample = h
            .forward(&g, &field.feature, h.view_dependent().then_some(&dirs))
            .unwrap();
        let c = h.output_dim();
        let v = per_sample.value().data();
        let bg = if h.target_key() == "rgb" { 1.0 } else { 0.0 };
        let map = out.maps[h.name()].value().data();
        for ray in 0..r {
            let acc: f32 = (0..s).map(|i| w[ray * s + i]).sum();
            for k in 0..c {
                let expect: f32 = (0..s)
                    .map(|i| w[ray * s + i] * v[(ray * s + i) * c + k])
                    .sum::<f32>()
                    + bg * (1.0 - acc);
                let got = map[ray * c + k];
                assert!(
                    (got - expect).abs() <= 1e-5 * (1.0 + expect.abs()),
                    "head {} ray {ray} channel {k}: {got} vs {expect}",
                    h.name()
                );
            }
        }
    }
}

/// Every head is found by name in the registry: a name it does not hold, or a misspelt
/// setting of a built-in head, is an error naming it (no silent fallback).
#[test]
fn unknown_heads_and_settings_are_errors() {
    let cfg = |heads: Vec<serde_json::Value>| ModelConfig {
        heads,
        ..ModelConfig::default()
    };
    let err = |c: &ModelConfig| {
        SnerlModel::new(c, &mut Rng::new(0))
            .err()
            .expect("refused")
            .to_string()
    };
    let e = err(&cfg(vec![
        json!({"name": "rgb"}),
        json!({"name": "semantic", "classes": 3}),
    ]));
    assert!(
        e.contains("unknown field_head \"semantic\"") && e.contains("rgb"),
        "{e}"
    );
    let e = err(&cfg(vec![json!({"name": "rgb", "dir_frequncies": 2})]));
    assert!(e.contains("rgb") && e.contains("dir_frequncies"), "{e}");
    let e = err(&cfg(vec![json!({"classes": 3})]));
    assert!(e.contains("heads") && e.contains("\"name\""), "{e}");
    let mut with_aux = cfg(vec![json!({"name": "rgb"})]);
    with_aux.aux = vec![json!({"name": "self-predictive"})];
    assert!(err(&with_aux).contains("unknown aux_loss \"self-predictive\""));
}
