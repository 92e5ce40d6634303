"""Where pretraining reads its scenes from: a snerl dataset directory (memory-mapped by the
engine), or a LeRobot dataset read frame by frame through LeRobot's own loader, without a
conversion step.

A scene source is what ``snerl._snerl.Trainer`` takes in place of a dataset path: an object
with ``meta`` (the fields of a snerl ``meta.json`` that pretraining reads: ``image_size``,
``num_views``, ``near``, ``far``, ``has_semantic``, ``classes``, ``white_background``,
``features``), ``name`` (what errors and checkpoints call it), ``__len__`` (scenes) and
``scene(i)`` returning ``{"rgb": u8 [V, H, W, 3], "cam_to_world": f32 [V, 4, 4],
"intrinsics": f32 [V, 3, 3]}`` (and ``"semantic": u8 [V, H, W]`` when ``has_semantic``).
:func:`open_scenes` turns a command line's dataset argument into one of them.

Reading a LeRobot dataset directly costs a decode of every view of a scene at every step; a
converted dataset (``snerl import-lerobot``) is read from memory-mapped shards
(docs/datasets.md measures both).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

LEROBOT_PREFIX = "lerobot:"


def open_scenes(spec, *, cameras=None, calibration=None, image_size=None):
    """The scenes of ``spec``: ``lerobot:ROOT`` (a local LeRobot v3 dataset; ``cameras``,
    ``calibration`` and ``image_size`` as for ``snerl import-lerobot``), a scene source
    (returned as it is) or the path of a snerl dataset (the engine's ``Dataset``)."""
    if isinstance(spec, str) and spec.startswith(LEROBOT_PREFIX):
        return LeRobotScenes(spec[len(LEROBOT_PREFIX):], cameras=cameras, calibration=calibration,
                             image_size=image_size)
    if hasattr(spec, "scene"):
        return spec
    from snerl import _snerl

    return _snerl.Dataset(str(spec))


def source_name(spec) -> str:
    """What a run's summary and checkpoint call the scenes of ``spec``."""
    return spec.name if hasattr(spec, "scene") else str(spec)


class LeRobotScenes:
    """The frames of the local LeRobot dataset at ``root`` as pretraining scenes, read
    through ``LeRobotDataset.__getitem__`` (videos decoded by LeRobot's video backend).

    Scene ``i`` is LeRobot's frame ``i``; its views are ``cameras`` (default: every image
    stream), resized to ``image_size`` (default the first camera's) with their intrinsics
    scaled. Poses and intrinsics come from ``calibration`` (a calibration file: fixed cameras,
    or moving ones whose pose is a per-frame feature) or, for a dataset snerl exported, from
    its embedded camera features. Semantic masks are read where snerl exported them."""

    def __init__(self, root, cameras=None, calibration=None, image_size=None, video_backend: str = "pyav"):
        from snerl import lerobot_io as io

        self.root = Path(root)
        info = io.lerobot_info(self.root)
        features = info["features"]
        self.cameras = io._resolve_cameras(self.root, features, cameras)
        source_meta = io._read_snerl_json(self.root).get("snerl_meta", {})
        scene, self._cams, self.calibration = io._cameras_for_import(self.root, features, self.cameras,
                                                                     calibration, source_meta)
        self._native = {n: io._native_size(features[io.IMAGE_KEY.format(n)]) for n in self.cameras}
        if image_size is None:
            size = self._native[self.cameras[0]]
        elif isinstance(image_size, int):
            size = (image_size, image_size)
        else:
            size = (int(image_size[0]), int(image_size[-1]))
        self.size = (int(size[0]), int(size[1]))
        has_semantic = bool(source_meta.get("classes")) and all(
            io.SEMANTIC_KEY.format(n) in features for n in self.cameras)
        self.name = f"{LEROBOT_PREFIX}{self.root}"
        self.meta = {"image_size": list(self.size), "num_views": len(self.cameras),
                     "cameras": {"names": self.cameras, "source": "lerobot", "calibration": self.calibration},
                     "near": scene["near"], "far": scene["far"], "scene_bounds": scene["scene_bounds"],
                     "white_background": scene["white_background"], "has_semantic": has_semantic,
                     "classes": list(source_meta["classes"]) if has_semantic else ["background"],
                     "features": None}
        LeRobotDataset = io._lerobot_dataset_class()
        self._lds = LeRobotDataset(f"local/{self.root.name}", root=self.root, video_backend=video_backend)
        self._last: tuple[int, dict] | None = None

    def __len__(self) -> int:
        return len(self._lds)

    def __repr__(self) -> str:
        return (f"LeRobotScenes({str(self.root)!r}, {len(self)} scenes, cameras {', '.join(self.cameras)}, "
                f"{self.size[0]}x{self.size[1]})")

    def scene(self, i: int) -> dict:
        """Scene ``i``: every view's image, pose and intrinsics (and masks), as the module
        docs say. The last scene is kept: a step reads its scene more than once."""
        if self._last is not None and self._last[0] == i:
            return self._last[1]
        if not 0 <= i < len(self):
            raise IndexError(f"{self.name}: scene {i} out of range: {len(self)} scenes")
        from snerl import lerobot_io as io

        item = self._lds[i]
        v, (h, w) = len(self.cameras), self.size
        out = {"rgb": np.empty((v, h, w, 3), np.uint8), "cam_to_world": np.empty((v, 4, 4), np.float32),
               "intrinsics": np.empty((v, 3, 3), np.float32)}
        if self.meta["has_semantic"]:
            out["semantic"] = np.empty((v, h, w), np.uint8)
        for j, name in enumerate(self.cameras):
            out["rgb"][j] = io._resize(io._to_hwc_u8(item[io.IMAGE_KEY.format(name)])[0], self.size)
            if "semantic" in out:
                mask = np.asarray(item[io.SEMANTIC_KEY.format(name)]).astype(np.uint8)
                out["semantic"][j] = io._resize(mask, self.size, nearest=True)
            out["cam_to_world"][j], out["intrinsics"][j] = self._camera(item, i, name)
        self._last = (i, out)
        return out

    def _camera(self, item: dict, i: int, name: str) -> tuple[np.ndarray, np.ndarray]:
        from snerl import lerobot_io as io

        if self._cams is None:  # exported by snerl: per-frame camera features
            k = np.asarray(item[io.INTRINSICS_KEY.format(name)], np.float64)
            return (np.asarray(item[io.POSE_KEY.format(name)], np.float32),
                    io._scale_intrinsics(k, self._native[name], self.size))
        cam = self._cams[name]
        k = io._scale_intrinsics(cam["intrinsics"], cam["image_size"] or self._native[name], self.size)
        if cam["pose"] is None:
            return cam["cam_to_world"], k
        values = np.asarray(item[cam["pose"]["feature"]])[None]
        where = f"{self.root}: frame {i}: camera {name!r}"
        return io.poses_from_feature(values, cam["pose"], cam["convention"], where)[0], k

    def rgb(self, scene: int, view: int) -> np.ndarray:
        """View ``view`` of scene ``scene``: u8 [H, W, 3]."""
        return self.scene(scene)["rgb"][view]

    def semantic(self, scene: int, view: int) -> np.ndarray | None:
        """Class ids [H, W] of a view, or None without masks."""
        s = self.scene(scene)
        return s["semantic"][view] if "semantic" in s else None
