//! Content errors: what validation finds, and that no reader gets past them.

use super::support::*;
use serde_json::json;
use snerl_core::data::synth::{RawTensor, SynthDataset};
use snerl_core::data::*;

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
        p.contains("cam_to_world[scene 0 (dataset scene 3), view 1]: rotation determinant is -1"),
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
        all.contains("episode: episode 0 is also the episode of shards/episode-00000.safetensors"),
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
