//! Structural errors: what opening refuses (meta.json, tensors, dtypes, shapes).

use super::support::*;
use serde_json::{json, Value};
use snerl_core::data::synth::{RawTensor, SynthDataset};
use snerl_core::data::*;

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
