//! Integration tests of the dataset reader, validation and ray sampler on generated datasets.
//! Everything sits in `mod data` so that `cargo test -p snerl-core data` selects it.

mod data {
    use std::path::{Path, PathBuf};
    use std::sync::atomic::{AtomicUsize, Ordering};

    use serde_json::{json, Value};
    use snerl_core::data::synth::{
        synth_camera, synth_class, synth_rgb, RawTensor, SynthDataset, SynthSpec,
    };
    use snerl_core::data::*;

    /// A fresh directory under the system temp dir, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> TempDir {
            static N: AtomicUsize = AtomicUsize::new(0);
            let p = std::env::temp_dir().join(format!(
                "snerl-data-{}-{}-{tag}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            TempDir(p)
        }
        fn path(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn spec() -> SynthSpec {
        SynthSpec {
            features: Some((2, 3, 4)),
            ..SynthSpec::default()
        }
    }

    /// Writes `ds` and opens it.
    fn write_open(ds: &SynthDataset, tag: &str) -> (TempDir, snerl_core::Result<Dataset>) {
        let dir = TempDir::new(tag);
        ds.write(dir.path()).unwrap();
        let opened = Dataset::open(dir.path());
        (dir, opened)
    }

    /// Writes `ds` and validates it ([`check_dir`]); asserts that nothing the report finds
    /// gets through [`Dataset::open`] and [`Dataset::scene`]: opening fails with the first
    /// problem, or (a bulk-content problem) every scene of that problem's shard is refused.
    fn report_of(ds: &SynthDataset, tag: &str) -> (TempDir, Report) {
        let dir = TempDir::new(tag);
        ds.write(dir.path()).unwrap();
        let report = check_dir(dir.path());
        assert_refused(dir.path(), &report);
        (dir, report)
    }

    fn assert_refused(dir: &Path, report: &Report) {
        let Some(first) = report.problems.first() else {
            return;
        };
        match Dataset::open(dir) {
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains(&first.what()) && e.contains(&first.message),
                    "{e} vs {first}"
                );
            }
            Ok(ds) => {
                let shard = ds
                    .shards()
                    .iter()
                    .position(|s| s.path() == first.path)
                    .unwrap();
                for g in ds.shard_starts()[shard]..ds.shard_starts()[shard + 1] {
                    let e = ds
                        .scene(g)
                        .err()
                        .expect("a scene of a corrupt shard")
                        .to_string();
                    assert!(e.contains(&first.message), "{e} vs {first}");
                }
            }
        }
    }

    fn open_err(ds: &SynthDataset, tag: &str) -> String {
        let (_dir, r) = write_open(ds, tag);
        r.expect_err("open should fail").to_string()
    }

    fn edit_meta(dir: &Path, f: impl FnOnce(&mut Value)) {
        let p = dir.join("meta.json");
        let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    }

    /// The reader can be shared across threads (data loaders, Python bindings).
    #[test]
    fn dataset_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Dataset>();
        check::<RaySampler>();
        check::<RayBatch>();
    }

    const SHARD1: &str = "shards/episode-00001.safetensors";

    // ---------------------------------------------------------------- open and accessors

    #[test]
    fn open_valid_dataset_and_read_every_accessor() {
        let sp = spec();
        let (dir, ds) = write_open(&SynthDataset::new(&sp), "valid");
        let ds = ds.unwrap();
        assert_eq!(ds.dir(), dir.path());
        assert_eq!(ds.num_scenes(), 6);
        assert_eq!(ds.num_views(), 3);
        assert_eq!(ds.image_size(), (8, 10));
        assert_eq!((ds.height(), ds.width()), (8, 10));
        assert_eq!(ds.num_classes(), 4);
        assert_eq!(ds.classes()[0], "background");
        assert_eq!((ds.near(), ds.far()), (0.05, 2.5));
        assert_eq!((ds.state_dim(), ds.action_dim()), (5, 4));
        assert!(ds.has_semantic() && ds.has_features());
        assert_eq!(ds.features_shape(), Some((2, 3, 4)));
        assert_eq!(ds.shard_starts(), &[0, 3, 6]);
        assert_eq!(ds.meta().task.as_deref(), Some("synthetic"));

        for g in 0..6 {
            let loc = ds.locate(g).unwrap();
            assert_eq!((loc.shard, loc.local), (g / 3, g % 3));
            let sc = ds.scene(g).unwrap();
            assert_eq!(sc.index(), g);
            assert_eq!(sc.episode().unwrap(), (g / 3) as i32);
            assert_eq!(sc.step().unwrap(), (g % 3) as i32);
            assert_eq!(sc.state().unwrap().len(), 5);
            assert_eq!(sc.action().unwrap().len(), 4);
            assert_eq!(sc.reward().unwrap(), (g % 3) as f32 * 0.5);
            assert_eq!(sc.success().unwrap(), g % 3 == 2);
            for v in 0..3 {
                let rgb = ds.rgb(g, v).unwrap();
                assert_eq!(rgb.len(), 8 * 10 * 3);
                assert_eq!(&rgb[(5 * 10 + 7) * 3..][..3], &synth_rgb(&sp, g, v, 7, 5));
                let sem = ds.semantic(g, v).unwrap().unwrap();
                assert_eq!(sem.len(), 80);
                assert_eq!(sem[3 * 10 + 4], synth_class(&sp, g, v, 4, 3));
                let (m, k) = synth_camera(&sp, g, v);
                assert_eq!(ds.cam_to_world(g, v).unwrap(), m);
                assert_eq!(ds.intrinsics(g, v).unwrap(), k);
                assert_eq!(ds.features(g, v).unwrap().unwrap().len(), 2 * 3 * 4);
                assert_eq!(sc.features_f32(v).unwrap().unwrap().len(), 24);
            }
        }
        let imgs = ds.images_f32(4, &[2, 0]).unwrap();
        assert_eq!(imgs.len(), 2 * 80 * 3);
        assert_eq!(imgs[0], ds.rgb(4, 2).unwrap()[0] as f32 / 255.0);
        assert_eq!(imgs[240 + 5], ds.rgb(4, 0).unwrap()[5] as f32 / 255.0);

        // Out-of-range indices are errors, not panics.
        assert!(ds
            .scene(6)
            .unwrap_err()
            .to_string()
            .contains("scene index 6 out of range"));
        assert!(ds
            .rgb(0, 3)
            .unwrap_err()
            .to_string()
            .contains("view index 3 out of range"));
        assert!(ds.ray(0, 0, 10, 0).is_err());

        // Typed views straight from the shard.
        let shard = &ds.shards()[1];
        assert_eq!(shard.info("rgb").unwrap().shape, vec![3, 3, 8, 10, 3]);
        assert_eq!(
            shard.metadata().get("episode").map(String::as_str),
            Some("1")
        );
        assert_eq!(shard.i32("episode").unwrap(), &[1, 1, 1]);
        assert!(shard
            .f32("rgb")
            .unwrap_err()
            .to_string()
            .contains("expected dtype F32, found U8"));

        let report = ds.validate();
        assert!(report.is_ok(), "{report}");
        assert_eq!((report.shards_checked, report.scenes_checked), (2, 6));
        report.into_result().unwrap();
    }

    #[test]
    fn without_semantics_or_features() {
        let sp = SynthSpec {
            classes: 0,
            features: None,
            ..SynthSpec::default()
        };
        let (_dir, ds) = write_open(&SynthDataset::new(&sp), "plain");
        let ds = ds.unwrap();
        assert!(!ds.has_semantic() && !ds.has_features());
        assert_eq!(ds.semantic(0, 0).unwrap(), None);
        assert_eq!(ds.features(0, 0).unwrap(), None);
        assert!(ds.validate().is_ok());
    }

    #[test]
    fn unlisted_shards_are_ignored() {
        let mut sd = SynthDataset::new(&spec());
        // Meta lists only the first shard, as after an interrupted collection.
        sd.meta["shards"].as_array_mut().unwrap().truncate(1);
        let (dir, ds) = write_open(&sd, "unlisted");
        std::fs::write(
            dir.path().join("shards/episode-00002.safetensors.tmp"),
            b"partial",
        )
        .unwrap();
        let ds = ds.unwrap();
        assert_eq!(ds.num_scenes(), 3);
        assert!(ds.validate().is_ok());
    }

    // ---------------------------------------------------------------- structural errors (open)

    #[test]
    fn missing_tensor_is_named() {
        let mut sd = SynthDataset::new(&spec());
        sd.shards[1].tensors.remove("intrinsics");
        let e = open_err(&sd, "missing");
        assert!(
            e.contains(SHARD1) && e.contains("intrinsics: tensor is missing"),
            "{e}"
        );
        assert!(e.contains("F32 [3, 3, 3, 3]"), "{e}");
    }

    #[test]
    fn wrong_dtype_is_named() {
        let mut sd = SynthDataset::new(&spec());
        let t = sd.tensor_mut(0, "state");
        let vals = t.to_f32_values();
        *t = RawTensor {
            dtype: Dtype::F64,
            shape: t.shape.clone(),
            data: vals
                .iter()
                .flat_map(|&x| (x as f64).to_le_bytes())
                .collect(),
        };
        let e = open_err(&sd, "dtype");
        assert!(
            e.contains("episode-00000.safetensors")
                && e.contains("state: expected dtype F32, found F64"),
            "{e}"
        );

        let mut sd = SynthDataset::new(&spec());
        let t = sd.tensor_mut(1, "step");
        *t = RawTensor::f32(t.shape.clone(), &t.to_f32_values());
        let e = open_err(&sd, "dtype2");
        assert!(
            e.contains(SHARD1) && e.contains("step: expected dtype I32, found F32"),
            "{e}"
        );
    }

    #[test]
    fn wrong_shape_is_named() {
        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(1, "rgb").shape = vec![3, 3, 10, 8, 3]; // H and W swapped
        let e = open_err(&sd, "shape");
        assert!(
            e.contains(SHARD1) && e.contains("rgb: expected shape [3, 3, 8, 10, 3]"),
            "{e}"
        );
        assert!(e.contains("found [3, 3, 10, 8, 3]"), "{e}");

        // Scene count disagreeing with meta.
        let mut sd = SynthDataset::new(&spec());
        sd.meta["shards"][0]["scenes"] = json!(4);
        let e = open_err(&sd, "scenes");
        assert!(
            e.contains("episode-00000.safetensors")
                && e.contains("rgb: expected shape [4, 3, 8, 10, 3]"),
            "{e}"
        );
        assert!(e.contains("shards[0].scenes"), "{e}");

        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(0, "features").shape = vec![3, 3, 3, 2, 4];
        let e = open_err(&sd, "fshape");
        assert!(
            e.contains("features: expected shape [3, 3, 2, 3, 4]"),
            "{e}"
        );
    }

    #[test]
    fn semantic_present_iff_has_semantic() {
        let mut sd = SynthDataset::new(&spec());
        sd.shards[0].tensors.remove("semantic");
        let e = open_err(&sd, "nosem");
        assert!(
            e.contains("episode-00000.safetensors") && e.contains("semantic: tensor is missing"),
            "{e}"
        );

        let mut sd = SynthDataset::new(&spec());
        sd.meta["has_semantic"] = json!(false);
        let e = open_err(&sd, "extrasem");
        assert!(
            e.contains("semantic: tensor is present but meta.json has_semantic is false"),
            "{e}"
        );

        let mut sd = SynthDataset::new(&spec());
        sd.meta["features"] = Value::Null;
        let e = open_err(&sd, "extrafeat");
        assert!(
            e.contains("features: tensor is present but meta.json features is null"),
            "{e}"
        );
    }

    #[test]
    fn bad_meta_fields_are_named() {
        type Edit = Box<dyn Fn(&mut Value)>;
        let cases: Vec<(&str, Edit, &str)> = vec![
            (
                "format",
                Box::new(|m| m["format"] = json!("nerf")),
                "format: expected \"snerl-dataset\", found \"nerf\"",
            ),
            (
                "version",
                Box::new(|m| m["format_version"] = json!(2)),
                "format_version: expected 1, found 2",
            ),
            (
                "near",
                Box::new(|m| m["near"] = json!("0.1")),
                "near: expected a finite number, found a string",
            ),
            (
                "views",
                Box::new(|m| {
                    m.as_object_mut().unwrap().remove("num_views");
                }),
                "num_views: required field is missing",
            ),
            (
                "size",
                Box::new(|m| m["image_size"] = json!([8])),
                "image_size: expected a list of two non-negative integers",
            ),
            (
                "sha",
                Box::new(|m| m["shards"][1]["sha256"] = json!("xyz")),
                "shards[1].sha256: expected 64 hex digits",
            ),
            (
                "file",
                Box::new(|m| m["shards"][1]["file"] = json!("/etc/passwd")),
                "shards[1].file: expected a path relative",
            ),
            (
                "feat",
                Box::new(|m| m["features"]["grid"] = json!("2x3")),
                "features.grid: expected a list of two",
            ),
            (
                "json",
                Box::new(|m| *m = json!([1, 2])),
                "meta.json: expected a JSON object",
            ),
        ];
        for (tag, edit, want) in cases {
            let dir = TempDir::new(tag);
            SynthDataset::new(&spec()).write(dir.path()).unwrap();
            edit_meta(dir.path(), edit);
            let e = Dataset::open(dir.path()).unwrap_err().to_string();
            assert!(e.contains("meta.json") && e.contains(want), "{tag}: {e}");
        }
        // Syntax errors, a missing meta.json and a missing shard file.
        let dir = TempDir::new("syntax");
        SynthDataset::new(&spec()).write(dir.path()).unwrap();
        std::fs::write(dir.path().join("meta.json"), "{\"format\": ").unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("meta.json: meta.json: not valid JSON"), "{e}");
        std::fs::remove_file(dir.path().join("meta.json")).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("meta.json") && e.contains("missing"), "{e}");

        let dir = TempDir::new("noshard");
        SynthDataset::new(&spec()).write(dir.path()).unwrap();
        std::fs::remove_file(dir.path().join(SHARD1)).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains(SHARD1), "{e}");

        let dir = TempDir::new("trunc");
        SynthDataset::new(&spec()).write(dir.path()).unwrap();
        let p = dir.path().join(SHARD1);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains(SHARD1) && e.contains("not a valid safetensors file"),
            "{e}"
        );
    }

    // ---------------------------------------------------------------- content errors (validate)

    /// The single problem of a report, as text.
    fn single(report: &Report) -> String {
        assert_eq!(report.problems.len(), 1, "{report}");
        report.problems[0].to_string()
    }

    #[test]
    fn bad_checksum() {
        let dir = TempDir::new("sha");
        SynthDataset::new(&spec()).write(dir.path()).unwrap();
        edit_meta(dir.path(), |m| {
            m["shards"][1]["sha256"] = json!("ab".repeat(32))
        });
        let report = check_dir(dir.path());
        assert_refused(dir.path(), &report);
        let p = single(&report);
        assert!(
            p.contains(SHARD1) && p.contains(": file: sha256 is ") && p.contains(&"ab".repeat(32)),
            "{p}"
        );

        // A flipped data byte (structure still valid) is caught too.
        let dir = TempDir::new("flip");
        SynthDataset::new(&spec()).write(dir.path()).unwrap();
        let path = dir.path().join(SHARD1);
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 1] ^= 1;
        std::fs::write(&path, bytes).unwrap();
        let report = check_dir(dir.path());
        assert_refused(dir.path(), &report);
        assert!(single(&report).contains("sha256"));
    }

    fn pose_index(scene: usize, view: usize, r: usize, c: usize) -> usize {
        (scene * 3 + view) * 16 + r * 4 + c
    }

    #[test]
    fn nan_pose() {
        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(1, "cam_to_world")
            .set_f32(pose_index(1, 2, 0, 3), f32::NAN);
        let (_d, report) = report_of(&sd, "nan");
        let p = single(&report);
        assert!(p.contains(SHARD1), "{p}");
        assert!(p.contains("cam_to_world[scene 1 (dataset scene 4), view 2]: expected finite values, found NaN at [0][3]"), "{p}");
        let pr = &report.problems[0];
        assert_eq!(
            (pr.scene, pr.global_scene, pr.view),
            (Some(1), Some(4), Some(2))
        );
    }

    #[test]
    fn non_orthonormal_and_reflected_rotation() {
        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(0, "cam_to_world")
            .set_f32(pose_index(2, 0, 1, 1), 0.3);
        let (_d, report) = report_of(&sd, "ortho");
        let p = single(&report);
        assert!(p.contains("episode-00000.safetensors: cam_to_world[scene 2 (dataset scene 2), view 0]: rotation part is not orthonormal"), "{p}");

        // Negate the first column: orthonormal, det -1.
        let mut sd = SynthDataset::new(&spec());
        let t = sd.tensor_mut(1, "cam_to_world");
        let vals = t.to_f32_values();
        for r in 0..3 {
            let i = pose_index(0, 1, r, 0);
            t.set_f32(i, -vals[i]);
        }
        let (_d, report) = report_of(&sd, "reflect");
        let p = single(&report);
        assert!(
            p.contains(
                "cam_to_world[scene 0 (dataset scene 3), view 1]: rotation determinant is -1"
            ),
            "{p}"
        );
    }

    #[test]
    fn bad_intrinsics() {
        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(1, "intrinsics")
            .set_f32((2 * 3 + 1) * 9, -5.0); // fx of scene 2, view 1
        sd.tensor_mut(0, "intrinsics").set_f32(8, 2.0); // K[2][2] of scene 0, view 0
        let (_d, report) = report_of(&sd, "k");
        assert_eq!(report.problems.len(), 2, "{report}");
        let all = report.to_string();
        assert!(all.contains("episode-00000.safetensors: intrinsics[scene 0 (dataset scene 0), view 0]: expected last row [0, 0, 1], found [0, 0, 2]"), "{all}");
        assert!(all.contains("episode-00001.safetensors: intrinsics[scene 2 (dataset scene 5), view 1]: expected fx > 0 and fy > 0, found fx = -5"), "{all}");
    }

    #[test]
    fn class_id_out_of_range() {
        let mut sd = SynthDataset::new(&spec());
        let t = sd.tensor_mut(1, "semantic");
        // Scene 0, view 2, pixel (u=4, v=6) and one more.
        t.data[2 * 80 + 6 * 10 + 4] = 4;
        t.data[2 * 80 + 7 * 10 + 9] = 200;
        let (_d, report) = report_of(&sd, "class");
        let p = single(&report);
        assert!(p.contains(SHARD1), "{p}");
        assert!(p.contains("semantic[scene 0 (dataset scene 3), view 2]: class id 4 at pixel (u=4, v=6) is not < 4 (number of classes); 1 more pixels out of range"), "{p}");
    }

    #[test]
    fn episode_and_step_consistency() {
        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(1, "episode").set_i32(2, 7);
        sd.tensor_mut(1, "step").set_i32(1, 5);
        let (_d, report) = report_of(&sd, "indices");
        let all = report.to_string();
        assert_eq!(report.problems.len(), 2, "{all}");
        assert!(all.contains("episode-00001.safetensors: episode[scene 2 (dataset scene 5)]: expected 1 (one episode per shard, as at scene 0), found 7"), "{all}");
        assert!(
            all.contains("episode-00001.safetensors: step[scene 1 (dataset scene 4)]: expected 1"),
            "{all}"
        );

        // Whole shard labelled with another episode: disagrees with the name, and duplicates.
        let mut sd = SynthDataset::new(&spec());
        let t = sd.tensor_mut(1, "episode");
        *t = RawTensor::i32(vec![3], &[0, 0, 0]);
        let (_d, report) = report_of(&sd, "dupe");
        let all = report.to_string();
        assert!(all.contains("episode[scene 0 (dataset scene 3)]: expected 1 (from the file name shards/episode-00001.safetensors), found 0"), "{all}");
        assert!(
            all.contains(
                "episode: episode 0 is also the episode of shards/episode-00000.safetensors"
            ),
            "{all}"
        );
    }

    #[test]
    fn other_value_checks_and_many_problems_at_once() {
        let mut sd = SynthDataset::new(&spec());
        sd.tensor_mut(0, "reward").set_f32(1, f32::INFINITY);
        sd.tensor_mut(0, "success").data[0] = 2;
        sd.tensor_mut(1, "state").set_f32(2 * 5 + 3, f32::NAN);
        sd.shards[1]
            .tensors
            .insert("depth".into(), RawTensor::f32(vec![1], &[0.0]));
        // Every pose of shard 1 broken: listed up to the cap, the rest counted.
        let t = sd.tensor_mut(1, "cam_to_world");
        for i in 0..9 {
            t.set_f32(i * 16 + 15, 2.0);
        }
        let (_d, report) = report_of(&sd, "many");
        let all = report.to_string();
        assert!(
            all.contains("reward[scene 1 (dataset scene 1)]: expected finite values, found inf"),
            "{all}"
        );
        assert!(
            all.contains("success[scene 0 (dataset scene 0)]: expected 0 or 1, found 2"),
            "{all}"
        );
        assert!(
            all.contains(
                "state[scene 2 (dataset scene 5)]: expected finite values, found NaN at element 3"
            ),
            "{all}"
        );
        assert!(
            all.contains("episode-00001.safetensors: depth: unexpected tensor"),
            "{all}"
        );
        assert_eq!(all.matches("cam_to_world[").count(), 9, "{all}");
        let e = report.clone().into_result().unwrap_err().to_string();
        assert!(
            e.contains(&format!("dataset: {} problems:", report.problems.len())),
            "{e}"
        );
        assert!(e.contains("expected last row [0, 0, 0, 1]"), "{e}");
    }

    #[test]
    fn header_metadata_and_shard_order() {
        let mut sd = SynthDataset::new(&spec());
        sd.shards[1]
            .metadata
            .as_mut()
            .unwrap()
            .insert("episode".into(), "9".into());
        let (_d, report) = report_of(&sd, "hdr");
        let p = single(&report);
        assert!(
            p.contains(SHARD1)
                && p.contains(
                    "__metadata__: header metadata episode is \"9\", the episode tensor holds 1"
                ),
            "{p}"
        );

        // Shards listed out of episode order.
        let mut sd = SynthDataset::new(&spec());
        sd.meta["shards"].as_array_mut().unwrap().reverse();
        let (_d, report) = report_of(&sd, "order");
        let p = single(&report);
        assert!(
            p.contains("episode-00000.safetensors: episode: episode 0 is listed after episode 1"),
            "{p}"
        );
        assert_eq!(
            report.problems[0].path.file_name().unwrap(),
            "episode-00000.safetensors"
        );
    }

    #[test]
    fn too_many_shards_for_episodes() {
        let mut sd = SynthDataset::new(&spec());
        sd.meta["episodes"] = json!(1);
        let (_d, report) = report_of(&sd, "episodes");
        let p = single(&report);
        assert!(
            p.contains("meta.json: shards: 2 shards listed, expected at most episodes = 1"),
            "{p}"
        );
    }

    // ---------------------------------------------------------------- rays

    fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    /// Distance from `p` to the ray.
    fn distance(r: &Ray, p: [f32; 3]) -> f32 {
        let q = [p[0] - r.origin[0], p[1] - r.origin[1], p[2] - r.origin[2]];
        let t = dot(q, r.direction);
        let c = [
            q[0] - t * r.direction[0],
            q[1] - t * r.direction[1],
            q[2] - t * r.direction[2],
        ];
        dot(c, c).sqrt()
    }

    #[test]
    fn rays_are_unit_and_points_project_back_to_their_pixel() {
        let sp = spec();
        let (_dir, ds) = write_open(&SynthDataset::new(&sp), "rays");
        let ds = ds.unwrap();
        for g in [0, 4] {
            for v in 0..3 {
                let cam = ds.camera(g, v).unwrap();
                let all = ds.view_rays(g, v).unwrap();
                assert_eq!(all.len(), 80);
                for i in 0..80 {
                    let d = [
                        all.directions[3 * i],
                        all.directions[3 * i + 1],
                        all.directions[3 * i + 2],
                    ];
                    assert!((dot(d, d).sqrt() - 1.0).abs() < 1e-6);
                    assert_eq!(&all.origins[3 * i..3 * i + 3], &cam.origin());
                }
                // Element v * W + u of the full set is the ray of (u, v).
                let r = ds.ray(g, v, 7, 5).unwrap();
                assert_eq!(&all.directions[3 * (5 * 10 + 7)..][..3], &r.direction);

                // The look-at target is in front of every camera, at the image centre.
                let [x, y] = cam.project([0.0, 0.0, 0.1]).unwrap();
                assert!((x - 5.0).abs() < 1e-3 && (y - 4.0).abs() < 1e-3, "{x} {y}");

                // A point on pixel (u, v)'s ray projects back to that pixel's centre...
                for (u, row) in [(0usize, 0usize), (9, 7), (3, 6)] {
                    let r = cam.pixel_ray(u, row);
                    let p: [f32; 3] = std::array::from_fn(|i| r.origin[i] + 0.8 * r.direction[i]);
                    let [x, y] = cam.project(p).unwrap();
                    assert!(
                        (x - (u as f32 + 0.5)).abs() < 1e-3
                            && (y - (row as f32 + 0.5)).abs() < 1e-3
                    );
                    assert_eq!((x.floor() as usize, y.floor() as usize), (u, row));
                }
                // ...and a point that projects into pixel (u, v) is near that pixel's ray.
                let p = [0.05, -0.03, 0.15];
                let [x, y] = cam.project(p).unwrap();
                let (u, row) = (x.floor() as usize, y.floor() as usize);
                let r = cam.pixel_ray(u, row);
                let (ru, rv) = ((x - x.floor() - 0.5).abs(), (y - y.floor() - 0.5).abs());
                let depth = dot(
                    [p[0] - r.origin[0], p[1] - r.origin[1], p[2] - r.origin[2]],
                    r.direction,
                );
                let fx = cam.intrinsics[0][0];
                assert!(distance(&r, p) <= depth * (ru.max(rv) * 1.5 / fx) + 1e-5);
            }
        }
        // Above the image centre (smaller row) is world-up for these level-ish cameras.
        let cam = ds.camera(0, 0).unwrap();
        let up = cam.pixel_ray(5, 0).direction[2];
        let down = cam.pixel_ray(5, 7).direction[2];
        assert!(up > down, "row 0 must be the top of the picture");
    }

    // ---------------------------------------------------------------- sampler

    fn sampler_dataset(tag: &str) -> (TempDir, Dataset) {
        let sp = SynthSpec {
            height: 16,
            width: 12,
            views: 4,
            ..spec()
        };
        let (dir, ds) = write_open(&SynthDataset::new(&sp), tag);
        (dir, ds.unwrap())
    }

    #[test]
    fn sampler_is_deterministic_for_a_seed() {
        let (_dir, ds) = sampler_dataset("det");
        let s = RaySampler::new(SamplerConfig {
            rays: 50,
            input_views: Some(2),
            ..SamplerConfig::default()
        });
        let run = |seed| {
            let mut rng = SplitMix64::new(seed);
            (0..5)
                .map(|_| s.sample(&ds, &mut rng).unwrap())
                .collect::<Vec<_>>()
        };
        let a = run(42);
        assert_eq!(a, run(42));
        assert_ne!(a, run(43));
        for b in &a {
            assert_eq!(b.len(), 50);
            assert_eq!(
                (
                    b.origins.len(),
                    b.directions.len(),
                    b.rgb.len(),
                    b.pixels.len()
                ),
                (150, 150, 150, 100)
            );
            assert_eq!(b.input_views.len(), 2);
            assert!(b.input_views.windows(2).all(|w| w[0] < w[1]));
            assert_eq!((b.near, b.far), (ds.near(), ds.far()));
            let mut seen = b.pixel_index.clone();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), 50, "pixels drawn without replacement");
        }
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn batch_matches_the_dataset() {
        let (_dir, ds) = sampler_dataset("match");
        let s = RaySampler::new(SamplerConfig {
            rays: 100,
            ..SamplerConfig::default()
        });
        let mut rng = SplitMix64::new(1);
        for _ in 0..4 {
            let b = s.sample(&ds, &mut rng).unwrap();
            assert_eq!(b.input_views, vec![0, 1, 2, 3]);
            let rgb = ds.rgb(b.scene, b.target_view).unwrap();
            let sem = ds.semantic(b.scene, b.target_view).unwrap().unwrap();
            let labels = b.semantic.as_ref().unwrap();
            for i in 0..b.len() {
                let (x, y) = (b.pixels[2 * i], b.pixels[2 * i + 1]);
                let (u, v) = (x as usize, y as usize);
                assert_eq!((x.fract(), y.fract()), (0.5, 0.5));
                assert_eq!(b.pixel_index[i] as usize, v * 12 + u);
                let want = ds.ray(b.scene, b.target_view, u, v).unwrap();
                assert_eq!(&b.origins[3 * i..3 * i + 3], &want.origin);
                assert_eq!(&b.directions[3 * i..3 * i + 3], &want.direction);
                for c in 0..3 {
                    assert_eq!(b.rgb[3 * i + c], rgb[(v * 12 + u) * 3 + c] as f32 / 255.0);
                    assert!((0.0..=1.0).contains(&b.rgb[3 * i + c]));
                }
                assert_eq!(labels[i], sem[v * 12 + u] as u32);
            }
        }
    }

    #[test]
    fn centre_crop_bounds() {
        let (_dir, ds) = sampler_dataset("crop");
        let mut s = RaySampler::new(SamplerConfig {
            rays: 48,
            centre_crop: Some(0.5),
            ..SamplerConfig::default()
        });
        // H = 16, W = 12, f = 0.5: rows 4..12, columns 3..9 (48 pixels: all of them).
        assert_eq!(crop_window(16, 12, Some(0.5)), (4, 12, 3, 9));
        let mut rng = SplitMix64::new(9);
        for _ in 0..10 {
            let b = s.sample(&ds, &mut rng).unwrap();
            let mut px: Vec<(u32, u32)> = (0..b.len())
                .map(|i| (b.pixels[2 * i] as u32, b.pixels[2 * i + 1] as u32))
                .collect();
            assert!(
                px.iter()
                    .all(|&(u, v)| (3..9).contains(&u) && (4..12).contains(&v)),
                "{px:?}"
            );
            px.sort_unstable();
            px.dedup();
            assert_eq!(px.len(), 48, "the whole window, once each");
        }
        // One more ray than the window holds needs replacement.
        s.config.rays = 49;
        assert!(s
            .sample(&ds, &mut rng)
            .unwrap_err()
            .to_string()
            .contains("49 rays without replacement"));
        s.config.with_replacement = true;
        let b = s.sample(&ds, &mut rng).unwrap();
        assert!((0..b.len())
            .all(|i| (3.0..9.0).contains(&b.pixels[2 * i])
                && (4.0..12.0).contains(&b.pixels[2 * i + 1])));
        // Crop off: pixels from the whole image appear.
        s.set_centre_crop(None);
        s.config.rays = 150;
        s.config.with_replacement = false;
        let b = s.sample(&ds, &mut rng).unwrap();
        assert!((0..b.len()).any(|i| b.pixels[2 * i + 1] < 4.0 || b.pixels[2 * i + 1] >= 12.0));
    }

    #[test]
    fn target_choices_and_scene_subsets() {
        let (_dir, ds) = sampler_dataset("target");
        let mut rng = SplitMix64::new(3);
        let held = RaySampler::new(SamplerConfig {
            rays: 4,
            input_views: Some(3),
            target: TargetView::HeldOut,
            ..SamplerConfig::default()
        })
        .with_scenes(vec![1, 4]);
        let inp = RaySampler::new(SamplerConfig {
            rays: 4,
            input_views: Some(2),
            target: TargetView::Input,
            ..SamplerConfig::default()
        });
        let mut scenes = std::collections::BTreeSet::new();
        for _ in 0..40 {
            let b = held.sample(&ds, &mut rng).unwrap();
            assert!(!b.input_views.contains(&b.target_view));
            assert!(b.scene == 1 || b.scene == 4);
            scenes.insert(b.scene);
            let b = inp.sample(&ds, &mut rng).unwrap();
            assert!(b.input_views.contains(&b.target_view));
        }
        assert_eq!(scenes.len(), 2);
        let bad = RaySampler::new(SamplerConfig {
            input_views: Some(4),
            target: TargetView::HeldOut,
            ..SamplerConfig::default()
        });
        assert!(bad.check(&ds).unwrap_err().to_string().contains("HeldOut"));
        let bad = RaySampler::new(SamplerConfig {
            input_views: Some(5),
            ..SamplerConfig::default()
        });
        assert!(bad.check(&ds).is_err());
        let bad = RaySampler::new(SamplerConfig {
            rays: 4,
            ..SamplerConfig::default()
        })
        .with_scenes(vec![6]);
        assert!(bad.check(&ds).unwrap_err().to_string().contains("scene 6"));
        // Direct pixel sampling of a chosen view.
        let b = sample_pixels(&ds, 5, 3, 10, None, false, &mut rng).unwrap();
        assert_eq!((b.scene, b.target_view, b.len()), (5, 3, 10));
    }
}
