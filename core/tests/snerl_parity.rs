//! The full SNeRL loss (RGB + 0.004 semantic + 0.04 feature, coarse branch) and the gradient of
//! every parameter against a plain-PyTorch copy of the model on the same weights:
//! `tests/fixtures/snerl_loss.safetensors`, written by `tests/fixtures/make_snerl_fixture.py`.
//!
//! The model is built from the fixture's sizes, every parameter is set by name from the fixture
//! (a parameter the fixture lacks, or a fixture parameter the model lacks, fails the test), and
//! the step runs at the fixture's sample depths through the public pieces the model's `loss`
//! composes: `encode`, `render_branch` (field, heads, compositing), each head's `loss`.

use std::collections::BTreeSet;

use safetensors::{Dtype, SafeTensors};
use serde_json::{json, Value};
use snerl_core::components::RayTargets;
use snerl_core::field::FieldConfig;
use snerl_core::model::{EncoderConfig, ModelConfig, RaySet, SnerlModel};
use snerl_core::{Graph, Rng, Tensor};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/snerl_loss.safetensors"
);

/// `|got - want| <= RTOL * (|want| + FLOOR * max|want|)`, per tensor: 1e-4 relative, and
/// 2e-5 of the tensor's largest element for elements far below it (f32 accumulation noise
/// through the transmittance products reaches ~4e-4 relative on elements at 1% of the max).
const RTOL: f32 = 1e-4;
const FLOOR: f32 = 0.2;

/// The fixture's name of a model parameter: the fixture names head parameters by branch
/// (`coarse.heads.rgb...`); a coarse-only model's heads name theirs `heads.{name}...`.
fn fixture_name(name: &str) -> String {
    if name.starts_with("heads.") {
        format!("coarse.{name}")
    } else {
        name.to_string()
    }
}

fn tensor(st: &SafeTensors<'_>, name: &str) -> Tensor {
    let v = st
        .tensor(name)
        .unwrap_or_else(|_| panic!("fixture has no tensor `{name}`"));
    assert_eq!(v.dtype(), Dtype::F32, "fixture tensor `{name}`");
    let data = v
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    Tensor::from_vec(data, v.shape())
}

fn int_ids(st: &SafeTensors<'_>, name: &str) -> Tensor {
    let v = st
        .tensor(name)
        .unwrap_or_else(|_| panic!("fixture has no tensor `{name}`"));
    assert_eq!(v.dtype(), Dtype::I64, "fixture tensor `{name}`");
    let data = v
        .data()
        .chunks_exact(8)
        .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as f32)
        .collect();
    Tensor::from_vec(data, v.shape())
}

fn check(failures: &mut Vec<String>, what: &str, got: &Tensor, want: &Tensor) {
    if got.shape() != want.shape() {
        failures.push(format!(
            "{what}: shape {:?}, torch {:?}",
            got.shape(),
            want.shape()
        ));
        return;
    }
    let (g, w) = (got.to_vec(), want.to_vec());
    let scale = w.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let mut worst: Option<(usize, f32)> = None;
    let mut bad = 0;
    for (i, (&a, &b)) in g.iter().zip(&w).enumerate() {
        let tol = RTOL * (b.abs() + FLOOR * scale);
        let ratio = (a - b).abs() / tol.max(f32::MIN_POSITIVE);
        if !(ratio <= 1.0) {
            bad += 1;
            if worst.is_none_or(|(_, r)| ratio > r || ratio.is_nan()) {
                worst = Some((i, ratio));
            }
        }
    }
    if let Some((i, _)) = worst {
        failures.push(format!("{what}: {bad}/{} elements off, worst at {i}: got {:e}, torch {:e} (max|torch| {scale:e})", g.len(), g[i], w[i]));
    }
}

fn u(cfg: &Value, key: &str) -> usize {
    cfg[key]
        .as_u64()
        .unwrap_or_else(|| panic!("fixture config has no count `{key}`")) as usize
}

#[test]
fn snerl_loss_and_gradients_match_pytorch() {
    let bytes = std::fs::read(FIXTURE).unwrap_or_else(|e| panic!("reading {FIXTURE}: {e}"));
    let (_, meta) = SafeTensors::read_metadata(&bytes).expect("fixture header");
    let cfg: Value = serde_json::from_str(
        meta.metadata()
            .as_ref()
            .and_then(|m| m.get("snerl_parity"))
            .expect("fixture metadata has no `snerl_parity`"),
    )
    .expect("fixture metadata is not JSON");
    let st = SafeTensors::deserialize(&bytes).expect("fixture is not a safetensors file");

    let image_size = [
        cfg["image_size"][0].as_u64().unwrap() as usize,
        cfg["image_size"][1].as_u64().unwrap() as usize,
    ];
    let config = ModelConfig {
        encoder: EncoderConfig {
            image_size,
            conv_layers: u(&cfg, "conv_layers"),
            filters: u(&cfg, "filters"),
            feature_dim: u(&cfg, "feature_dim"),
            mid_dim: u(&cfg, "mid_dim"),
            latent_dim: u(&cfg, "latent_dim"),
            tanh: true,
        }
        .spec(),
        field: FieldConfig {
            pos_frequencies: u(&cfg, "pos_frequencies"),
            latent_dim: u(&cfg, "latent_dim"),
            width: u(&cfg, "width"),
            depth: u(&cfg, "depth"),
            skips: cfg["skips"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as usize)
                .collect(),
            density_bias: 0.5,
        },
        heads: vec![
            json!({"name": "rgb", "dir_frequencies": u(&cfg, "dir_frequencies")}),
            json!({"name": "semantic", "classes": u(&cfg, "classes")}),
            json!({"name": "feature", "dim": u(&cfg, "feature_channels")}),
        ],
        aux: vec![],
        samples: u(&cfg, "samples"),
        fine_samples: 0,
        perturb: false,
        white_background: cfg["white_background"].as_bool().unwrap(),
    };
    let model =
        SnerlModel::with_registry(&config, &snerl_core::testing::registry(), &mut Rng::new(0))
            .expect("model");

    // Weights by name, both ways.
    let params = model.params();
    let model_names: BTreeSet<String> = params.iter().map(|p| fixture_name(p.name())).collect();
    let fixture_names: BTreeSet<String> = cfg["param_order"]
        .as_array()
        .expect("param_order")
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    let missing: Vec<_> = model_names.difference(&fixture_names).collect();
    let extra: Vec<_> = fixture_names.difference(&model_names).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "parameters the fixture lacks: {missing:?}; fixture parameters the model lacks: {extra:?}"
    );
    for p in &params {
        p.set_value(tensor(&st, &fixture_name(p.name())));
        p.zero_grad();
    }

    // The step at the fixture's depths.
    let (v, (h, w)) = (u(&cfg, "views"), (image_size[0], image_size[1]));
    let images = tensor(&st, "in.images");
    let poses = tensor(&st, "in.poses");
    assert_eq!(images.shape(), &[1, v, 3, h, w]);
    let origins = tensor(&st, "in.origins").to_vec();
    let directions = tensor(&st, "in.directions").to_vec();
    let depths = tensor(&st, "in.depths");
    assert_eq!(depths.shape(), &[u(&cfg, "rays"), u(&cfg, "samples")]);
    let rays = RaySet {
        origins: &origins,
        directions: &directions,
        near: cfg["near"].as_f64().unwrap() as f32,
        far: cfg["far"].as_f64().unwrap() as f32,
    };
    let mut targets = RayTargets::new();
    targets.insert("rgb".into(), tensor(&st, "target.rgb"));
    targets.insert("semantic".into(), int_ids(&st, "target.semantic"));
    targets.insert("features".into(), tensor(&st, "target.features"));

    let g = Graph::new();
    let (zb, _) = model
        .encode(&g, &g.constant(images), &g.constant(poses))
        .unwrap();
    let z = zb.reshape(&[model.encoder.latent_dim()]);
    let out = model
        .render_branch(
            &g,
            &model.coarse,
            &z,
            &rays.place(&depths, &snerl_core::Device::Cpu),
        )
        .unwrap();
    let mut failures = Vec::new();
    let mut total: Option<snerl_core::Var> = None;
    for head in &model.coarse.heads {
        let l = head
            .loss(&g, &out.maps[head.name()], &targets[head.target_key()])
            .unwrap();
        check(
            &mut failures,
            &format!("loss part {}", head.name()),
            &Tensor::from_vec(vec![l.item()], &[1]),
            &tensor(&st, &format!("out.{}", head.name())),
        );
        let wl = l.mul_scalar(head.weight());
        total = Some(match total.take() {
            None => wl,
            Some(t) => t.add(&wl),
        });
    }
    let total = total.unwrap();
    check(
        &mut failures,
        "total loss",
        &Tensor::from_vec(vec![total.item()], &[1]),
        &tensor(&st, "out.loss"),
    );
    g.backward(&total);
    for p in &params {
        match p.grad() {
            Some(grad) => check(
                &mut failures,
                &format!("grad {}", p.name()),
                &grad,
                &tensor(&st, &format!("grad.{}", fixture_name(p.name()))),
            ),
            None => failures.push(format!("grad {}: none reached the parameter", p.name())),
        }
    }
    assert!(
        failures.is_empty(),
        "SNeRL vs PyTorch, {} mismatches:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
