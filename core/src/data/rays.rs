//! The ray sampler of pretraining: batches of rays of a scene's target view, drawn from a
//! [`SceneSource`] (cameras and rays: [`super::camera`]).

use super::source::SceneSource;
use crate::{Error, Result, Rng};

// ---------------------------------------------------------------------------------------------
// Random numbers

/// The random source the sampler draws from. Callers pass the engine's generator,
/// [`crate::Rng`] (one seed fixes a run); anything yielding uniform `u64`s will do.
pub trait RandomSource {
    /// A uniformly distributed `u64`.
    fn next_u64(&mut self) -> u64;

    /// Uniform in `0..n` (`n > 0`), unbiased (Lemire's method).
    fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "below(0)");
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }

    /// Uniform in `[0, 1)` with 24 random bits.
    fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / 16_777_216.0)
    }
}

/// The engine's generator: `below` and `next_f32` are [`Rng::below`] and [`Rng::uniform`], so
/// a sampler draw consumes the same stream as any other consumer of the run's `Rng`.
impl RandomSource for Rng {
    fn next_u64(&mut self) -> u64 {
        Rng::next_u64(self)
    }

    fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "below(0)");
        Rng::below(self, usize::try_from(n).expect("below: n fits in usize")) as u64
    }

    fn next_f32(&mut self) -> f32 {
        self.uniform(0.0, 1.0)
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): a tiny seedable generator with a fixed, documented
/// stream. Kept for tests that pin exact draws (core/tests/data_store.rs); code uses [`Rng`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }
}

impl RandomSource for SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

impl<R: RandomSource + ?Sized> RandomSource for &mut R {
    fn next_u64(&mut self) -> u64 {
        (**self).next_u64()
    }
}

// ---------------------------------------------------------------------------------------------
// Sampler

/// Which view is the rendering target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TargetView {
    /// Uniform over all `V` views.
    #[default]
    Any,
    /// Uniform over the chosen input views.
    Input,
    /// Uniform over the views that are not inputs (needs `input_views < V`).
    HeldOut,
}

/// How [`RaySampler`] draws a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct SamplerConfig {
    /// `N`, rays per batch.
    pub rays: usize,
    /// Number of input views per scene (drawn without replacement, returned sorted);
    /// `None` means all `V` views.
    pub input_views: Option<usize>,
    pub target: TargetView,
    /// Centre crop: sample pixels only from the central fraction `f` in `(0, 1]` of each image
    /// side (NeRF's `precrop_frac`, used for the first iterations); `None` = whole image.
    /// See [`crop_window`] for the exact window.
    pub centre_crop: Option<f32>,
    /// Draw pixels with replacement (needed when `N` exceeds the pixels in the window).
    pub with_replacement: bool,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        SamplerConfig {
            rays: 1024,
            input_views: None,
            target: TargetView::Any,
            centre_crop: None,
            with_replacement: false,
        }
    }
}

/// One sampled batch: `N` rays of one target view of one scene. Shapes are row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RayBatch {
    /// Global scene index.
    pub scene: usize,
    /// Input view indices (sorted, `K` of them).
    pub input_views: Vec<usize>,
    /// The view the rays belong to.
    pub target_view: usize,
    /// `[N, 3]` ray origins, world space.
    pub origins: Vec<f32>,
    /// `[N, 3]` unit ray directions, world space.
    pub directions: Vec<f32>,
    /// `[N, 3]` target colour in `[0, 1]` (u8 / 255).
    pub rgb: Vec<f32>,
    /// `[N]` class ids, when the dataset has semantics.
    pub semantic: Option<Vec<u32>>,
    /// `[N, 2]` image coordinates `(u + 0.5, v + 0.5)` of the pixel centres.
    pub pixels: Vec<f32>,
    /// `[N]` flat pixel index `v * W + u`.
    pub pixel_index: Vec<u32>,
    pub near: f32,
    pub far: f32,
}

impl RayBatch {
    /// `N`.
    pub fn len(&self) -> usize {
        self.pixel_index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pixel_index.is_empty()
    }
}

/// The pixel window `(v0, v1, u0, u1)` (rows `v0..v1`, columns `u0..u1`, end exclusive)
/// for centre crop fraction `f`. `None` or `f >= 1`: the whole image. Otherwise, as NeRF's
/// precrop: `dh = max(1, floor(H/2 * f))`, rows `H/2 - dh .. H/2 + dh` (integer `H/2`),
/// likewise for columns.
pub fn crop_window(
    height: usize,
    width: usize,
    fraction: Option<f32>,
) -> (usize, usize, usize, usize) {
    match fraction {
        Some(f) if f < 1.0 => {
            let half = |n: usize| {
                let d = (((n / 2) as f32 * f).floor() as usize).max(1);
                let c = n / 2;
                (c.saturating_sub(d), (c + d).min(n))
            };
            let (v0, v1) = half(height);
            let (u0, u1) = half(width);
            (v0, v1, u0, u1)
        }
        _ => (0, height, 0, width),
    }
}

/// Draws pretraining batches from a [`SceneSource`]: a scene (uniform over all scenes or over a
/// given subset), input views, a target view, and `N` pixels of the target view.
/// The sampler holds no reference to the dataset, so it can live next to it anywhere.
#[derive(Debug, Clone)]
pub struct RaySampler {
    pub config: SamplerConfig,
    scenes: Option<Vec<usize>>,
}

impl RaySampler {
    pub fn new(config: SamplerConfig) -> Self {
        RaySampler {
            config,
            scenes: None,
        }
    }

    /// Restricts scene draws to `scenes` (global indices, e.g. a training split).
    pub fn with_scenes(mut self, scenes: Vec<usize>) -> Self {
        self.scenes = Some(scenes);
        self
    }

    /// Sets or clears the centre crop (e.g. after the first iterations).
    pub fn set_centre_crop(&mut self, fraction: Option<f32>) {
        self.config.centre_crop = fraction;
    }

    /// Checks the configuration against `ds` without drawing.
    pub fn check(&self, ds: &dyn SceneSource) -> Result<()> {
        let v = ds.num_views();
        let bad = |m: String| Err(Error::Unsupported(format!("ray sampler: {m}")));
        let k = self.config.input_views.unwrap_or(v);
        if k == 0 || k > v {
            return bad(format!(
                "input_views = {k}, expected 1..={v} (views in the dataset)"
            ));
        }
        if self.config.target == TargetView::HeldOut && k == v {
            return bad(format!("target HeldOut needs input_views < {v}, found {k}"));
        }
        if let Some(f) = self.config.centre_crop {
            if !(f > 0.0 && f <= 1.0) {
                return bad(format!("centre_crop = {f}, expected a fraction in (0, 1]"));
            }
        }
        match &self.scenes {
            Some(s) if s.is_empty() => return bad("the scene subset is empty".into()),
            Some(s) => {
                if let Some(&bad_scene) = s.iter().find(|&&i| i >= ds.num_scenes()) {
                    return bad(format!(
                        "scene {bad_scene} in the subset, dataset has {}",
                        ds.num_scenes()
                    ));
                }
            }
            None if ds.num_scenes() == 0 => return bad("the dataset has no scenes".into()),
            None => {}
        }
        let (h, w) = ds.image_size();
        let (v0, v1, u0, u1) = crop_window(h, w, self.config.centre_crop);
        let area = (v1 - v0) * (u1 - u0);
        if !self.config.with_replacement && self.config.rays > area {
            return bad(format!(
                "{} rays without replacement from a window of {area} pixels",
                self.config.rays
            ));
        }
        Ok(())
    }

    /// Draws a batch: scene, input views, target view, then pixels.
    pub fn sample(&self, ds: &dyn SceneSource, rng: &mut impl RandomSource) -> Result<RayBatch> {
        self.check(ds)?;
        let scene = match &self.scenes {
            Some(s) => s[rng.below(s.len() as u64) as usize],
            None => rng.below(ds.num_scenes() as u64) as usize,
        };
        let v = ds.num_views();
        let k = self.config.input_views.unwrap_or(v);
        let mut views: Vec<usize> = (0..v).collect();
        // Partial Fisher-Yates: the first k are the inputs, the rest are held out.
        for i in 0..k.min(v - 1) {
            let j = i + rng.below((v - i) as u64) as usize;
            views.swap(i, j);
        }
        let (inputs, held) = views.split_at(k);
        let target = match self.config.target {
            TargetView::Any => rng.below(v as u64) as usize,
            TargetView::Input => inputs[rng.below(k as u64) as usize],
            TargetView::HeldOut => held[rng.below(held.len() as u64) as usize],
        };
        let mut inputs = inputs.to_vec();
        inputs.sort_unstable();
        let mut batch = sample_pixels(
            ds,
            scene,
            target,
            self.config.rays,
            self.config.centre_crop,
            self.config.with_replacement,
            rng,
        )?;
        batch.input_views = inputs;
        Ok(batch)
    }
}

/// `n` rays of (`scene`, `view`) at pixels drawn uniformly from the [`crop_window`] for
/// `centre_crop` (without replacement unless `with_replacement`). `input_views` of the result
/// is empty.
pub fn sample_pixels(
    ds: &dyn SceneSource,
    scene: usize,
    view: usize,
    n: usize,
    centre_crop: Option<f32>,
    with_replacement: bool,
    rng: &mut impl RandomSource,
) -> Result<RayBatch> {
    let src = ds.view(scene, view)?;
    let cam = src.camera;
    let rgb: &[u8] = &src.rgb;
    let sem: Option<&[u8]> = src.semantic.as_deref();
    let (h, w) = (cam.height, cam.width);
    let (v0, v1, u0, u1) = crop_window(h, w, centre_crop);
    let cw = u1 - u0;
    let area = (v1 - v0) * cw;
    let picks: Vec<usize> = if with_replacement {
        (0..n).map(|_| rng.below(area as u64) as usize).collect()
    } else if n > area {
        return Err(Error::Unsupported(format!(
            "{n} pixels without replacement from a window of {area}"
        )));
    } else if n * 2 <= area {
        // Rejection with a bitmap: cheap when n is small relative to the window.
        let mut taken = vec![0u64; area.div_ceil(64)];
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let i = rng.below(area as u64) as usize;
            if taken[i / 64] & (1 << (i % 64)) == 0 {
                taken[i / 64] |= 1 << (i % 64);
                out.push(i);
            }
        }
        out
    } else {
        let mut all: Vec<usize> = (0..area).collect();
        for i in 0..n {
            let j = i + rng.below((area - i) as u64) as usize;
            all.swap(i, j);
        }
        all.truncate(n);
        all
    };

    let o = cam.origin();
    let mut b = RayBatch {
        scene,
        input_views: Vec::new(),
        target_view: view,
        origins: Vec::with_capacity(n * 3),
        directions: Vec::with_capacity(n * 3),
        rgb: Vec::with_capacity(n * 3),
        semantic: sem.map(|_| Vec::with_capacity(n)),
        pixels: Vec::with_capacity(n * 2),
        pixel_index: Vec::with_capacity(n),
        near: ds.near(),
        far: ds.far(),
    };
    for p in picks {
        let (u, v) = (u0 + p % cw, v0 + p / cw);
        let flat = v * w + u;
        let r = cam.pixel_ray(u, v);
        b.origins.extend_from_slice(&o);
        b.directions.extend_from_slice(&r.direction);
        b.rgb.extend(
            rgb[flat * 3..flat * 3 + 3]
                .iter()
                .map(|&c| c as f32 / 255.0),
        );
        if let (Some(out), Some(s)) = (b.semantic.as_mut(), sem) {
            out.push(s[flat] as u32);
        }
        b.pixels.push(u as f32 + 0.5);
        b.pixels.push(v as f32 + 0.5);
        b.pixel_index.push(flat as u32);
    }
    Ok(b)
}

#[cfg(test)]
mod tests {
    use super::super::camera::{camera_ray, project};
    use super::super::dataset::{Dataset, Mat3, Mat4};
    use super::*;

    const IDENTITY: Mat4 = [
        [1., 0., 0., 0.],
        [0., 1., 0., 0.],
        [0., 0., 1., 0.],
        [0., 0., 0., 1.],
    ];
    const K: Mat3 = [[100., 0., 50.], [0., 100., 50.], [0., 0., 1.]];

    fn norm(d: [f32; 3]) -> f32 {
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }

    #[test]
    fn identity_camera_convention() {
        // The principal point looks straight down -z.
        let r = camera_ray(&IDENTITY, &K, 50.0, 50.0);
        assert_eq!(r.origin, [0.0, 0.0, 0.0]);
        assert!((r.direction[2] + 1.0).abs() < 1e-7 && r.direction[0].abs() < 1e-7);
        // Right of centre is +x; above centre (smaller row) is +y.
        let r = camera_ray(&IDENTITY, &K, 60.0, 40.0);
        assert!(r.direction[0] > 0.0 && r.direction[1] > 0.0 && r.direction[2] < 0.0);
        assert!((norm(r.direction) - 1.0).abs() < 1e-6);
        // A point up and right of the axis lands in column >= 50, row < 50.
        let [x, y] = project(&IDENTITY, &K, [0.005, 0.005, -1.0]).unwrap();
        assert!(
            (x - 50.5).abs() < 1e-5 && (y - 49.5).abs() < 1e-5,
            "{x} {y}"
        );
        assert!(
            project(&IDENTITY, &K, [0.0, 0.0, 1.0]).is_none(),
            "behind the camera"
        );
    }

    #[test]
    fn project_inverts_camera_ray() {
        // Camera at (1, 2, 3) rotated 90 degrees about z: camera x -> world y.
        let m: Mat4 = [
            [0., -1., 0., 1.],
            [1., 0., 0., 2.],
            [0., 0., 1., 3.],
            [0., 0., 0., 1.],
        ];
        for &(x, y) in &[(10.5f32, 20.5f32), (99.5, 0.5), (50.0, 50.0)] {
            let r = camera_ray(&m, &K, x, y);
            let p: [f32; 3] = std::array::from_fn(|i| r.origin[i] + 2.5 * r.direction[i]);
            let [px, py] = project(&m, &K, p).unwrap();
            assert!(
                (px - x).abs() < 1e-3 && (py - y).abs() < 1e-3,
                "{x},{y} -> {px},{py}"
            );
        }
    }

    #[test]
    fn crop_windows() {
        assert_eq!(crop_window(128, 128, None), (0, 128, 0, 128));
        assert_eq!(crop_window(128, 128, Some(1.0)), (0, 128, 0, 128));
        assert_eq!(crop_window(128, 64, Some(0.5)), (32, 96, 16, 48));
        assert_eq!(crop_window(5, 5, Some(0.1)), (1, 3, 1, 3));
    }

    #[test]
    fn splitmix_is_deterministic_and_below_is_in_range() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        let xs: Vec<u64> = (0..10).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..10).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        assert_ne!(SplitMix64::new(8).next_u64(), xs[0]);
        // Known first output of SplitMix64 with seed 0.
        assert_eq!(SplitMix64::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
        let mut counts = [0usize; 3];
        for _ in 0..3000 {
            counts[a.below(3) as usize] += 1;
        }
        assert!(counts.iter().all(|&c| c > 900), "{counts:?}");
        for _ in 0..1000 {
            let f = a.next_f32();
            assert!((0.0..1.0).contains(&f));
        }
    }
    #[test]
    fn engine_rng_is_a_random_source() {
        // The trait methods are the engine's own draws, stream for stream.
        let (mut a, mut b) = (Rng::new(5), Rng::new(5));
        for n in [1u64, 2, 3, 7, 1000] {
            assert_eq!(RandomSource::below(&mut a, n), b.below(n as usize) as u64);
        }
        assert_eq!(RandomSource::next_u64(&mut a), b.next_u64());
        assert_eq!(a.next_f32(), b.uniform(0.0, 1.0));
        let mut counts = [0usize; 3];
        for _ in 0..3000 {
            counts[RandomSource::below(&mut a, 3) as usize] += 1;
        }
        assert!(counts.iter().all(|&c| c > 900), "{counts:?}");
        assert!((0..1000).all(|_| (0.0..1.0).contains(&a.next_f32())));
    }

    #[test]
    fn sampler_with_engine_rng_is_deterministic_per_seed() {
        use super::super::synth::{SynthDataset, SynthSpec};
        let dir = std::env::temp_dir().join(format!("snerl-rays-rng-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = SynthSpec {
            height: 8,
            width: 6,
            views: 3,
            ..SynthSpec::default()
        };
        SynthDataset::new(&spec).write(&dir).unwrap();
        let ds = Dataset::open(&dir).unwrap();
        let s = RaySampler::new(SamplerConfig {
            rays: 20,
            input_views: Some(2),
            target: TargetView::HeldOut,
            ..SamplerConfig::default()
        });
        let run = |seed| {
            let mut rng = Rng::new(seed);
            (0..4)
                .map(|_| s.sample(&ds, &mut rng).unwrap())
                .collect::<Vec<_>>()
        };
        let a = run(11);
        assert_eq!(a, run(11));
        assert_ne!(a, run(12));
        assert!(a
            .iter()
            .all(|b| b.len() == 20 && !b.input_views.contains(&b.target_view)));
        drop(ds);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
