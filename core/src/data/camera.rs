//! Cameras and their rays (the convention of docs/datasets.md).
//!
//! Convention: `cam_to_world` maps camera to world coordinates; the camera looks along its
//! local -z, +y is up in the image, +x right. Pixel (column `u`, row `v`, row 0 at the top)
//! has its centre at image coordinates `(x, y) = (u + 0.5, v + 0.5)`, and
//!
//! ```text
//! d_cam     = ((x - cx) / fx, -(y - cy) / fy, -1)
//! origin    = cam_to_world[:3, 3]
//! direction = normalize(cam_to_world[:3, :3] @ d_cam)
//! ```
//!
//! Arithmetic is done in f64 and stored as f32.

use super::dataset::{Dataset, Mat3, Mat4, Scene};
use crate::{Error, Result};

/// A ray in world space; `direction` has unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: [f32; 3],
    pub direction: [f32; 3],
}

/// Many rays: `origins` and `directions` are `[N, 3]` row-major (`directions` unit length).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rays {
    pub origins: Vec<f32>,
    pub directions: Vec<f32>,
}

impl Rays {
    /// `N`.
    pub fn len(&self) -> usize {
        self.origins.len() / 3
    }

    pub fn is_empty(&self) -> bool {
        self.origins.is_empty()
    }
}

/// A pinhole camera: pose, intrinsics (pixels) and image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub cam_to_world: Mat4,
    pub intrinsics: Mat3,
    /// `H`, rows.
    pub height: usize,
    /// `W`, columns.
    pub width: usize,
}

impl Camera {
    /// Camera centre in world space (`cam_to_world[:3, 3]`).
    pub fn origin(&self) -> [f32; 3] {
        let m = &self.cam_to_world;
        [m[0][3], m[1][3], m[2][3]]
    }

    /// The ray through image coordinates `(x, y)` (continuous; pixel centres are at `+0.5`).
    pub fn ray(&self, x: f32, y: f32) -> Ray {
        camera_ray(&self.cam_to_world, &self.intrinsics, x, y)
    }

    /// The ray through the centre of pixel (column `u`, row `v`).
    pub fn pixel_ray(&self, u: usize, v: usize) -> Ray {
        self.ray(u as f32 + 0.5, v as f32 + 0.5)
    }

    /// Image coordinates `(x, y)` of world point `p`, or `None` if it is not in front of the
    /// camera. Pixel `(floor(x), floor(y))` is the one whose area the point falls in
    /// (it may lie outside the image).
    pub fn project(&self, p: [f32; 3]) -> Option<[f32; 2]> {
        project(&self.cam_to_world, &self.intrinsics, p)
    }

    /// All `H * W` rays, row-major: pixel `(u, v)` at index `v * W + u`.
    pub fn rays(&self) -> Rays {
        let n = self.height * self.width;
        let mut out = Rays {
            origins: Vec::with_capacity(n * 3),
            directions: Vec::with_capacity(n * 3),
        };
        let o = self.origin();
        for v in 0..self.height {
            for u in 0..self.width {
                let r = self.pixel_ray(u, v);
                out.origins.extend_from_slice(&o);
                out.directions.extend_from_slice(&r.direction);
            }
        }
        out
    }
}

/// The world-space ray through image coordinates `(x, y)` of a camera with pose
/// `cam_to_world` `[4, 4]` and intrinsics `k` `[3, 3]` (see the module docs).
pub fn camera_ray(cam_to_world: &Mat4, k: &Mat3, x: f32, y: f32) -> Ray {
    let (fx, fy, cx, cy) = (
        k[0][0] as f64,
        k[1][1] as f64,
        k[0][2] as f64,
        k[1][2] as f64,
    );
    let d_cam = [(x as f64 - cx) / fx, -(y as f64 - cy) / fy, -1.0];
    let m = cam_to_world;
    let mut d = [0f64; 3];
    for (r, dr) in d.iter_mut().enumerate() {
        *dr = (0..3).map(|c| m[r][c] as f64 * d_cam[c]).sum();
    }
    let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    Ray {
        origin: [m[0][3], m[1][3], m[2][3]],
        direction: [
            (d[0] / norm) as f32,
            (d[1] / norm) as f32,
            (d[2] / norm) as f32,
        ],
    }
}

/// Image coordinates `(x, y)` of world point `p` seen by camera (`cam_to_world`, `k`), or
/// `None` when `p` is not in front of the camera (camera-space `z >= 0`). The inverse of
/// [`camera_ray`]: the ray through the result passes through `p`. Uses the general inverse
/// of the rotation part, so it stays exact for poses that are not quite orthonormal.
pub fn project(cam_to_world: &Mat4, k: &Mat3, p: [f32; 3]) -> Option<[f32; 2]> {
    let m = cam_to_world;
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[i][j] as f64));
    let q = [
        p[0] as f64 - m[0][3] as f64,
        p[1] as f64 - m[1][3] as f64,
        p[2] as f64 - m[2][3] as f64,
    ];
    let inv = inverse3(&r)?;
    let c: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| inv[i][j] * q[j]).sum());
    if c[2].is_nan() || c[2] >= 0.0 {
        return None;
    }
    let (fx, fy, cx, cy) = (
        k[0][0] as f64,
        k[1][1] as f64,
        k[0][2] as f64,
        k[1][2] as f64,
    );
    let s = -c[2];
    Some([(cx + fx * c[0] / s) as f32, (cy - fy * c[1] / s) as f32])
}

fn inverse3(a: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let cof = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        a[r0][c0] * a[r1][c1] - a[r0][c1] * a[r1][c0]
    };
    let det = a[0][0] * cof(0, 0) + a[0][1] * cof(0, 1) + a[0][2] * cof(0, 2);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    // inverse = adjugate / det; adjugate[i][j] = cofactor[j][i].
    Some(std::array::from_fn(|i| {
        std::array::from_fn(|j| cof(j, i) / det)
    }))
}
/// The cameras of a dataset's views, and their rays.
impl Dataset {
    /// Pose, intrinsics and image size of a view.
    pub fn camera(&self, scene: usize, view: usize) -> Result<Camera> {
        self.scene(scene)?.camera(view)
    }

    /// The world-space ray through the centre of pixel (column `u`, row `v`) of a view.
    pub fn ray(&self, scene: usize, view: usize, u: usize, v: usize) -> Result<Ray> {
        let cam = self.camera(scene, view)?;
        if u >= cam.width || v >= cam.height {
            return Err(Error::Unsupported(format!(
                "pixel (u={u}, v={v}) outside a {}x{} (W x H) image",
                cam.width, cam.height
            )));
        }
        Ok(cam.pixel_ray(u, v))
    }

    /// All `H * W` rays of a view, row-major (pixel `(u, v)` at index `v * W + u`).
    pub fn view_rays(&self, scene: usize, view: usize) -> Result<Rays> {
        Ok(self.camera(scene, view)?.rays())
    }
}

impl Scene<'_> {
    /// Pose, intrinsics and image size of a view.
    pub fn camera(&self, view: usize) -> Result<Camera> {
        let (height, width) = self.dataset().image_size();
        Ok(Camera {
            cam_to_world: self.cam_to_world(view)?,
            intrinsics: self.intrinsics(view)?,
            height,
            width,
        })
    }
}
