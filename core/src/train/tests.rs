use super::*;
use crate::data::synth::{SynthDataset, SynthSpec};
use crate::field::FieldConfig;
use crate::model::EncoderConfig;
use serde_json::json;

fn dataset(name: &str, features: bool) -> (PathBuf, Dataset) {
    let dir = std::env::temp_dir().join(format!("snerl-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let spec = SynthSpec { height: 16, width: 16, features: features.then_some((4, 4, 5)), classes: 3, ..SynthSpec::default() };
    SynthDataset::new(&spec).write(&dir).unwrap();
    let ds = Dataset::open(&dir).unwrap();
    (dir, ds)
}

fn model(heads: Vec<serde_json::Value>) -> ModelConfig {
    ModelConfig {
        encoder: EncoderConfig { filters: 4, feature_dim: 8, mid_dim: 8, latent_dim: 8, ..EncoderConfig::default() },
        field: FieldConfig { latent_dim: 8, width: 32, depth: 4, skips: vec![2], ..FieldConfig::default() },
        heads,
        samples: 8,
        ..ModelConfig::default()
    }
}

fn train_cfg() -> TrainConfig {
    TrainConfig { seed: 3, rays: 64, lr: 5e-3, ..TrainConfig::default() }
}

#[test]
fn resume_reproduces_an_uninterrupted_run_bit_for_bit() {
    let (dir, _) = dataset("resume", true);
    let heads = vec![json!({"name": "rgb"}), json!({"name": "semantic", "classes": 3}), json!({"name": "feature", "dim": 5})];
    let mut cfg = model(heads);
    cfg.fine_samples = 4;
    let mut full = Trainer::new(cfg.clone(), train_cfg(), Dataset::open(&dir).unwrap()).unwrap();
    let a = full.train(6, None, 0).unwrap();

    let mut first = Trainer::new(cfg, train_cfg(), Dataset::open(&dir).unwrap()).unwrap();
    first.train(3, None, 0).unwrap();
    let ck = dir.join("ck.safetensors");
    first.save(&ck).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(&ck, Dataset::open(&dir).unwrap()).unwrap();
    assert_eq!(resumed.step_count(), 3);
    let b = resumed.train(3, None, 0).unwrap();
    for (x, y) in a[3..].iter().zip(&b) {
        assert_eq!(x.step, y.step);
        assert_eq!(x.losses, y.losses, "step {}", x.step);
    }
    for (p, q) in full.model.params().iter().zip(resumed.model.params()) {
        assert_eq!(p.name(), q.name());
        assert!(p.value().data().iter().zip(q.value().data()).all(|(a, b)| a.to_bits() == b.to_bits()), "{}", p.name());
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_short_run_lowers_the_loss_and_logs_every_step() {
    let (dir, _) = dataset("short", false);
    let mut t = Trainer::new(model(vec![json!({"name": "rgb"})]), TrainConfig { rays: 128, ..train_cfg() }, Dataset::open(&dir).unwrap()).unwrap();
    let log = dir.join("run/log.jsonl");
    let stats = t.train(60, Some(&log), 0).unwrap();
    let mean = |s: &[StepStats]| s.iter().map(|s| s.losses["rgb"]).sum::<f32>() / s.len() as f32;
    let (early, late) = (mean(&stats[..10]), mean(&stats[50..]));
    assert!(late < 0.7 * early, "rgb loss {early} -> {late}");
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(text.lines().count(), 60);
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["step"], 60);
    assert!(last["loss/rgb"].is_number() && last["rays_per_s"].is_number() && last["psnr"].is_number());
    // A whole-view render has every head and the depth.
    let maps = t.render_view(0, 1, 100).unwrap();
    assert_eq!(maps["rgb"].shape(), &[256, 3]);
    assert_eq!(maps["depth"].shape(), &[256]);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn same_seed_same_run_and_missing_targets_are_clear_errors() {
    let (dir, _) = dataset("seed", false);
    let run = |seed| {
        let mut t = Trainer::new(model(vec![json!({"name": "rgb"})]), TrainConfig { seed, ..train_cfg() }, Dataset::open(&dir).unwrap()).unwrap();
        t.train(2, None, 0).unwrap().last().unwrap().losses["total"]
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
    let mut t = Trainer::new(model(vec![json!({"name": "rgb"}), json!({"name": "feature", "dim": 5})]), train_cfg(), Dataset::open(&dir).unwrap()).unwrap();
    let e = t.step().err().unwrap().to_string();
    assert!(e.contains("feature") && e.contains("features"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}
