//! Cameras and rays.

use super::support::*;
use snerl_core::data::synth::SynthDataset;
use snerl_core::data::*;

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
                    (x - (u as f32 + 0.5)).abs() < 1e-3 && (y - (row as f32 + 0.5)).abs() < 1e-3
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
