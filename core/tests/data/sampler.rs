//! The pretraining ray sampler.

use super::support::*;
use snerl_core::data::synth::{SynthDataset, SynthSpec};
use snerl_core::data::*;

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
    assert!((0..b.len()).all(
        |i| (3.0..9.0).contains(&b.pixels[2 * i]) && (4.0..12.0).contains(&b.pixels[2 * i + 1])
    ));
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
