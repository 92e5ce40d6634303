"""Teacher features in a dataset: computed once for every view, stored in the shards.

``run(DIR, teacher)`` adds the ``features`` tensor (f16 ``[n, V, Gh, Gw, C]`` at the teacher's
grid resolution, optionally PCA-reduced to ``k`` channels) to every shard and sets meta.json's
``features`` entry (docs/datasets.md, docs/teacher.md). The work is resumable and never leaves
a shard half-written:

1. per shard, the full features go to ``DIR/teacher-work/episode-XXXXX.features.safetensors``
   (atomic; a rerun skips shards already staged; ``run.json`` there pins the settings);
2. with PCA, mean and basis come from the exact covariance of all staged features;
3. per shard, the new shard (its tensors plus ``features``) is written next to it as
   ``NAME.new`` (atomic; not listed in meta.json, so readers ignore it);
4. each ``NAME.new`` is renamed over its shard, then meta.json is rewritten with the new
   sha256s and the ``features`` entry, and the staging directory is removed.

Only step 4 (renames, milliseconds) leaves the directory inconsistent if interrupted; a rerun
finishes it from the staged files.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from safetensors.numpy import load as st_load
from safetensors.numpy import load_file as st_load_file
from safetensors.numpy import save as st_save

from snerl.store.dataset import DatasetError, canonical_safetensors, read_meta
from snerl.store.format import FORMAT, META_FILE
from snerl.store.io import atomic_write_bytes, atomic_write_json, fsync_dir, sha256_bytes

STAGE_DIR = "teacher-work"
RUN_FILE = "run.json"


def make_teacher(arch: str = "dino_vits8", weights=None, stride: int = 4, facet: str = "key",
                 layer: int | None = None, random_seed: int | None = None, mean=None, std=None):
    """A ``snerl._snerl.DinoTeacher`` (weights: path, ``$SNERL_DINO_WEIGHTS`` or the HF cache).
    ``mean``/``std``: three numbers each (default the reference code's 0.45 / 0.225)."""
    from snerl import _snerl

    return _snerl.DinoTeacher(arch=arch, weights=None if weights is None else str(weights),
                              stride=stride, facet=facet, layer=layer, random_seed=random_seed,
                              mean=mean, std=std)


def _staged_path(stage: Path, shard_file: str) -> Path:
    return stage / (Path(shard_file).stem + ".features.safetensors")


def _settings(teacher, meta: dict, pca: int | None) -> dict:
    h, w = meta["image_size"]
    return {"teacher": teacher.name, "config": teacher.config(), "grid": list(teacher.grid(h, w)),
            "dim": teacher.feature_dim, "pca": pca}


def _open_stage(root: Path, settings: dict) -> Path:
    """The staging directory, created or resumed; settings must match a resumed run's."""
    stage = root / STAGE_DIR
    run_file = stage / RUN_FILE
    if run_file.exists():
        old = json.loads(run_file.read_text())
        if old != json.loads(json.dumps(settings)):
            raise DatasetError(
                f"{run_file}: an interrupted teacher run with other settings ({old}) is staged "
                f"here; rerun with those settings to finish it, or delete {stage} to start over")
    else:
        stage.mkdir(exist_ok=True)
        atomic_write_json(run_file, settings)
    return stage


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="img", desc="teacher", disable=not enabled,
                file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


def _shard_features(teacher, rgb: np.ndarray, batch: int, bar) -> np.ndarray:
    """rgb u8 [n, V, H, W, 3] -> f16 [n, V, Gh, Gw, C], ``batch`` images per call."""
    n, v = rgb.shape[:2]
    flat = rgb.reshape((n * v,) + rgb.shape[2:])
    out = []
    for start in range(0, n * v, batch):
        chunk = np.ascontiguousarray(flat[start:start + batch])
        out.append(teacher.features_rgb(chunk).astype(np.float16))
        bar.update(len(chunk))
    f = np.concatenate(out)
    return f.reshape((n, v) + f.shape[1:])


def _stage_features(root, stage, meta, teacher, batch, progress, max_shards) -> tuple[bool, int]:
    """Step 1; returns (finished, images computed): not finished when stopped by ``max_shards``."""
    shards = meta["shards"]
    views = meta["num_views"]
    todo = [s for s in shards if not _staged_path(stage, s["file"]).exists()]
    done_images = sum(int(s["scenes"]) * views for s in shards if s not in todo)
    total = sum(int(s["scenes"]) * views for s in shards)
    with _progress(total, done_images, progress) as bar:
        computed = 0
        for k, entry in enumerate(todo):
            if max_shards is not None and k >= max_shards:
                return False, computed
            rgb = st_load((root / entry["file"]).read_bytes())["rgb"]
            feats = _shard_features(teacher, rgb, batch, bar)
            data = canonical_safetensors(st_save({"features": feats}, metadata={"shard": entry["file"]}))
            atomic_write_bytes(_staged_path(stage, entry["file"]), data)
            computed += feats.shape[0] * feats.shape[1]
    return True, computed


def fit_pca(files: list[Path], k: int) -> dict:
    """Mean [C] and the top-``k`` principal directions [k, C] of all feature vectors in the
    staged ``files``, from the exact f64 covariance; each direction's largest entry is made
    positive so the basis is deterministic."""
    total, s, ss = 0, None, None
    for f in files:
        x = st_load_file(str(f))["features"].astype(np.float64)
        x = x.reshape(-1, x.shape[-1])
        s = x.sum(0) if s is None else s + x.sum(0)
        ss = x.T @ x if ss is None else ss + x.T @ x
        total += x.shape[0]
    if s is None or k > s.shape[0]:
        raise DatasetError(f"pca: cannot reduce {0 if s is None else s.shape[0]} channels to {k}")
    mean = s / total
    cov = ss / total - np.outer(mean, mean)
    vals, vecs = np.linalg.eigh(cov)
    basis = vecs[:, np.argsort(vals)[::-1][:k]].T
    signs = np.sign(basis[np.arange(k), np.abs(basis).argmax(1)])
    basis = basis * signs[:, None]
    return {"mean": mean.astype(np.float32).tolist(), "basis": basis.astype(np.float32).tolist()}


def _reduce(feats: np.ndarray, pca: dict | None) -> np.ndarray:
    if pca is None:
        return feats
    mean = np.asarray(pca["mean"], np.float32)
    basis = np.asarray(pca["basis"], np.float32)
    return ((feats.astype(np.float32) - mean) @ basis.T).astype(np.float16)


def _new_shard_bytes(root: Path, entry: dict, feats: np.ndarray) -> bytes:
    """The shard's tensors (any old ``features`` replaced) plus ``feats``, canonical header."""
    path = root / entry["file"]
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    metadata = json.loads(data[8:8 + n]).get("__metadata__") or {"format": FORMAT}
    tensors = {k: v for k, v in st_load(data).items() if k != "features"}
    tensors["features"] = np.ascontiguousarray(feats)
    return canonical_safetensors(st_save(tensors, metadata=metadata))


def run(root, teacher, pca: int | None = None, batch: int = 8, force: bool = False,
        progress: bool = True, max_shards: int | None = None) -> dict | None:
    """Compute and store teacher features for every view of the dataset at ``root``.

    ``pca``: reduce to that many channels (basis stored in meta.json). ``force``: replace
    existing features. ``max_shards``: stop after staging that many shards (returns None; a
    later call resumes). Returns the meta.json ``features`` entry, the dataset's image count,
    the images computed by this call (fewer when resuming) and the seconds they took.
    """
    root = Path(root)
    _refuse_invalid(root)
    meta = read_meta(root)
    if meta.get("features") and not force and not (root / STAGE_DIR).exists():
        raise DatasetError(f"{root / META_FILE}: features already present "
                           f"({meta['features'].get('teacher')}); pass force to recompute")
    settings = _settings(teacher, meta, pca)
    stage = _open_stage(root, settings)
    t0 = time.perf_counter()
    finished, computed = _stage_features(root, stage, meta, teacher, batch, progress, max_shards)
    if not finished:
        return None
    elapsed = time.perf_counter() - t0
    staged = [_staged_path(stage, s["file"]) for s in meta["shards"]]
    basis = fit_pca(staged, pca) if pca else None
    entry = {"teacher": teacher.name, "dim": pca or teacher.feature_dim,
             "grid": settings["grid"], "dtype": "f16", "pca": basis}
    _commit(root, meta, staged, entry)
    images = sum(int(s["scenes"]) for s in meta["shards"]) * meta["num_views"]
    return {"features": entry, "images": images, "computed": computed, "seconds": elapsed}


def _refuse_invalid(root: Path) -> None:
    """The teacher rewrites every shard (and its checksum): it first checks the whole dataset,
    so that it never stamps a valid checksum on corrupt data."""
    from snerl import _snerl

    _snerl.check_dataset(str(root))


def _commit(root: Path, meta: dict, staged: list[Path], entry: dict) -> None:
    """Steps 3 and 4: new shards beside the old, renames, meta.json, staging removed."""
    shards = []
    for s, f in zip(meta["shards"], staged):
        feats = _reduce(st_load_file(str(f))["features"], entry["pca"])
        data = _new_shard_bytes(root, s, feats)
        atomic_write_bytes(root / (s["file"] + ".new"), data)
        shards.append({**s, "sha256": sha256_bytes(data)})
    for s in meta["shards"]:
        os.replace(root / (s["file"] + ".new"), root / s["file"])
    fsync_dir(root / Path(meta["shards"][0]["file"]).parent if meta["shards"] else root)
    atomic_write_json(root / META_FILE, {**meta, "shards": shards, "features": entry})
    shutil.rmtree(root / STAGE_DIR)


def storage_bytes(scenes: int, views: int, grid: tuple[int, int], channels: int) -> int:
    """Bytes of f16 features for ``scenes`` scenes of ``views`` views."""
    return scenes * views * grid[0] * grid[1] * channels * 2


__all__ = ["run", "make_teacher", "fit_pca", "storage_bytes", "STAGE_DIR"]
