"""Full validation of a dataset directory, standalone (numpy + safetensors only).

Every problem is reported as an :class:`Issue` naming the file, the field or tensor, the index
(scene, view, ...) where it applies, and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors.numpy import load as st_load

from snerl.store.dataset import DatasetError, read_meta
from snerl.store.format import (DTYPES, META_FILE, META_KEYS, TENSORS, expected_shape,
                                required_tensors, shard_name)
from snerl.store.io import sha256_bytes

ROT_TOL = 1e-3  # float32 poses: |R R^T - I| stays ~1e-6; 1e-3 catches real errors only


@dataclass(frozen=True)
class Issue:
    file: str
    field: str
    message: str
    index: tuple | None = None

    def __str__(self) -> str:
        where = f" index {list(self.index)}" if self.index is not None else ""
        return f"{self.file}: {self.field}{where}: {self.message}"


def validate(root) -> list[Issue]:
    """All problems found in the dataset at ``root`` (an empty list means valid)."""
    root = Path(root)
    try:
        meta = read_meta(root)
    except DatasetError as e:
        return [Issue(META_FILE, "meta.json", str(e))]
    issues = _check_meta(meta)
    if any(i.field in ("image_size", "num_views", "state_dim", "action_dim", "shards",
                       "classes", "has_semantic", "features") for i in issues):
        return issues  # shapes cannot be checked without these
    for k, entry in enumerate(meta["shards"]):
        issues += _check_shard(root, meta, k, entry)
    return issues


def _check_meta(meta: dict) -> list[Issue]:
    out = []
    for key, types in META_KEYS.items():
        if key not in meta:
            out.append(Issue(META_FILE, key, "missing"))
        elif not isinstance(meta[key], types) or (types is int and isinstance(meta[key], bool)):
            out.append(Issue(META_FILE, key, f"expected {_type_names(types)}, got "
                                             f"{type(meta[key]).__name__}"))
    if out:
        return out
    size = meta["image_size"]
    if len(size) != 2 or not all(isinstance(s, int) and s > 0 for s in size):
        out.append(Issue(META_FILE, "image_size", f"expected [H, W] positive ints, got {size}"))
    if meta["num_views"] < 1:
        out.append(Issue(META_FILE, "num_views", f"expected >= 1, got {meta['num_views']}"))
    names = meta["cameras"].get("names")
    if not isinstance(names, list) or len(names) != meta["num_views"]:
        out.append(Issue(META_FILE, "cameras.names",
                         f"expected a list of num_views={meta['num_views']} names, got {names}"))
    if not meta["classes"] or len(meta["classes"]) > 256:
        out.append(Issue(META_FILE, "classes", f"expected 1..256 names, got "
                                               f"{len(meta['classes'])}"))
    if not (0 < meta["near"] < meta["far"]):
        out.append(Issue(META_FILE, "near/far", f"expected 0 < near < far, got "
                                                f"{meta['near']}, {meta['far']}"))
    out += _check_shard_list(meta)
    return out


def _check_shard_list(meta: dict) -> list[Issue]:
    out, seen = [], set()
    for k, entry in enumerate(meta["shards"]):
        if not isinstance(entry, dict) or not {"file", "scenes", "sha256"} <= set(entry):
            out.append(Issue(META_FILE, "shards", "expected {file, scenes, sha256}", (k,)))
        elif entry["file"] in seen:
            out.append(Issue(META_FILE, "shards", f"file {entry['file']} listed twice", (k,)))
        else:
            seen.add(entry["file"])
    if len(meta["shards"]) > meta["episodes"]:
        out.append(Issue(META_FILE, "shards", f"{len(meta['shards'])} shards listed but "
                                              f"episodes = {meta['episodes']}"))
    return out


def _check_shard(root: Path, meta: dict, k: int, entry: dict) -> list[Issue]:
    file = entry["file"]
    path = root / file
    if not path.is_file():
        return [Issue(file, "file", "listed in meta.json but missing")]
    data = path.read_bytes()
    issues = []
    if sha256_bytes(data) != entry["sha256"]:
        issues.append(Issue(file, "sha256", f"file hashes to {sha256_bytes(data)[:16]}..., "
                                            f"meta.json says {str(entry['sha256'])[:16]}..."))
    try:
        tensors = st_load(data)
    except Exception as e:  # safetensors raises its own error types
        return issues + [Issue(file, "file", f"not a readable safetensors file ({e})")]
    scenes = int(entry["scenes"])
    issues += _check_tensor_set(file, meta, tensors, scenes)
    if not issues:  # values are only meaningful once names, dtypes and shapes are right
        episode = _episode_of(file)
        issues += _check_values(file, meta, tensors, episode)
    return issues


def _check_tensor_set(file: str, meta: dict, tensors: dict, scenes: int) -> list[Issue]:
    out = []
    required = required_tensors(meta)
    for name in required:
        if name not in tensors:
            out.append(Issue(file, name, "tensor missing"))
            continue
        arr = tensors[name]
        want = DTYPES[TENSORS[name][0]]
        if arr.dtype != want:
            out.append(Issue(file, name, f"expected dtype {want}, got {arr.dtype}"))
        shape = expected_shape(name, meta, scenes)
        if arr.shape != shape:
            out.append(Issue(file, name, f"expected shape {list(shape)}, got {list(arr.shape)}"))
    for name in set(tensors) - set(required):
        out.append(Issue(file, name, "unexpected tensor (not in format v1 or not announced "
                                     "by meta.json)"))
    return out


def _check_values(file: str, meta: dict, t: dict, episode: int | None) -> list[Issue]:
    out = []
    out += _check_poses(file, t["cam_to_world"])
    out += _check_intrinsics(file, t["intrinsics"])
    for name in ("state", "action", "reward"):
        bad = np.argwhere(~np.isfinite(t[name]))
        if len(bad):
            out.append(Issue(file, name, "non-finite value", tuple(int(i) for i in bad[0])))
    bad = np.argwhere(t["success"] > 1)
    if len(bad):
        out.append(Issue(file, "success", f"expected 0 or 1, got {t['success'][bad[0][0]]}",
                         (int(bad[0][0]),)))
    if "semantic" in t:
        ncls = len(meta["classes"])
        bad = np.argwhere(t["semantic"] >= ncls)
        if len(bad):
            idx = tuple(int(i) for i in bad[0])
            out.append(Issue(file, "semantic", f"class id {t['semantic'][idx]} >= number of "
                                               f"classes {ncls}", idx))
    if episode is not None and np.any(t["episode"] != episode):
        i = int(np.argmax(t["episode"] != episode))
        out.append(Issue(file, "episode", f"expected {episode}, got {t['episode'][i]}", (i,)))
    steps = np.arange(len(t["step"]), dtype=np.int32)
    if np.any(t["step"] != steps):
        i = int(np.argmax(t["step"] != steps))
        out.append(Issue(file, "step", f"expected {i}, got {t['step'][i]}", (i,)))
    if "features" in t and not np.all(np.isfinite(t["features"])):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(t["features"]))[0])
        out.append(Issue(file, "features", "non-finite value", idx))
    return out


def _check_poses(file: str, poses: np.ndarray) -> list[Issue]:
    p = poses.astype(np.float64)
    finite = np.isfinite(p).all(axis=(-1, -2))
    if not finite.all():
        return [Issue(file, "cam_to_world", "non-finite pose", _first(~finite))]
    out = []
    last = np.abs(p[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    if (last > 1e-6).any():
        idx = _first(last > 1e-6)
        out.append(Issue(file, "cam_to_world", f"last row must be [0, 0, 0, 1], got "
                                               f"{poses[idx][3].tolist()}", idx))
    rot = p[..., :3, :3]
    err = np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(rot)
    bad = (err > ROT_TOL) | (det < 0)
    if bad.any():
        idx = _first(bad)
        out.append(Issue(file, "cam_to_world", f"rotation not orthonormal with det +1 "
                                               f"(max |R R^T - I| = {err[idx]:.3g}, "
                                               f"det = {det[idx]:.3g})", idx))
    return out


def _check_intrinsics(file: str, k: np.ndarray) -> list[Issue]:
    k = k.astype(np.float64)
    finite = np.isfinite(k).all(axis=(-1, -2))
    if not finite.all():
        return [Issue(file, "intrinsics", "non-finite value", _first(~finite))]
    fx, fy = k[..., 0, 0], k[..., 1, 1]
    zeros = np.abs(k[..., [0, 1, 2, 2], [1, 0, 0, 1]]).max(axis=-1)
    bad = (fx <= 0) | (fy <= 0) | (zeros > 0) | (k[..., 2, 2] != 1)
    if bad.any():
        idx = _first(bad)
        return [Issue(file, "intrinsics", "expected [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, "
                                          f"fy > 0, got {k[idx].tolist()}", idx)]
    return []


def _first(mask: np.ndarray) -> tuple:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _episode_of(file: str) -> int | None:
    stem = Path(file).stem
    try:
        episode = int(stem.split("-")[-1])
    except ValueError:
        return None
    return episode if shard_name(episode) == file else None


def _type_names(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return " or ".join("null" if t is type(None) else t.__name__ for t in types)


def format_issues(issues: list[Issue]) -> str:
    return "\n".join(str(i) for i in issues)


__all__ = ["Issue", "validate", "format_issues", "ROT_TOL"]
