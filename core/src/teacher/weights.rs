//! Finding and reading ViT weights: a safetensors file in timm's layout (`cls_token`,
//! `pos_embed`, `patch_embed.proj.weight`, `blocks.{i}.attn.qkv.weight`, ...). Nothing is
//! downloaded at run time.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::Dtype;
use safetensors::SafeTensors;

use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Environment variable naming the weights file.
pub const WEIGHTS_ENV: &str = "SNERL_DINO_WEIGHTS";

/// Where a weights file is looked for, in order: an explicit path, [`WEIGHTS_ENV`], then the
/// Hugging Face cache for `hf_repo` (honouring `HF_HUB_CACHE` and `HF_HOME`).
/// `env` reads a variable (tests pass their own; production passes `std::env::var_os`).
pub fn resolve(
    explicit: Option<&Path>,
    hf_repo: Option<&str>,
    env: &dyn Fn(&str) -> Option<std::ffi::OsString>,
) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return existing(p, "the weights path given");
    }
    if let Some(p) = env(WEIGHTS_ENV) {
        return existing(Path::new(&p), WEIGHTS_ENV);
    }
    let mut tried = Vec::new();
    if let Some(repo) = hf_repo {
        let cache = hub_cache(env);
        let snapshots = cache
            .join(format!("models--{}", repo.replace('/', "--")))
            .join("snapshots");
        if let Some(found) = newest_snapshot_file(&snapshots, "model.safetensors") {
            return Ok(found);
        }
        tried.push(format!("{}/*/model.safetensors", snapshots.display()));
    }
    Err(Error::Unsupported(missing_message(hf_repo, &tried)))
}

fn existing(p: &Path, source: &str) -> Result<PathBuf> {
    if p.is_file() {
        Ok(p.to_path_buf())
    } else {
        Err(Error::invalid(
            p,
            "weights",
            format!("no such file (from {source})"),
        ))
    }
}

/// The hub cache directory: `HF_HUB_CACHE`, else `HF_HOME/hub`, else
/// `$XDG_CACHE_HOME/huggingface/hub`, else `~/.cache/huggingface/hub` (huggingface_hub's order).
pub fn hub_cache(env: &dyn Fn(&str) -> Option<std::ffi::OsString>) -> PathBuf {
    if let Some(p) = env("HF_HUB_CACHE") {
        return PathBuf::from(p);
    }
    if let Some(p) = env("HF_HOME") {
        return PathBuf::from(p).join("hub");
    }
    let base = env("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| env("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"));
    base.join("huggingface").join("hub")
}

/// `snapshots/<rev>/<file>` for the most recently modified revision holding `file`.
fn newest_snapshot_file(snapshots: &Path, file: &str) -> Option<PathBuf> {
    let entries = std::fs::read_dir(snapshots).ok()?;
    entries
        .filter_map(|e| e.ok())
        .map(|e| e.path().join(file))
        .filter(|p| p.is_file())
        .max_by_key(|p| p.metadata().and_then(|m| m.modified()).ok())
}

fn missing_message(hf_repo: Option<&str>, tried: &[String]) -> String {
    let repo = hf_repo.unwrap_or("timm/vit_small_patch8_224.dino");
    format!(
        "no DINO weights found (looked for a path setting, ${WEIGHTS_ENV}{}{}). snerl never downloads \
         at run time: on a machine with internet run `huggingface-cli download {repo} model.safetensors` \
         (or `hf download {repo} model.safetensors`), then copy the Hugging Face cache or the file \
         here and pass its path (--weights, \"weights\" in the config, or ${WEIGHTS_ENV})",
        if tried.is_empty() { "" } else { ", " },
        tried.join(", ")
    )
}

/// All tensors of a safetensors file as f32 (F32, F16 and BF16 are accepted).
pub fn read_f32_tensors(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| Error::invalid(path, "file", format!("not a safetensors file: {e}")))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        let d = view.data();
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => d
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::F16 => d
                .chunks_exact(2)
                .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            Dtype::BF16 => d
                .chunks_exact(2)
                .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            other => {
                return Err(Error::invalid(
                    path,
                    &name,
                    format!("dtype {other:?}, expected F32, F16 or BF16"),
                ))
            }
        };
        out.insert(name, Tensor::from_vec(data, view.shape()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::OsString;

    fn env_of(pairs: Vec<(&'static str, PathBuf)>) -> impl Fn(&str) -> Option<OsString> {
        move |k| {
            pairs
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.clone().into_os_string())
        }
    }

    #[test]
    fn finds_weights_in_the_hub_cache_and_explains_when_missing() {
        let root = std::env::temp_dir().join(format!("snerl-hub-{}", std::process::id()));
        let snap = root.join("hub/models--timm--vit_small_patch8_224.dino/snapshots/abc");
        std::fs::create_dir_all(&snap).unwrap();
        let file = snap.join("model.safetensors");
        std::fs::write(&file, b"x").unwrap();
        let env = env_of(vec![("HF_HOME", root.clone())]);
        let found = resolve(None, Some("timm/vit_small_patch8_224.dino"), &env).unwrap();
        assert_eq!(found, file);
        let env = env_of(vec![("HF_HUB_CACHE", root.join("elsewhere"))]);
        let e = resolve(None, Some("timm/vit_small_patch8_224.dino"), &env)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("huggingface-cli download timm/vit_small_patch8_224.dino model.safetensors"),
            "{e}"
        );
        assert!(
            e.contains("elsewhere/models--timm--vit_small_patch8_224.dino/snapshots"),
            "{e}"
        );
        let env = env_of(vec![(WEIGHTS_ENV, root.join("nope.safetensors"))]);
        let e = resolve(None, None, &env).unwrap_err().to_string();
        assert!(
            e.contains("nope.safetensors") && e.contains(WEIGHTS_ENV),
            "{e}"
        );
        std::fs::remove_dir_all(root).unwrap();
    }
}
