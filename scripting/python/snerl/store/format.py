"""The dataset format v1 (docs/datasets.md): tensor names, dtypes, shapes, meta.json keys."""

from __future__ import annotations

import numpy as np

FORMAT = "snerl-dataset"
FORMAT_VERSION = 1
META_FILE = "meta.json"
SHARD_DIR = "shards"

DTYPES = {"u8": np.dtype(np.uint8), "f32": np.dtype(np.float32), "i32": np.dtype(np.int32),
          "f16": np.dtype(np.float16)}

# name -> (dtype code, shape with symbols: n scenes, V views, H, W, S state, A action,
# Gh, Gw, C feature grid). `semantic` is present iff has_semantic; `features` iff meta.features.
TENSORS = {
    "rgb": ("u8", ("n", "V", "H", "W", 3)),
    "semantic": ("u8", ("n", "V", "H", "W")),
    "cam_to_world": ("f32", ("n", "V", 4, 4)),
    "intrinsics": ("f32", ("n", "V", 3, 3)),
    "state": ("f32", ("n", "S")),
    "action": ("f32", ("n", "A")),
    "reward": ("f32", ("n",)),
    "success": ("u8", ("n",)),
    "episode": ("i32", ("n",)),
    "step": ("i32", ("n",)),
    "features": ("f16", ("n", "V", "Gh", "Gw", "C")),
}
OPTIONAL_TENSORS = {"semantic", "features"}

# meta.json key -> accepted Python types.
META_KEYS = {
    "format": str, "format_version": int, "task": str, "env_id": str, "versions": dict,
    "image_size": list, "num_views": int, "cameras": dict, "has_semantic": bool,
    "classes": list, "near": (int, float), "far": (int, float), "scene_bounds": list,
    "white_background": bool, "policy": str, "seed": int, "episodes": int,
    "steps_per_episode": int, "action_repeat": int, "state_dim": int, "action_dim": int,
    "shards": list, "features": (dict, type(None)),
}


def shard_name(episode: int) -> str:
    """Relative path of episode ``episode``'s shard."""
    return f"{SHARD_DIR}/episode-{episode:05d}.safetensors"


def expected_shape(name: str, meta: dict, scenes: int) -> tuple[int, ...]:
    """The shape tensor ``name`` must have in a shard of ``scenes`` scenes."""
    h, w = meta["image_size"]
    sizes = {"n": scenes, "V": meta["num_views"], "H": h, "W": w, "S": meta["state_dim"],
             "A": meta["action_dim"]}
    feats = meta.get("features")
    if feats:
        sizes.update({"Gh": feats["grid"][0], "Gw": feats["grid"][1], "C": feats["dim"]})
    return tuple(sizes[d] if isinstance(d, str) else d for d in TENSORS[name][1])


def required_tensors(meta: dict) -> list[str]:
    names = [n for n in TENSORS if n not in OPTIONAL_TENSORS]
    if meta.get("has_semantic"):
        names.append("semantic")
    if meta.get("features"):
        names.append("features")
    return names
