"""Writing and reading snerl datasets (format v1, docs/datasets.md) with numpy only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from snerl.errors import DatasetError
from snerl.store.format import (DTYPES, FORMAT, FORMAT_VERSION, META_FILE, SHARD_DIR, TENSORS,
                                expected_shape, required_tensors, shard_name)
from snerl.store.io import atomic_write_bytes, atomic_write_json, sha256_bytes, sha256_file


def canonical_safetensors(data: bytes) -> bytes:
    """``data`` (a safetensors file) with its header's ``__metadata__`` keys sorted.

    safetensors' ``save`` serialises the metadata from a Rust ``HashMap``, whose iteration order
    is random per map: the same tensors and metadata would give different bytes from one call
    to the next. Sorting makes a shard's bytes a function of its content alone.
    """
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + n])
    out = {}
    if "__metadata__" in header:
        out["__metadata__"] = dict(sorted(header.pop("__metadata__").items()))
    out.update(header)
    text = json.dumps(out, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)
    if len(text) != n:
        raise AssertionError("canonical safetensors header changed length")
    return n.to_bytes(8, "little") + text + data[8 + n:]


# safetensors dtype codes -> numpy (those snerl shards use).
_NUMPY_DTYPES = {"U8": np.uint8, "I32": np.int32, "I64": np.int64, "F16": np.float16, "F32": np.float32,
                 "F64": np.float64, "BOOL": np.bool_}


def mapped_safetensors(path: Path) -> dict[str, np.memmap]:
    """Every tensor of the safetensors file ``path`` as a copy-on-write memory map (the format:
    an 8-byte little-endian header length, a JSON header of dtypes, shapes and byte ranges,
    then the data). safetensors' numpy API reads tensors into memory; this maps them."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        try:
            header = json.loads(f.read(n)) if 8 + n <= size else None
        except ValueError:
            header = None
    if not isinstance(header, dict):
        raise DatasetError(f"{path}: not a safetensors file (header of {n} bytes in a file of {size})")
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        if t["dtype"] not in _NUMPY_DTYPES:
            raise DatasetError(f"{path}: tensor {name}: dtype {t['dtype']}, expected one of {sorted(_NUMPY_DTYPES)}")
        begin, end = t["data_offsets"]
        shape = tuple(t["shape"])
        if 8 + n + end > size:
            raise DatasetError(f"{path}: tensor {name}: bytes {begin}..{end} of the data, but the file holds "
                               f"{size - 8 - n} (truncated?)")
        if end == begin:  # numpy cannot map zero bytes
            out[name] = np.zeros(shape, _NUMPY_DTYPES[t["dtype"]])
            continue
        out[name] = np.memmap(path, dtype=_NUMPY_DTYPES[t["dtype"]], mode="c", offset=8 + n + begin, shape=shape)
    return out


def read_meta(root: Path) -> dict:
    """Parse ``root/meta.json``; raises :class:`DatasetError` when missing or not JSON."""
    path = Path(root) / META_FILE
    if not path.is_file():
        raise DatasetError(f"{path}: missing (not a snerl dataset directory?)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DatasetError(f"{path}: field 'format': expected {FORMAT!r}, got "
                           f"{meta.get('format') if isinstance(meta, dict) else meta!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: field 'format_version': expected {FORMAT_VERSION}, got "
                           f"{meta.get('format_version')!r}")
    return meta


class DatasetWriter:
    """Writes one shard per episode, then rewrites meta.json, both atomically.

    ``meta`` holds every meta.json key except ``shards`` (format and version are filled in).
    Opening an existing directory resumes it: its listed shards are kept untouched and
    :meth:`done` tells which episodes exist; the fixed fields must agree with ``meta``.
    """

    def __init__(self, root, meta: dict):
        self.root = Path(root)
        (self.root / SHARD_DIR).mkdir(parents=True, exist_ok=True)
        self.meta = {"format": FORMAT, "format_version": FORMAT_VERSION, **meta}
        self.meta.setdefault("features", None)
        self.shards: dict[int, dict] = {}
        if (self.root / META_FILE).exists():
            self._resume(read_meta(self.root))
        self._write_meta()

    def done(self) -> set[int]:
        """Episode indices already written (listed in meta.json)."""
        return set(self.shards)

    def write_episode(self, episode: int, arrays: dict[str, np.ndarray]) -> dict:
        """Write episode ``episode`` (tensors per docs/datasets.md) and list it in meta.json."""
        if episode in self.shards:
            raise DatasetError(f"{self.root / shard_name(episode)}: episode {episode} is "
                               "already written; existing shards are never rewritten")
        if self.meta.get("features"):
            raise DatasetError(f"{self.root / META_FILE}: features: the dataset has teacher features, which a new "
                               f"episode {episode} would lack; collect into a new directory (or remove the "
                               "features with `snerl teacher run --force` after collecting)")
        scenes = int(arrays["rgb"].shape[0])
        tensors = self._checked(arrays, scenes, shard_name(episode))
        data = canonical_safetensors(
            st_save(tensors, metadata={"format": FORMAT, "episode": str(episode)}))
        atomic_write_bytes(self.root / shard_name(episode), data)
        entry = {"file": shard_name(episode), "scenes": scenes, "sha256": sha256_bytes(data)}
        self.shards[episode] = entry
        self._write_meta()
        return entry

    def _checked(self, arrays, scenes: int, where: str) -> dict[str, np.ndarray]:
        out = {}
        for name in required_tensors(self.meta):
            if name not in arrays:
                raise DatasetError(f"{where}: tensor {name!r} missing")
            want = DTYPES[TENSORS[name][0]]
            arr = np.ascontiguousarray(arrays[name])
            if arr.dtype != want:
                raise DatasetError(f"{where}: tensor {name!r}: expected dtype {want}, "
                                   f"got {arr.dtype}")
            shape = expected_shape(name, self.meta, scenes)
            if arr.shape != shape:
                raise DatasetError(f"{where}: tensor {name!r}: expected shape {list(shape)}, "
                                   f"got {list(arr.shape)}")
            out[name] = arr
        return out

    def _resume(self, old: dict) -> None:
        for key in ("task", "env_id", "image_size", "num_views", "cameras", "has_semantic",
                    "classes", "policy", "seed", "steps_per_episode", "action_repeat",
                    "white_background", "state_dim", "action_dim"):
            if key in self.meta and json.loads(json.dumps(self.meta[key])) != old.get(key):
                raise DatasetError(
                    f"{self.root / META_FILE}: field {key!r} is {old.get(key)!r} but this "
                    f"collection asks for {self.meta[key]!r}; use a new directory")
        for entry in old.get("shards", []):
            episode = int(Path(entry["file"]).stem.split("-")[-1])
            self.shards[episode] = entry
        # The teacher's features stay listed: resuming a finished dataset leaves it as it is.
        if old.get("features"):
            self.meta["features"] = old["features"]

    def _write_meta(self) -> None:
        meta = dict(self.meta)
        meta["shards"] = [self.shards[e] for e in sorted(self.shards)]
        atomic_write_json(self.root / META_FILE, meta)


class Dataset:
    """Read a dataset: ``len(ds)`` episodes, ``ds.episode(i)`` -> dict of numpy arrays."""

    def __init__(self, root):
        self.root = Path(root)
        self.meta = read_meta(self.root)
        self.shards = list(self.meta.get("shards", []))

    def __len__(self) -> int:
        return len(self.shards)

    @property
    def num_scenes(self) -> int:
        return sum(int(s["scenes"]) for s in self.shards)

    @property
    def classes(self) -> list[str]:
        return list(self.meta["classes"])

    def episode(self, index: int, verify: bool = False) -> dict[str, np.ndarray]:
        """Tensors of the ``index``-th listed shard (``verify``: check its sha256 first)."""
        entry = self.shards[index]
        path = self.root / entry["file"]
        data = path.read_bytes()
        if verify and sha256_bytes(data) != entry["sha256"]:
            raise DatasetError(f"{path}: sha256 mismatch with meta.json")
        return st_load(data)

    def episode_mapped(self, index: int) -> dict[str, np.memmap]:
        """Tensors of the ``index``-th listed shard, memory-mapped from its file (copy on write:
        pages are read when used, nothing is loaded whole; writes stay private)."""
        path = self.root / self.shards[index]["file"]
        return mapped_safetensors(path)

    def __iter__(self):
        for i in range(len(self)):
            yield self.episode(i)

    def verify_checksums(self) -> list[str]:
        """Files whose sha256 differs from meta.json (empty when all match)."""
        return [s["file"] for s in self.shards
                if sha256_file(self.root / s["file"]) != s["sha256"]]
