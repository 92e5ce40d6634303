use super::*;
use crate::data::synth::{SynthDataset, SynthSpec};
use crate::field::FieldConfig;
use crate::model::EncoderConfig;
use serde_json::json;

fn dataset(name: &str, features: bool) -> (PathBuf, Dataset) {
    let dir = std::env::temp_dir().join(format!("snerl-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let spec = SynthSpec {
        height: 16,
        width: 16,
        features: features.then_some((4, 4, 5)),
        classes: 3,
        ..SynthSpec::default()
    };
    SynthDataset::new(&spec).write(&dir).unwrap();
    let ds = Dataset::open(&dir).unwrap();
    (dir, ds)
}

/// A fresh run whose components come from the test registry (built-ins plus SNeRL's
/// semantic and feature heads).
fn trainer(model: ModelConfig, config: TrainConfig, dataset: Dataset) -> Result<Trainer> {
    Trainer::with_registry(model, config, dataset, &crate::testing::registry())
}

fn model(heads: Vec<serde_json::Value>) -> ModelConfig {
    ModelConfig {
        encoder: EncoderConfig {
            filters: 4,
            feature_dim: 8,
            mid_dim: 8,
            latent_dim: 8,
            ..EncoderConfig::default()
        }
        .spec(),
        field: FieldConfig {
            latent_dim: 8,
            width: 32,
            depth: 4,
            skips: vec![2],
            ..FieldConfig::default()
        },
        heads,
        samples: 8,
        ..ModelConfig::default()
    }
}

fn train_cfg() -> TrainConfig {
    TrainConfig {
        seed: 3,
        rays: 64,
        lr: 5e-3,
        ..TrainConfig::default()
    }
}

#[test]
fn resume_reproduces_an_uninterrupted_run_bit_for_bit() {
    let (dir, _) = dataset("resume", true);
    let heads = vec![
        json!({"name": "rgb"}),
        json!({"name": "semantic", "classes": 3}),
        json!({"name": "feature", "dim": 5}),
    ];
    let mut cfg = model(heads);
    cfg.fine_samples = 4;
    let mut full = trainer(cfg.clone(), train_cfg(), Dataset::open(&dir).unwrap()).unwrap();
    let a = full.train(6, None, 0).unwrap();

    let mut first = trainer(cfg, train_cfg(), Dataset::open(&dir).unwrap()).unwrap();
    first.train(3, None, 0).unwrap();
    let ck = dir.join("ck.safetensors");
    first.save(&ck).unwrap();
    drop(first);
    let mut resumed = Trainer::resume_with_registry(
        &ck,
        Dataset::open(&dir).unwrap(),
        &crate::testing::registry(),
    )
    .unwrap();
    assert_eq!(resumed.step_count(), 3);
    let b = resumed.train(3, None, 0).unwrap();
    for (x, y) in a[3..].iter().zip(&b) {
        assert_eq!(x.step, y.step);
        assert_eq!(x.losses, y.losses, "step {}", x.step);
    }
    for (p, q) in full.model.params().iter().zip(resumed.model.params()) {
        assert_eq!(p.name(), q.name());
        assert!(
            p.value()
                .data()
                .iter()
                .zip(q.value().data())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{}",
            p.name()
        );
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_short_run_lowers_the_loss_and_logs_every_step() {
    let (dir, _) = dataset("short", false);
    let mut t = trainer(
        model(vec![json!({"name": "rgb"})]),
        TrainConfig {
            rays: 128,
            ..train_cfg()
        },
        Dataset::open(&dir).unwrap(),
    )
    .unwrap();
    let log = dir.join("run/log.jsonl");
    let stats = t.train(60, Some(&log), 0).unwrap();
    let mean = |s: &[StepStats]| s.iter().map(|s| s.losses["rgb"]).sum::<f32>() / s.len() as f32;
    let (early, late) = (mean(&stats[..10]), mean(&stats[50..]));
    assert!(late < 0.7 * early, "rgb loss {early} -> {late}");
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(text.lines().count(), 60);
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["step"], 60);
    assert!(
        last["loss/rgb"].is_number() && last["rays_per_s"].is_number() && last["psnr"].is_number()
    );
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
        let mut t = trainer(
            model(vec![json!({"name": "rgb"})]),
            TrainConfig {
                seed,
                ..train_cfg()
            },
            Dataset::open(&dir).unwrap(),
        )
        .unwrap();
        t.train(2, None, 0).unwrap().last().unwrap().losses["total"]
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
    // A head whose target the dataset lacks is refused before the first step.
    let e = trainer(
        model(vec![
            json!({"name": "rgb"}),
            json!({"name": "feature", "dim": 5}),
        ]),
        train_cfg(),
        Dataset::open(&dir).unwrap(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("head feature trains on \"features\"") && e.contains("no teacher features"),
        "{e}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn teacher_features_are_read_bilinearly_at_the_pixel() {
    // 2 x 3 grid, 2 channels: channel 0 = 10 * gy + gx, channel 1 = -gx.
    let (gh, gw, c) = (2usize, 3usize, 2usize);
    let mut grid = Vec::new();
    for gy in 0..gh {
        for gx in 0..gw {
            grid.extend_from_slice(&[10.0 * gy as f32 + gx as f32, -(gx as f32)]);
        }
    }
    // Image 4 x 6 (scale 2): gx = (u + 0.5) / 2 - 0.5, gy = (v + 0.5) / 2 - 0.5, clamped.
    let at = |u: usize, v: usize| {
        let mut out = Vec::new();
        bilinear_feature(&grid, (gh, gw, c), (4, 6), (u, v), &mut out);
        out
    };
    assert_eq!(at(0, 0), vec![0.0, 0.0]); // clamped corner
    assert_eq!(at(1, 0), vec![0.25, -0.25]); // gx 0.25, gy clamped 0
    assert_eq!(at(2, 1), vec![0.75 + 2.5, -0.75]); // gx 0.75, gy 0.25
    assert_eq!(at(5, 3), vec![12.0, -2.0]); // clamped far corner
    assert_eq!(at(3, 2), vec![1.25 + 7.5, -1.25]); // gx 1.25, gy 0.75
                                                   // Same grid as the image size: the cells themselves.
    let mut out = Vec::new();
    bilinear_feature(&grid, (gh, gw, c), (2, 3), (2, 1), &mut out);
    assert_eq!(out, vec![12.0, -2.0]);
}

#[test]
fn batch_targets_interpolate_the_datasets_feature_grid() {
    let (dir, ds) = dataset("bilinear", true); // 16 x 16 image, 4 x 4 x 5 grid
    let mut rng = Rng::new(1);
    let sampler = RaySampler::new(SamplerConfig {
        rays: 32,
        input_views: None,
        target: TargetView::Any,
        centre_crop: None,
        with_replacement: false,
    });
    sampler.check(&ds).unwrap();
    let batch = sampler.sample(&ds, &mut rng).unwrap();
    let keys = ["rgb", "features"].map(String::from).into();
    let t = TargetSources::builtin()
        .targets(&ds, &batch, &keys)
        .unwrap();
    assert_eq!(t["rgb"].shape(), &[32, 3]);
    let feats = ds
        .scene(batch.scene)
        .unwrap()
        .features_f32(batch.target_view)
        .unwrap()
        .unwrap();
    let got = t["features"].data();
    for (i, &p) in batch.pixel_index.iter().enumerate() {
        let (v, u) = (p as usize / 16, p as usize % 16);
        let (gx, gy) = (
            ((u as f32 + 0.5) / 4.0 - 0.5).clamp(0.0, 3.0),
            ((v as f32 + 0.5) / 4.0 - 0.5).clamp(0.0, 3.0),
        );
        let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(3), (y0 + 1).min(3));
        let (fx, fy) = (gx - x0 as f32, gy - y0 as f32);
        for k in 0..5 {
            let f = |y: usize, x: usize| feats[(y * 4 + x) * 5 + k];
            let want = (f(y0, x0) * (1.0 - fx) + f(y0, x1) * fx) * (1.0 - fy)
                + (f(y1, x0) * (1.0 - fx) + f(y1, x1) * fx) * fy;
            assert!(
                (got[i * 5 + k] - want).abs() < 1e-5,
                "pixel ({u}, {v}) channel {k}: {} vs {want}",
                got[i * 5 + k]
            );
        }
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_fine_network_with_registry_heads_prefixes_their_parameters_and_trains_them() {
    use crate::registry::{DeclarativeHeadSpec, Registry};
    let (dir, _) = dataset("fine-plugins", false);
    let mut reg = Registry::with_builtins();
    let spec = json!({"name": "sem2", "input_dim": 32, "hidden": [8], "output_dim": 3, "loss": "cross-entropy", "target_key": "semantic"});
    reg.register_declarative_head(DeclarativeHeadSpec::from_config(&spec, "test").unwrap())
        .unwrap();
    let mut cfg = model(vec![json!({"name": "rgb"}), json!({"name": "sem2"})]);
    cfg.fine_samples = 4;
    let mut t =
        Trainer::with_registry(cfg.clone(), train_cfg(), Dataset::open(&dir).unwrap(), &reg)
            .unwrap();
    let names: Vec<String> = t
        .model
        .params()
        .iter()
        .map(|p| p.name().to_string())
        .collect();
    let unique: std::collections::BTreeSet<&String> = names.iter().collect();
    assert_eq!(unique.len(), names.len(), "{names:?}");
    assert!(
        names.contains(&"coarse.heads.sem2.layers.0.weight".to_string())
            && names.contains(&"fine.heads.sem2.layers.0.weight".to_string()),
        "{names:?}"
    );
    let before: Vec<Tensor> = t.model.params().iter().map(|p| p.value()).collect();
    let stats = t.train(2, None, 0).unwrap();
    assert!(stats[1].losses["sem2"].is_finite() && stats[1].losses["sem2_coarse"].is_finite());
    for (p, b) in t.model.params().iter().zip(&before) {
        if p.name().contains("sem2") {
            assert_ne!(p.value().data(), b.data(), "{} did not train", p.name());
        }
    }
    // Saved under the prefixed names, and a resumed run loads them back.
    let ck = dir.join("ck.safetensors");
    t.save(&ck).unwrap();
    let r = Trainer::resume_with_registry(&ck, Dataset::open(&dir).unwrap(), &reg).unwrap();
    for (p, q) in t.model.params().iter().zip(r.model.params()) {
        assert_eq!(p.name(), q.name());
        assert_eq!(p.value().data(), q.value().data(), "{}", p.name());
    }
    // Without a fine network the names stay as the head gives them.
    cfg.fine_samples = 0;
    let t0 = Trainer::with_registry(cfg, train_cfg(), Dataset::open(&dir).unwrap(), &reg).unwrap();
    assert!(t0
        .model
        .params()
        .iter()
        .any(|p| p.name() == "heads.sem2.layers.0.weight"));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_first_steps_draw_rays_from_the_centre_crop_only() {
    let (dir, ds) = dataset("precrop", false);
    let cfg = TrainConfig {
        precrop_steps: 2,
        ..train_cfg()
    };
    let mut t = trainer(model(vec![json!({"name": "rgb"})]), cfg, ds).unwrap();
    // Which pixels the sampler of each step draws: the step's own generator, as step_on.
    let drawn = |t: &mut Trainer| -> Vec<u32> {
        let mut rng = Rng::new(t.config.seed).fork(STEP_STREAM + t.step);
        let mut s = t.sampler.clone();
        s.set_centre_crop((t.step < t.config.precrop_steps).then_some(t.config.precrop_fraction));
        s.sample(t.scenes.as_ref(), &mut rng).unwrap().pixel_index
    };
    let inside = |p: &u32| {
        let (v, u) = (*p as usize / 16, *p as usize % 16);
        (4..12).contains(&v) && (4..12).contains(&u)
    };
    for step in 0..4 {
        let pixels = drawn(&mut t);
        t.step().unwrap();
        assert_eq!(
            t.sampler.config.centre_crop,
            (step < 2).then_some(0.5),
            "step {step}"
        );
        let all_inside = pixels.iter().all(inside);
        assert_eq!(
            all_inside,
            step < 2,
            "step {step}: rays inside the crop only"
        );
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_encoder_can_learn_at_a_fraction_of_the_rate() {
    let (dir, ds) = dataset("encoder-lr", false);
    let cfg = TrainConfig {
        encoder_lr_scale: 0.2,
        ..train_cfg()
    };
    let mut t = trainer(model(vec![json!({"name": "rgb"})]), cfg.clone(), ds).unwrap();
    let before: Vec<(String, Vec<f32>)> = t
        .model
        .params()
        .iter()
        .map(|p| (p.name().to_string(), p.value().to_vec()))
        .collect();
    t.step().unwrap();
    // Adam's first step moves every parameter with a gradient by about its group's rate.
    let largest_move = |encoder: bool| -> f32 {
        t.model
            .params()
            .iter()
            .zip(&before)
            .filter(|(p, _)| p.name().starts_with("encoder.") == encoder)
            .flat_map(|(p, (_, b))| {
                p.value()
                    .to_vec()
                    .into_iter()
                    .zip(b.clone())
                    .map(|(x, y)| (x - y).abs())
            })
            .fold(0.0, f32::max)
    };
    let (enc, field) = (largest_move(true), largest_move(false));
    assert!(
        (enc - cfg.lr * 0.2).abs() < 0.01 * cfg.lr,
        "encoder moved {enc}"
    );
    assert!(
        (field - cfg.lr).abs() < 0.01 * cfg.lr,
        "field moved {field}"
    );
    let (dir2, ds2) = dataset("encoder-lr-bad", false);
    let bad = TrainConfig {
        encoder_lr_scale: 0.0,
        ..train_cfg()
    };
    let e = trainer(model(vec![json!({"name": "rgb"})]), bad, ds2)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("encoder_lr_scale"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(dir2).unwrap();
}

/// A target source a head brings: a `depth` head (declared, not built in) trains through the
/// trainer on per-ray targets from its own source; without the source, the step names what
/// is missing.
#[test]
fn a_head_trains_on_targets_from_its_own_source() {
    use crate::data::RayBatch;
    use crate::registry::DeclarativeHeadSpec;

    /// Each ray's target: its pixel row, scaled to [0, 1] (a stand-in for a depth map).
    struct RowTarget;
    impl TargetSource for RowTarget {
        fn key(&self) -> &str {
            "depth"
        }
        fn targets(&self, ds: &dyn SceneSource, batch: &RayBatch) -> Result<Tensor> {
            let (h, w) = ds.image_size();
            let rows = batch
                .pixel_index
                .iter()
                .map(|&p| (p as usize / w) as f32 / h as f32)
                .collect();
            Ok(Tensor::from_vec(rows, &[batch.len()]))
        }
    }

    let (dir, ds) = dataset("depth-source", false);
    let mut reg = crate::testing::registry();
    let spec = DeclarativeHeadSpec {
        hidden: vec![16],
        output_activation: crate::registry::HeadActivation::Sigmoid,
        ..DeclarativeHeadSpec::new("depth", 1)
    };
    reg.register_declarative_head(spec).unwrap();
    let cfg = || model(vec![json!({"name": "rgb"}), json!({"name": "depth"})]);
    let train = TrainConfig {
        lr: 3e-3,
        precrop_steps: 0,
        ..train_cfg()
    };
    let mut t = Trainer::with_registry(cfg(), train.clone(), ds, &reg).unwrap();
    let e = t.step().err().unwrap().to_string();
    assert!(
        e.contains("\"depth\"") && e.contains("add_target_source"),
        "{e}"
    );
    t.add_target_source(Box::new(RowTarget)).unwrap();
    assert!(
        t.add_target_source(Box::new(RowTarget)).is_err(),
        "one source per key"
    );
    let losses: Vec<f32> = t
        .train(60, None, 0)
        .unwrap()
        .iter()
        .map(|s| s.losses["depth"])
        .collect();
    let (first, last) = (
        losses[..10].iter().sum::<f32>() / 10.0,
        losses[50..].iter().sum::<f32>() / 10.0,
    );
    assert!(last < 0.5 * first, "depth loss {first} -> {last}");
    let _ = std::fs::remove_dir_all(dir);
}

/// A source that owns copies of a dataset's views, as a front end's decoded frames are.
struct CopiedScenes(Dataset);

impl SceneSource for CopiedScenes {
    fn name(&self) -> String {
        "copied".into()
    }
    fn num_scenes(&self) -> usize {
        self.0.num_scenes()
    }
    fn num_views(&self) -> usize {
        self.0.num_views()
    }
    fn image_size(&self) -> (usize, usize) {
        self.0.image_size()
    }
    fn near(&self) -> f32 {
        self.0.near()
    }
    fn far(&self) -> f32 {
        self.0.far()
    }
    fn has_semantic(&self) -> bool {
        self.0.has_semantic()
    }
    fn features_shape(&self) -> Option<(usize, usize, usize)> {
        self.0.features_shape()
    }
    fn view(&self, scene: usize, view: usize) -> Result<crate::data::SourceView<'_>> {
        use std::borrow::Cow;
        let v = SceneSource::view(&self.0, scene, view)?;
        Ok(crate::data::SourceView {
            rgb: Cow::Owned(v.rgb.into_owned()),
            semantic: v.semantic.map(|s| Cow::Owned(s.into_owned())),
            features: v.features.map(|f| Cow::Owned(f.into_owned())),
            camera: v.camera,
        })
    }
}

#[test]
fn any_scene_source_trains_as_the_dataset_it_copies() {
    let (dir, _) = dataset("source", true);
    let heads = vec![
        json!({"name": "rgb"}),
        json!({"name": "semantic", "classes": 3}),
        json!({"name": "feature", "dim": 5}),
    ];
    let reg = crate::testing::registry();
    let mut on_dataset = trainer(
        model(heads.clone()),
        train_cfg(),
        Dataset::open(&dir).unwrap(),
    )
    .unwrap();
    let copied = Box::new(CopiedScenes(Dataset::open(&dir).unwrap()));
    let mut on_source = Trainer::with_source(model(heads), train_cfg(), copied, &reg).unwrap();
    let (a, b) = (
        on_dataset.train(4, None, 0).unwrap(),
        on_source.train(4, None, 0).unwrap(),
    );
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.losses, y.losses, "step {}", x.step);
    }
    // The checkpoint names the source; a resumed run continues on a source too.
    let ck = dir.join("source.safetensors");
    on_source.save(&ck).unwrap();
    let meta = crate::checkpoint::Checkpoint::load(&ck)
        .unwrap()
        .metadata()
        .clone();
    assert_eq!(meta["dataset"], "copied");
    let copied = Box::new(CopiedScenes(Dataset::open(&dir).unwrap()));
    let mut resumed = Trainer::resume_with_source(&ck, copied, &reg).unwrap();
    assert_eq!(resumed.step_count(), 4);
    assert_eq!(
        resumed.train(1, None, 0).unwrap()[0].losses,
        on_dataset.train(1, None, 0).unwrap()[0].losses
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// Pretraining steps on the wgpu backend (lavapipe on machines without a GPU) equal the
/// CPU's: every loss of every step within 1e-4 relative, and the parameters after them.
/// The model has every part a SNeRL step uses: the multi-view conv encoder, the NeRF trunk
/// with a skip, RGB (view-dependent, white background), semantic (cross-entropy) and feature
/// heads, a fine branch (hierarchical sampling on the device), Adam with two groups and the
/// centre crop. A step reads back only the losses it logs.
#[cfg(feature = "wgpu")]
#[test]
fn pretraining_steps_on_wgpu_equal_the_cpu() {
    use crate::backend::wgpu::WgpuDevice;
    let wgpu = WgpuDevice::new().unwrap_or_else(|e| panic!("{e}"));
    let (mut created_before_last_step, mut uniforms_before_last_step) = (0, 0);
    let mut metadata_before_last_step = 0;
    let (dir, cpu, gpu) = steps_on_wgpu_equal_the_cpu("wgpu", &wgpu, 4, |step| {
        if step == 3 {
            created_before_last_step = wgpu.pool_stats().created;
            uniforms_before_last_step = wgpu.uniforms_created();
            metadata_before_last_step = wgpu.metadata_created();
        }
    });
    // Step 3 repeats step 2's shapes (both after the crop): every buffer it needs is reused,
    // and so are the kernels' parameters but Adam's, whose step sizes change every step (one
    // uniform per parameter tensor), and their shape metadata (~80 buffers a step) but one.
    let stats = wgpu.pool_stats();
    assert_eq!(stats.created, created_before_last_step, "{stats:?}");
    assert!(stats.reused > 100, "{stats:?}");
    let new_uniforms = wgpu.uniforms_created() - uniforms_before_last_step;
    assert!(
        new_uniforms <= gpu.model.params().len() as u64,
        "step 3 made {new_uniforms} uniform buffers for {} parameters",
        gpu.model.params().len()
    );
    let new_metadata = wgpu.metadata_created() - metadata_before_last_step;
    assert!(
        new_metadata <= 1,
        "step 3 made {new_metadata} metadata buffers"
    );
    assert_same_parameters(&cpu, &gpu);
    // Checkpoints come from the host: a GPU run resumes on the CPU.
    let ck = dir.join("wgpu.safetensors");
    gpu.save(&ck).unwrap();
    let resumed = Trainer::resume_with_registry(
        &ck,
        Dataset::open(&dir).unwrap(),
        &crate::testing::registry(),
    )
    .unwrap();
    assert_eq!(resumed.step_count(), 4);
    // A step reads back only the losses it logs: the fine samples are placed on the device.
    let mut gpu = gpu;
    let reads_before = wgpu.reads();
    let stats = gpu.step().unwrap();
    let reads = wgpu.reads() - reads_before;
    assert_eq!(
        reads,
        stats.losses.len() as u64,
        "{:?}",
        stats.losses.keys()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `steps` pretraining steps (SNeRL's three heads, a fine network, the centre crop for the
/// first two) on `wgpu` with poisoned outputs and on the CPU give the same losses within 1e-4
/// (`before_step(step)` runs before each); returns the dataset directory and both trainers.
#[cfg(feature = "wgpu")]
fn steps_on_wgpu_equal_the_cpu(
    name: &str,
    wgpu: &crate::backend::wgpu::WgpuDevice,
    steps: usize,
    mut before_step: impl FnMut(usize),
) -> (PathBuf, Trainer, Trainer) {
    let (dir, _) = dataset(name, true);
    let heads = vec![
        json!({"name": "rgb"}),
        json!({"name": "semantic", "classes": 3}),
        json!({"name": "feature", "dim": 5}),
    ];
    let mut cfg = model(heads);
    cfg.fine_samples = 4;
    let config = TrainConfig {
        precrop_steps: 2,
        ..train_cfg()
    };
    let mut cpu = trainer(cfg.clone(), config.clone(), Dataset::open(&dir).unwrap()).unwrap();
    let mut gpu = trainer(cfg, config, Dataset::open(&dir).unwrap()).unwrap();
    // Every element of every kernel's output is written (unwritten ones would be NaN).
    wgpu.set_poison_outputs(true);
    let device = crate::Device::Wgpu(wgpu.clone());
    gpu.to_device(&device);
    assert_eq!(gpu.model.device(), device);
    for step in 0..steps {
        before_step(step);
        let (a, b) = (cpu.step().unwrap(), gpu.step().unwrap());
        assert_eq!(
            a.losses.keys().collect::<Vec<_>>(),
            b.losses.keys().collect::<Vec<_>>()
        );
        for (name, want) in &a.losses {
            let got = b.losses[name];
            assert!(
                (got - want).abs() <= 1e-4 * want.abs().max(1e-3),
                "step {step} loss {name}: wgpu {got} vs cpu {want}"
            );
        }
    }
    (dir, cpu, gpu)
}

/// The parameters of `gpu` equal those of `cpu` within 1e-4 of each tensor's scale.
#[cfg(feature = "wgpu")]
fn assert_same_parameters(cpu: &Trainer, gpu: &Trainer) {
    for (p, q) in cpu.model.params().iter().zip(gpu.model.params()) {
        let (want, got) = (p.value(), q.value().to_device(&crate::Device::Cpu));
        let scale = want.data().iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        assert!(
            got.max_abs_diff(&want) <= 1e-4 * scale,
            "parameter {}: differs by {} (scale {scale})",
            p.name(),
            got.max_abs_diff(&want)
        );
    }
}

#[cfg(feature = "wgpu")]
#[test]
fn pretraining_steps_on_bindings_smaller_than_their_tensors_equal_the_cpu() {
    use crate::backend::wgpu::WgpuDevice;
    // 2,048-f32 bindings: the rays' activations, the field's products and the batch's images
    // exceed them, so their ops run in parts (backend/wgpu/split.rs).
    let wgpu = WgpuDevice::new_with_limits(|l| l.max_storage_buffer_binding_size = 2048 * 4)
        .unwrap_or_else(|e| panic!("{e}"));
    let (dir, cpu, gpu) = steps_on_wgpu_equal_the_cpu("wgpu-split", &wgpu, 3, |_| {});
    assert_same_parameters(&cpu, &gpu);
    let _ = std::fs::remove_dir_all(&dir);
}
