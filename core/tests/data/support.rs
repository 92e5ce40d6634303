//! What the dataset tests share: temporary directories, the synthetic spec, edits.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use serde_json::Value;
use snerl_core::data::synth::{SynthDataset, SynthSpec};
use snerl_core::data::*;

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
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
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn spec() -> SynthSpec {
    SynthSpec {
        features: Some((2, 3, 4)),
        ..SynthSpec::default()
    }
}

/// Writes `ds` and opens it.
pub fn write_open(ds: &SynthDataset, tag: &str) -> (TempDir, snerl_core::Result<Dataset>) {
    let dir = TempDir::new(tag);
    ds.write(dir.path()).unwrap();
    let opened = Dataset::open(dir.path());
    (dir, opened)
}

/// Writes `ds` and validates it ([`check_dir`]); asserts that nothing the report finds
/// gets through [`Dataset::open`] and [`Dataset::scene`]: opening fails with the first
/// problem, or (a bulk-content problem) every scene of that problem's shard is refused.
pub fn report_of(ds: &SynthDataset, tag: &str) -> (TempDir, Report) {
    let dir = TempDir::new(tag);
    ds.write(dir.path()).unwrap();
    let report = check_dir(dir.path());
    assert_refused(dir.path(), &report);
    (dir, report)
}

pub fn assert_refused(dir: &Path, report: &Report) {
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

pub fn open_err(ds: &SynthDataset, tag: &str) -> String {
    let (_dir, r) = write_open(ds, tag);
    r.expect_err("open should fail").to_string()
}

pub fn edit_meta(dir: &Path, f: impl FnOnce(&mut Value)) {
    let p = dir.join("meta.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
}

/// The reader can be shared across threads (data loaders, Python bindings).
#[test]
pub fn dataset_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<Dataset>();
    check::<RaySampler>();
    check::<RayBatch>();
}

pub const SHARD1: &str = "shards/episode-00001.safetensors";
