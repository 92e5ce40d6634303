//! [`Dataset`]: `meta.json` plus every listed shard, memory-mapped, with a global scene index.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::meta::Meta;
use super::shard::Shard;
use super::validate::{check_structure, Contents, Problem, Report};
use crate::{Error, Result};

/// A 4x4 row-major matrix (`m[row][col]`).
pub type Mat4 = [[f32; 4]; 4];
/// A 3x3 row-major matrix (`m[row][col]`).
pub type Mat3 = [[f32; 3]; 3];

/// A dataset directory in format v1 (docs/datasets.md), opened for reading.
///
/// Scenes are numbered globally `0..num_scenes()` in the order of `meta.json`'s `shards`.
/// Nothing invalid is read: [`Dataset::open`] checks the structure and every small tensor
/// (poses, intrinsics, state, indices); the first access to a shard's scenes
/// ([`Dataset::scene`] and everything built on it) checks that shard's checksum, class ids
/// and features once. [`Dataset::validate`] runs every check and lists every problem.
#[derive(Debug)]
pub struct Dataset {
    dir: PathBuf,
    meta: Meta,
    shards: Vec<Shard>,
    /// `starts[i]` = global index of shard i's first scene; `starts[len]` = num_scenes.
    starts: Vec<usize>,
    /// Per shard: the first problem of its bulk content (checksum, class ids, features), once
    /// checked ([`Dataset::verify_shard`]).
    verified: Vec<OnceLock<Option<Problem>>>,
}

/// Where a global scene lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SceneLocation {
    /// Index into [`Dataset::shards`] (and `meta.shards`).
    pub shard: usize,
    /// Scene index within that shard (the leading tensor index).
    pub local: usize,
}

impl Dataset {
    /// Opens `dir` for reading: [`Dataset::open_unchecked`], then the checks of
    /// [`Dataset::index_report`] (every pose, intrinsics matrix, state, action, reward, success
    /// flag and episode/step index; cheap: a few bytes per view). The error names the first
    /// problem's file, tensor, scene and view, and how many more there are.
    pub fn open(dir: impl AsRef<Path>) -> Result<Dataset> {
        let ds = Self::open_unchecked(dir)?;
        ds.index_report().into_first_error()?;
        Ok(ds)
    }

    /// Opens `dir` checking only its structure, to report on it ([`Dataset::validate`]):
    /// reads `meta.json`, maps every listed shard and checks that each has the tensors of
    /// docs/datasets.md with the right dtypes and shapes (`n` from the shard entry; `V`, `H`,
    /// `W`, `S`, `A` from meta), `semantic` iff `has_semantic`, and `features` iff meta
    /// `features` is set. Shards not listed in `meta.json` are ignored.
    pub fn open_unchecked(dir: impl AsRef<Path>) -> Result<Dataset> {
        let dir = dir.as_ref().to_path_buf();
        let meta_path = dir.join("meta.json");
        if !dir.is_dir() {
            let why = if dir.exists() {
                "not a directory"
            } else {
                "does not exist"
            };
            return Err(Error::invalid(&dir, "dataset directory", why));
        }
        if !meta_path.is_file() {
            return Err(Error::invalid(
                &meta_path,
                "meta.json",
                "missing: not a snerl dataset directory (or its collection never finished a shard)",
            ));
        }
        let meta = Meta::read(&meta_path)?;
        let mut shards = Vec::with_capacity(meta.shards.len());
        let mut starts = Vec::with_capacity(meta.shards.len() + 1);
        let mut total = 0usize;
        for (i, entry) in meta.shards.iter().enumerate() {
            let path = dir.join(&entry.file);
            let shard = Shard::open(&path)?;
            check_structure(&meta, i, &shard)?;
            starts.push(total);
            total += entry.scenes;
            shards.push(shard);
        }
        starts.push(total);
        let verified = shards.iter().map(|_| OnceLock::new()).collect();
        Ok(Dataset {
            dir,
            meta,
            shards,
            starts,
            verified,
        })
    }

    /// What [`super::validate`]'s checks read.
    fn contents(&self) -> Contents<'_> {
        Contents {
            dir: &self.dir,
            meta: &self.meta,
            shards: &self.shards,
            starts: &self.starts,
        }
    }

    /// Every check of [`super::validate`] (shards in parallel): every problem found.
    pub fn validate(&self) -> Report {
        self.contents().validate()
    }

    /// The checks [`Dataset::open`] runs ([`Contents::index_report`]).
    pub fn index_report(&self) -> Report {
        self.contents().index_report()
    }

    /// The checks of shard `i`'s bulk content ([`Contents::content_problems`]).
    pub fn content_problems(&self, i: usize) -> Vec<Problem> {
        self.contents().content_problems(i)
    }

    /// Checks shard `shard`'s bulk content ([`Dataset::content_problems`]: checksum, class
    /// ids, finite features) the first time it is asked, and returns the first problem found
    /// as an error on every call. [`Dataset::scene`] calls it, so no scene of a corrupt shard
    /// reaches a sampler or a trainer.
    pub fn verify_shard(&self, shard: usize) -> Result<()> {
        let first =
            self.verified[shard].get_or_init(|| self.content_problems(shard).into_iter().next());
        match first {
            None => Ok(()),
            Some(p) => Err(p.to_error()),
        }
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Parsed `meta.json`.
    pub fn meta(&self) -> &Meta {
        &self.meta
    }

    /// The mapped shards, in `meta.json` order.
    pub fn shards(&self) -> &[Shard] {
        &self.shards
    }

    /// Global index of each shard's first scene (`len = shards + 1`, last = `num_scenes`).
    pub fn shard_starts(&self) -> &[usize] {
        &self.starts
    }

    /// Total number of scenes.
    pub fn num_scenes(&self) -> usize {
        *self.starts.last().unwrap_or(&0)
    }

    /// `V`, views per scene.
    pub fn num_views(&self) -> usize {
        self.meta.num_views
    }

    /// `(H, W)`: image rows and columns.
    pub fn image_size(&self) -> (usize, usize) {
        (self.meta.image_size[0], self.meta.image_size[1])
    }

    /// `H`.
    pub fn height(&self) -> usize {
        self.meta.image_size[0]
    }

    /// `W`.
    pub fn width(&self) -> usize {
        self.meta.image_size[1]
    }

    /// Class names (semantic ids index this list).
    pub fn classes(&self) -> &[String] {
        &self.meta.classes
    }

    /// Number of semantic classes.
    pub fn num_classes(&self) -> usize {
        self.meta.classes.len()
    }

    pub fn has_semantic(&self) -> bool {
        self.meta.has_semantic
    }

    pub fn has_features(&self) -> bool {
        self.meta.features.is_some()
    }

    /// `(Gh, Gw, C)` of the teacher features, if present.
    pub fn features_shape(&self) -> Option<(usize, usize, usize)> {
        self.meta.features_shape()
    }

    pub fn near(&self) -> f32 {
        self.meta.near
    }

    pub fn far(&self) -> f32 {
        self.meta.far
    }

    /// `S`.
    pub fn state_dim(&self) -> usize {
        self.meta.state_dim
    }

    /// `A`.
    pub fn action_dim(&self) -> usize {
        self.meta.action_dim
    }

    /// Shard and in-shard index of global scene `scene`.
    pub fn locate(&self, scene: usize) -> Result<SceneLocation> {
        if scene >= self.num_scenes() {
            return Err(Error::Unsupported(format!(
                "scene index {scene} out of range: dataset {} has {} scenes",
                self.dir.display(),
                self.num_scenes()
            )));
        }
        // Last shard whose start is <= scene (skips empty shards).
        let shard = self.starts.partition_point(|&s| s <= scene) - 1;
        Ok(SceneLocation {
            shard,
            local: scene - self.starts[shard],
        })
    }

    /// [`Dataset::verify_shard`] for every shard, in parallel: the first problem, if any.
    /// A trainer calls it before its first step (about 5 s for 1.9 GB on 2 cores), so a
    /// corrupt dataset is refused before anything is written.
    pub fn verify_all(&self) -> Result<()> {
        use rayon::prelude::*;
        (0..self.shards.len())
            .into_par_iter()
            .try_for_each(|i| self.verify_shard(i))
    }

    /// A view of global scene `scene`; an error when its shard's content is corrupt
    /// ([`Dataset::verify_shard`]).
    pub fn scene(&self, scene: usize) -> Result<Scene<'_>> {
        let loc = self.locate(scene)?;
        self.verify_shard(loc.shard)?;
        Ok(Scene {
            ds: self,
            index: scene,
            loc,
            shard: &self.shards[loc.shard],
        })
    }

    /// Scene `scene`, view `view`: RGB `[H, W, 3]` u8, row 0 at the top.
    pub fn rgb(&self, scene: usize, view: usize) -> Result<&[u8]> {
        self.scene(scene)?.rgb(view)
    }

    /// Scene `scene`, view `view`: class ids `[H, W]`, or `None` without semantics.
    pub fn semantic(&self, scene: usize, view: usize) -> Result<Option<&[u8]>> {
        self.scene(scene)?.semantic(view)
    }

    /// Camera-to-world pose `[4, 4]` of a view.
    pub fn cam_to_world(&self, scene: usize, view: usize) -> Result<Mat4> {
        self.scene(scene)?.cam_to_world(view)
    }

    /// Intrinsics `[3, 3]` (pixels) of a view.
    pub fn intrinsics(&self, scene: usize, view: usize) -> Result<Mat3> {
        self.scene(scene)?.intrinsics(view)
    }

    /// Teacher features of a view, `[Gh, Gw, C]` as f16 bits, or `None` when absent.
    pub fn features(&self, scene: usize, view: usize) -> Result<Option<&[u16]>> {
        self.scene(scene)?.features(view)
    }

    /// Images of `views` of a scene as f32 in `[0, 1]`, `[K, H, W, 3]` (K = `views.len()`),
    /// e.g. the encoder's input views of a [`super::RayBatch`].
    pub fn images_f32(&self, scene: usize, views: &[usize]) -> Result<Vec<f32>> {
        let sc = self.scene(scene)?;
        let (h, w) = self.image_size();
        let mut out = Vec::with_capacity(views.len() * h * w * 3);
        for &v in views {
            out.extend(sc.rgb(v)?.iter().map(|&c| c as f32 / 255.0));
        }
        Ok(out)
    }
}

/// One scene of a [`Dataset`]; indices `view` are `0..V`.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    ds: &'a Dataset,
    index: usize,
    loc: SceneLocation,
    shard: &'a Shard,
}

impl<'a> Scene<'a> {
    /// The dataset the scene belongs to.
    pub fn dataset(&self) -> &'a Dataset {
        self.ds
    }

    /// Global scene index.
    pub fn index(&self) -> usize {
        self.index
    }

    pub fn location(&self) -> SceneLocation {
        self.loc
    }

    /// The shard holding this scene.
    pub fn shard(&self) -> &'a Shard {
        self.shard
    }

    fn check_view(&self, view: usize) -> Result<()> {
        if view >= self.ds.meta.num_views {
            return Err(Error::Unsupported(format!(
                "view index {view} out of range: dataset has {} views",
                self.ds.meta.num_views
            )));
        }
        Ok(())
    }

    /// `len` elements of `name` for (scene, view): element block `(local * V + view)`.
    fn per_view<T>(&self, data: &'a [T], view: usize, len: usize) -> Result<&'a [T]> {
        self.check_view(view)?;
        let i = (self.loc.local * self.ds.meta.num_views + view) * len;
        Ok(&data[i..i + len])
    }

    fn per_scene<T>(&self, data: &'a [T], len: usize) -> &'a [T] {
        let i = self.loc.local * len;
        &data[i..i + len]
    }

    /// RGB `[H, W, 3]` u8, row 0 at the top.
    pub fn rgb(&self, view: usize) -> Result<&'a [u8]> {
        let (h, w) = self.ds.image_size();
        self.per_view(self.shard.u8("rgb")?, view, h * w * 3)
    }

    /// Class ids `[H, W]`, `None` without semantics.
    pub fn semantic(&self, view: usize) -> Result<Option<&'a [u8]>> {
        if !self.ds.meta.has_semantic {
            self.check_view(view)?;
            return Ok(None);
        }
        let (h, w) = self.ds.image_size();
        self.per_view(self.shard.u8("semantic")?, view, h * w)
            .map(Some)
    }

    /// Camera-to-world `[4, 4]`.
    pub fn cam_to_world(&self, view: usize) -> Result<Mat4> {
        let m = self.per_view(self.shard.f32("cam_to_world")?, view, 16)?;
        Ok(std::array::from_fn(|r| {
            std::array::from_fn(|c| m[r * 4 + c])
        }))
    }

    /// Intrinsics `[3, 3]`.
    pub fn intrinsics(&self, view: usize) -> Result<Mat3> {
        let m = self.per_view(self.shard.f32("intrinsics")?, view, 9)?;
        Ok(std::array::from_fn(|r| {
            std::array::from_fn(|c| m[r * 3 + c])
        }))
    }

    /// Teacher features `[Gh, Gw, C]` as f16 bits, `None` when the dataset has none.
    pub fn features(&self, view: usize) -> Result<Option<&'a [u16]>> {
        let Some((gh, gw, c)) = self.ds.features_shape() else {
            self.check_view(view)?;
            return Ok(None);
        };
        self.per_view(self.shard.f16_bits("features")?, view, gh * gw * c)
            .map(Some)
    }

    /// Teacher features `[Gh, Gw, C]` converted to f32, `None` when absent.
    pub fn features_f32(&self, view: usize) -> Result<Option<Vec<f32>>> {
        Ok(self
            .features(view)?
            .map(|f| f.iter().map(|&h| super::shard::f16_to_f32(h)).collect()))
    }

    /// State vector `[S]`.
    pub fn state(&self) -> Result<&'a [f32]> {
        Ok(self.per_scene(self.shard.f32("state")?, self.ds.meta.state_dim))
    }

    /// Action `[A]` taken after this scene.
    pub fn action(&self) -> Result<&'a [f32]> {
        Ok(self.per_scene(self.shard.f32("action")?, self.ds.meta.action_dim))
    }

    pub fn reward(&self) -> Result<f32> {
        Ok(self.per_scene(self.shard.f32("reward")?, 1)[0])
    }

    pub fn success(&self) -> Result<bool> {
        Ok(self.per_scene(self.shard.u8("success")?, 1)[0] != 0)
    }

    pub fn episode(&self) -> Result<i32> {
        Ok(self.per_scene(self.shard.i32("episode")?, 1)[0])
    }

    pub fn step(&self) -> Result<i32> {
        Ok(self.per_scene(self.shard.i32("step")?, 1)[0])
    }
}

/// Every problem of the dataset directory `dir`, as `snerl dataset check` reports them: a
/// structure that cannot be opened ([`Dataset::open_unchecked`]: meta.json, a missing shard,
/// a tensor of the wrong shape) is the one problem reported; otherwise [`Dataset::validate`].
pub fn check_dir(dir: &Path) -> Report {
    match Dataset::open_unchecked(dir) {
        Ok(ds) => ds.validate(),
        Err(e) => Report {
            problems: vec![Problem::from_error(e)],
            shards_checked: 0,
            scenes_checked: 0,
            dir: dir.to_path_buf(),
        },
    }
}
