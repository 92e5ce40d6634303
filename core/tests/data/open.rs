//! Opening a valid dataset and reading every accessor.

use super::support::*;
use snerl_core::data::synth::{synth_camera, synth_class, synth_rgb, SynthDataset, SynthSpec};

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
