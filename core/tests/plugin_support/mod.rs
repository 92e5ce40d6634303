//! Finds the plugin libraries the plugin tests load. They are built before the tests (a test
//! cannot run cargo itself: `cargo test` holds the build directory's lock) by
//! `bash scripting/build_plugins.sh`, into `target/plugins/release` (where the extension's
//! build.rs builds SNeRL's plugins); tests/run_all.sh runs it.

use std::path::{Path, PathBuf};

/// Directories searched: `SNERL_TEST_PLUGIN_DIR`, then `$CARGO_TARGET_DIR` and the
/// workspace's `target/plugins/` and `target/`, each with `release/` and `debug/`.
fn search_dirs() -> Vec<PathBuf> {
    // The workspace root: the nearest ancestor of the testing crate with a Cargo.lock.
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let root = manifest
        .ancestors()
        .skip(1)
        .find(|d| d.join("Cargo.lock").is_file())
        .unwrap_or(manifest)
        .to_path_buf();
    let mut targets = vec![];
    if let Some(d) = std::env::var_os("SNERL_TEST_PLUGIN_DIR") {
        targets.push(PathBuf::from(d));
    }
    let mut bases = vec![];
    if let Some(t) = std::env::var_os("CARGO_TARGET_DIR") {
        let t = PathBuf::from(t);
        bases.push(if t.is_absolute() { t } else { root.join(t) });
    }
    bases.push(root.join("target").join("plugins"));
    bases.push(root.join("target"));
    for b in bases {
        targets.push(b.join("release"));
        targets.push(b.join("debug"));
    }
    targets
}

/// The newest `lib{name}.so` (or platform equivalent) found; panics with build instructions.
pub fn plugin_library(name: &str) -> PathBuf {
    let file = format!(
        "{}{name}{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    );
    let dirs = search_dirs();
    dirs.iter()
        .map(|d| d.join(&file))
        .filter(|p| p.is_file())
        .max_by_key(|p| p.metadata().and_then(|m| m.modified()).ok())
        .unwrap_or_else(|| {
            panic!(
                "plugin library {file} not found in {dirs:?}: build the plugins first \
                 (bash scripting/build_plugins.sh)"
            )
        })
}
