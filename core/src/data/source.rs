//! [`SceneSource`]: what pretraining reads scenes from.
//!
//! A [`Dataset`] (memory-mapped shards) is one; a front end can bring others, e.g. a LeRobot
//! dataset whose frames its own loader decodes (the Python package's `LeRobotScenes`). The
//! trainer, the ray sampler and the target sources read scenes only through this trait.

use std::borrow::Cow;

use super::camera::Camera;
use super::dataset::Dataset;
use crate::Result;

/// One view of a scene, as a [`SceneSource`] gives it.
#[derive(Debug, Clone)]
pub struct SourceView<'a> {
    /// RGB `[H, W, 3]`, row 0 at the top.
    pub rgb: Cow<'a, [u8]>,
    /// Class ids `[H, W]`, when the source has labels.
    pub semantic: Option<Cow<'a, [u8]>>,
    /// Teacher features `[Gh, Gw, C]` as f16 bits, when the source has them.
    pub features: Option<Cow<'a, [u16]>>,
    /// Pose, intrinsics and image size.
    pub camera: Camera,
}

/// Scenes of `V` posed views each, all of one image size.
pub trait SceneSource: Send + Sync {
    /// What errors and checkpoints call the source (a directory, `lerobot:ROOT`, ...).
    fn name(&self) -> String;
    /// Number of scenes; scenes are `0..num_scenes()`.
    fn num_scenes(&self) -> usize;
    /// `V`, views per scene.
    fn num_views(&self) -> usize;
    /// `(H, W)` of every view.
    fn image_size(&self) -> (usize, usize);
    /// Near and far bounds of the rays (camera z-depth).
    fn near(&self) -> f32;
    fn far(&self) -> f32;
    /// Whether views carry class ids.
    fn has_semantic(&self) -> bool;
    /// `(Gh, Gw, C)` of the teacher features, when views carry them.
    fn features_shape(&self) -> Option<(usize, usize, usize)>;
    /// View `view` of scene `scene`.
    fn view(&self, scene: usize, view: usize) -> Result<SourceView<'_>>;

    /// Images of `views` of a scene as f32 in `[0, 1]`, `[K, H, W, 3]`.
    fn images_f32(&self, scene: usize, views: &[usize]) -> Result<Vec<f32>> {
        let (h, w) = self.image_size();
        let mut out = Vec::with_capacity(views.len() * h * w * 3);
        for &v in views {
            out.extend(self.view(scene, v)?.rgb.iter().map(|&c| c as f32 / 255.0));
        }
        Ok(out)
    }
}

impl SceneSource for Dataset {
    fn name(&self) -> String {
        self.dir().display().to_string()
    }
    fn num_scenes(&self) -> usize {
        Dataset::num_scenes(self)
    }
    fn num_views(&self) -> usize {
        Dataset::num_views(self)
    }
    fn image_size(&self) -> (usize, usize) {
        Dataset::image_size(self)
    }
    fn near(&self) -> f32 {
        Dataset::near(self)
    }
    fn far(&self) -> f32 {
        Dataset::far(self)
    }
    fn has_semantic(&self) -> bool {
        Dataset::has_semantic(self)
    }
    fn features_shape(&self) -> Option<(usize, usize, usize)> {
        Dataset::features_shape(self)
    }
    /// Zero-copy: the slices are the shard's mapped bytes.
    fn view(&self, scene: usize, view: usize) -> Result<SourceView<'_>> {
        let sc = self.scene(scene)?;
        Ok(SourceView {
            rgb: Cow::Borrowed(sc.rgb(view)?),
            semantic: sc.semantic(view)?.map(Cow::Borrowed),
            features: sc.features(view)?.map(Cow::Borrowed),
            camera: sc.camera(view)?,
        })
    }
    fn images_f32(&self, scene: usize, views: &[usize]) -> Result<Vec<f32>> {
        Dataset::images_f32(self, scene, views)
    }
}
