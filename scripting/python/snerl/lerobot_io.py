"""LeRobot interop (the optional extra ``snerl[lerobot]``): export and import datasets.

* :func:`export_lerobot` writes a snerl dataset (format v1) as a LeRobot dataset (v3.0) that
  ``lerobot.datasets.lerobot_dataset.LeRobotDataset(repo_id, root=...)`` loads: every view as
  ``observation.images.<camera>``, ``observation.state``, ``action``, ``next.reward``,
  ``next.success``, ``next.done``, plus the extra per-frame features ``snerl.semantic.<camera>``,
  ``snerl.cam_to_world.<camera>`` and ``snerl.intrinsics.<camera>`` (names outside
  ``observation.*``/``action*``, so LeRobot policies ignore them), ``meta/snerl.json`` (the
  snerl meta.json) and a calibration file ``snerl_calibration.json`` at the root.
* :func:`import_lerobot` turns a local LeRobot dataset into a snerl dataset, one shard per
  episode. LeRobot datasets carry no camera calibration: poses and intrinsics come from a
  calibration file (schema in docs/datasets.md, "LeRobot import/export") or, for datasets this
  module exported, from the embedded per-frame camera features.

lerobot (and torch) are imported lazily, only by these two functions: ``import snerl`` and the
rest of the command line work without them. Everything here is local: ``HF_HUB_OFFLINE=1`` is
set (unless already set) before lerobot is imported.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from snerl.errors import InputError
from snerl.store import Dataset, DatasetError, DatasetWriter
from snerl.store.io import atomic_write_json

INSTALL_HINT = ("the LeRobot interop needs the optional dependency lerobot; install it with "
                "pip install 'snerl[lerobot]' (lerobot==0.4.4, which needs torch<2.11)")
CALIBRATION_FILE = "snerl_calibration.json"
CALIBRATION_FORMAT = "snerl-calibration"
SNERL_META_FILE = "meta/snerl.json"
METAWORLD_FPS = 80  # Meta-World v3: frame_skip 5 x timestep 2.5 ms = 12.5 ms per env step
ROT_TOL = 1e-3

IMAGE_KEY = "observation.images.{}"
SEMANTIC_KEY = "snerl.semantic.{}"
POSE_KEY = "snerl.cam_to_world.{}"
INTRINSICS_KEY = "snerl.intrinsics.{}"
STATE_KEY, ACTION_KEY, REWARD_KEY, SUCCESS_KEY = ("observation.state", "action", "next.reward",
                                                  "next.success")
# LeRobot's end-of-episode flag: true on each episode's last frame (snerl's episodes end at
# their time limit).
DONE_KEY = "next.done"

CALIBRATION_SCHEMA = (
    '{"near": float, "far": float, "scene_bounds": [[x0, y0, z0], [x1, y1, z1]], '
    '"convention": "opengl" (camera looks along -z, +y up; default) or "opencv" (+z forward, +y down), '
    '"cameras": {"<name>": {"intrinsics": {"fx", "fy", "cx", "cy"} or a 3x3 matrix, '
    '"cam_to_world": 4x4 in that convention (a fixed camera) or "pose": {"feature": KEY, "format": '
    '"matrix" | "xyz_wxyz" | "xyz_xyzw", "slice": [start, stop] (optional), "hand_eye": 4x4 (optional)} '
    '(a moving camera), "image_size": [H, W] (optional)}}}')
# How a moving camera's per-frame pose is read from a feature: a 4x4 (or 16) matrix, or a
# position and a unit quaternion in either order of its scalar part.
POSE_FORMATS = {"matrix": 16, "xyz_wxyz": 7, "xyz_xyzw": 7}
# OpenCV's camera axes (+x right, +y down, +z forward) -> snerl's (+x right, +y up, looking
# along -z): cam_to_world @ diag(1, -1, -1, 1).
OPENCV_TO_SNERL = np.diag([1.0, -1.0, -1.0, 1.0])
CONVENTIONS = ("opengl", "opencv")


class LeRobotMissing(InputError, ImportError):
    """lerobot is not installed; the message says how to install the extra."""


class CalibrationError(DatasetError):
    """A calibration file is missing or wrong; the message names file, camera and expectation."""


def _lerobot_dataset_class():
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as e:
        raise LeRobotMissing(f"{INSTALL_HINT} (import failed: {e})") from e
    return LeRobotDataset


# ---------------------------------------------------------------------------------------------
# calibration files


def _matrix(value, shape, where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        m = None
    if m is None or m.shape != shape:
        raise CalibrationError(f"{where}: expected a {shape[0]}x{shape[1]} matrix (list of rows), "
                               f"got {value!r}")
    if not np.isfinite(m).all():
        raise CalibrationError(f"{where}: non-finite value in {m.tolist()}")
    return m


def parse_intrinsics(value, where: str) -> np.ndarray:
    """``{"fx", "fy", "cx", "cy"}`` or ``[[fx,0,cx],[0,fy,cy],[0,0,1]]`` -> 3x3 (float64)."""
    if isinstance(value, dict):
        missing = [k for k in ("fx", "fy", "cx", "cy") if not isinstance(value.get(k), (int, float))
                   or isinstance(value.get(k), bool)]
        if missing:
            raise CalibrationError(f"{where}: expected numbers fx, fy, cx, cy in pixels; "
                                   f"missing or not a number: {', '.join(missing)}")
        k = np.array([[value["fx"], 0, value["cx"]], [0, value["fy"], value["cy"]], [0, 0, 1]],
                     dtype=np.float64)
    else:
        k = _matrix(value, (3, 3), where)
    if (not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0 or k[0, 1] != 0 or k[1, 0] != 0
            or k[2].tolist() != [0, 0, 1]):
        raise CalibrationError(f"{where}: expected [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0 "
                               f"(no skew), got {k.tolist()}")
    return k


def parse_pose(value, where: str) -> np.ndarray:
    """A 4x4 cam_to_world in snerl's convention (docs/datasets.md), checked rigid."""
    p = _matrix(value, (4, 4), where)
    if np.abs(p[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise CalibrationError(f"{where}: last row must be [0, 0, 0, 1], got {p[3].tolist()}")
    r = p[:3, :3]
    err = np.abs(r @ r.T - np.eye(3)).max()
    if err > ROT_TOL or np.linalg.det(r) < 0:
        raise CalibrationError(f"{where}: rotation is not orthonormal with det +1 (max |R R^T - I| "
                               f"= {err:.3g}, det = {np.linalg.det(r):.3g}); cam_to_world maps "
                               "camera to world coordinates, camera looking along -z, +y up")
    return p


def _image_size(value, where: str) -> tuple[int, int] | None:
    if value is None:
        return None
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in value)):
        raise CalibrationError(f"{where}: expected [H, W] positive integers, got {value!r}")
    return int(value[0]), int(value[1])


def _scene(calib: dict, path) -> dict:
    out = {}
    for key in ("near", "far"):
        v = calib.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise CalibrationError(f"{path}: field {key!r}: expected a number in metres "
                                   f"(camera z-depth clip plane), got {v!r}")
        out[key] = float(v)
    if not 0 < out["near"] < out["far"]:
        raise CalibrationError(f"{path}: near/far: expected 0 < near < far, got "
                               f"{out['near']}, {out['far']}")
    b = calib.get("scene_bounds")
    try:
        bounds = np.asarray(b, dtype=np.float64)
    except (TypeError, ValueError):
        bounds = None
    if bounds is None or bounds.shape != (2, 3) or not np.isfinite(bounds).all() \
            or not (bounds[0] < bounds[1]).all():
        raise CalibrationError(f"{path}: field 'scene_bounds': expected [[x0, y0, z0], "
                               f"[x1, y1, z1]] with x0 < x1, y0 < y1, z0 < z1 (world metres), "
                               f"got {b!r}")
    out["scene_bounds"] = bounds.tolist()
    wb = calib.get("white_background", False)
    if not isinstance(wb, bool):
        raise CalibrationError(f"{path}: field 'white_background': expected true or false, "
                               f"got {wb!r}")
    out["white_background"] = wb
    return out


def load_calibration(path, cameras: list[str]) -> dict:
    """Read a calibration file for ``cameras``.

    Returns ``{"near", "far", "scene_bounds", "white_background", "cameras": {name:
    {"intrinsics": 3x3, "cam_to_world": 4x4, "image_size": (H, W) | None}}}``. Raises
    :class:`CalibrationError` naming the file, the camera and what is expected.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found; expected a JSON file "
                               f"{CALIBRATION_SCHEMA} for cameras {', '.join(cameras)} "
                               "(docs/datasets.md, 'LeRobot import/export')")
    try:
        calib = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(calib, dict):
        raise CalibrationError(f"{path}: expected a JSON object {CALIBRATION_SCHEMA}")
    if calib.get("format", CALIBRATION_FORMAT) != CALIBRATION_FORMAT:
        raise CalibrationError(f"{path}: field 'format': expected {CALIBRATION_FORMAT!r}, "
                               f"got {calib.get('format')!r}")
    cams = calib.get("cameras")
    if not isinstance(cams, dict):
        raise CalibrationError(f"{path}: field 'cameras': expected an object camera name -> "
                               "{intrinsics, cam_to_world, image_size}, got "
                               f"{type(cams).__name__}")
    out = _scene(calib, path)
    convention = calib.get("convention", "opengl")
    if convention not in CONVENTIONS:
        raise CalibrationError(f"{path}: field 'convention': expected 'opengl' (camera looks along -z, +y up) "
                               f"or 'opencv' (+z forward, +y down), got {convention!r}")
    out["cameras"] = {}
    for name in cameras:
        where = f"{path}: camera {name!r}"
        cam = cams.get(name)
        if not isinstance(cam, dict):
            have = ", ".join(sorted(cams)) or "none"
            raise CalibrationError(f"{where}: {'missing' if cam is None else 'not an object'}; "
                                   f"expected cameras.{name} = {{\"intrinsics\": {{fx, fy, cx, "
                                   f"cy}} or 3x3, \"cam_to_world\": 4x4, \"image_size\": [H, W] "
                                   f"(optional)}} (the file has cameras: {have})")
        if "intrinsics" not in cam:
            raise CalibrationError(f"{where}: field 'intrinsics' missing; expected {{fx, fy, cx, cy}} in "
                                   "pixels or a 3x3 matrix")
        if ("cam_to_world" in cam) == ("pose" in cam):
            raise CalibrationError(f"{where}: expected exactly one of 'cam_to_world' (a fixed camera: a 4x4 "
                                   "camera-to-world matrix, camera looking along -z, +y up; docs/datasets.md) "
                                   "and 'pose' (a moving camera: its pose per frame from a feature)")
        entry = {"intrinsics": parse_intrinsics(cam["intrinsics"], f"{where}: intrinsics"),
                 "image_size": _image_size(cam.get("image_size"), f"{where}: image_size"),
                 "convention": convention, "cam_to_world": None, "pose": None}
        if "cam_to_world" in cam:
            pose = parse_pose(cam["cam_to_world"], f"{where}: cam_to_world")
            entry["cam_to_world"] = pose @ OPENCV_TO_SNERL if convention == "opencv" else pose
        else:
            entry["pose"] = parse_pose_source(cam["pose"], f"{where}: pose")
        out["cameras"][name] = entry
    return out


def parse_pose_source(value, where: str) -> dict:
    """A moving camera's ``pose`` entry: ``{"feature", "format", "slice", "hand_eye"}``."""
    if not isinstance(value, dict) or not isinstance(value.get("feature"), str):
        raise CalibrationError(f"{where}: expected {{\"feature\": KEY, \"format\": one of "
                               f"{sorted(POSE_FORMATS)}, \"slice\": [start, stop] (optional), \"hand_eye\": 4x4 "
                               f"(optional)}}, got {value!r}")
    unknown = sorted(set(value) - {"feature", "format", "slice", "hand_eye"})
    if unknown:
        raise CalibrationError(f"{where}: unknown field {unknown[0]!r}; expected feature, format, slice, hand_eye")
    fmt = value.get("format", "matrix")
    if fmt not in POSE_FORMATS:
        raise CalibrationError(f"{where}: format: expected one of {sorted(POSE_FORMATS)}, got {fmt!r}")
    sl = value.get("slice")
    if sl is not None and not (isinstance(sl, list) and len(sl) == 2 and all(isinstance(i, int) for i in sl)
                               and 0 <= sl[0] and sl[1] - sl[0] == POSE_FORMATS[fmt]):
        raise CalibrationError(f"{where}: slice: expected [start, start + {POSE_FORMATS[fmt]}] (the {fmt} values "
                               f"in the feature), got {sl!r}")
    hand_eye = parse_pose(value.get("hand_eye", np.eye(4).tolist()), f"{where}: hand_eye")
    return {"feature": value["feature"], "format": fmt, "slice": sl, "hand_eye": hand_eye}


def poses_from_feature(values: np.ndarray, source: dict, convention: str, where: str) -> np.ndarray:
    """Per-frame cam_to_world [n, 4, 4] in snerl's convention from a moving camera's feature
    rows ``values`` [n, ...]: each row's pose (``source["format"]``, at ``source["slice"]``),
    times ``hand_eye`` (the camera in the frame the feature gives, e.g. the end effector's),
    converted from ``convention``."""
    rows = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    if source["slice"] is not None:
        rows = rows[:, source["slice"][0]:source["slice"][1]]
    need = POSE_FORMATS[source["format"]]
    if rows.shape[1] != need:
        raise CalibrationError(f"{where}: feature {source['feature']!r} has {rows.shape[1]} values per frame, "
                               f"expected {need} for format {source['format']!r} (set slice)")
    if source["format"] == "matrix":
        poses = rows.reshape(-1, 4, 4)
    else:
        import mujoco

        poses = np.tile(np.eye(4), (len(rows), 1, 1))
        quat = rows[:, 3:] if source["format"] == "xyz_wxyz" else rows[:, [6, 3, 4, 5]]
        for i, q in enumerate(quat):
            norm = np.linalg.norm(q)
            if not np.isfinite(norm) or abs(norm - 1) > 1e-3:
                raise CalibrationError(f"{where}: frame {i}: quaternion {q.tolist()} is not a unit quaternion")
            r = np.empty(9)
            mujoco.mju_quat2Mat(r, q / norm)
            poses[i, :3, :3] = r.reshape(3, 3)
        poses[:, :3, 3] = rows[:, :3]
    poses = poses @ source["hand_eye"]
    for i, p in enumerate(poses):
        parse_pose(p.tolist(), f"{where}: frame {i}")
    return poses @ OPENCV_TO_SNERL if convention == "opencv" else poses


def calibration_dict(meta: dict, names: list[str], poses: np.ndarray, intrinsics: np.ndarray
                     ) -> dict:
    """A calibration file's content for one scene's ``poses`` [V,4,4] and ``intrinsics``."""
    h, w = meta["image_size"]
    cams = {}
    for v, name in enumerate(names):
        k = intrinsics[v].astype(np.float64)
        cams[name] = {"intrinsics": {"fx": float(k[0, 0]), "fy": float(k[1, 1]),
                                     "cx": float(k[0, 2]), "cy": float(k[1, 2])},
                      "cam_to_world": poses[v].astype(np.float64).tolist(),
                      "image_size": [int(h), int(w)]}
    return {"format": CALIBRATION_FORMAT, "version": 1, "near": float(meta["near"]),
            "far": float(meta["far"]), "scene_bounds": meta["scene_bounds"],
            "white_background": bool(meta.get("white_background", False)), "cameras": cams}


# ---------------------------------------------------------------------------------------------
# export


def _versions(*pkgs) -> dict[str, str]:
    import snerl

    out = {"snerl": snerl.__version__}
    for pkg in pkgs:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def export_features(meta: dict, use_videos: bool = False, semantic: bool = True,
                    camera_features: bool = True) -> dict:
    """LeRobot feature specs for a snerl dataset's ``meta``."""
    h, w = meta["image_size"]
    names = meta["cameras"]["names"]
    feats = {}
    for name in names:
        feats[IMAGE_KEY.format(name)] = {"dtype": "video" if use_videos else "image",
                                         "shape": (h, w, 3),
                                         "names": ["height", "width", "channels"]}
    feats[STATE_KEY] = {"dtype": "float32", "shape": (meta["state_dim"],), "names": None}
    feats[ACTION_KEY] = {"dtype": "float32", "shape": (meta["action_dim"],), "names": None}
    feats[REWARD_KEY] = {"dtype": "float32", "shape": (1,), "names": None}
    feats[SUCCESS_KEY] = {"dtype": "bool", "shape": (1,), "names": None}
    feats[DONE_KEY] = {"dtype": "bool", "shape": (1,), "names": None}
    for name in names:
        if semantic and meta["has_semantic"]:
            feats[SEMANTIC_KEY.format(name)] = {"dtype": "uint8", "shape": (h, w),
                                                "names": ["height", "width"]}
        if camera_features:
            feats[POSE_KEY.format(name)] = {"dtype": "float32", "shape": (4, 4), "names": None}
            feats[INTRINSICS_KEY.format(name)] = {"dtype": "float32", "shape": (3, 3),
                                                  "names": None}
    return feats


def export_lerobot(src, out, repo_id: str | None = None, fps: int | None = None,
                   use_videos: bool = False, vcodec: str = "libsvtav1", semantic: bool = True,
                   camera_features: bool = True, image_writer_threads: int = 4,
                   progress: bool = False) -> dict:
    """Write the snerl dataset ``src`` as a new LeRobot dataset (v3.0) in ``out``.

    ``use_videos=False`` (the default) stores PNG images, exact; ``True`` encodes each camera
    as a video with ``vcodec`` (lossy). ``fps`` defaults to Meta-World's 80 Hz divided by the
    action repeat. Returns a summary dict.
    """
    LeRobotDataset = _lerobot_dataset_class()
    ds = Dataset(src)
    meta = ds.meta
    out = Path(out)
    if out.exists():
        raise DatasetError(f"{out}: already exists; LeRobot writes a new dataset directory")
    if not len(ds):
        raise DatasetError(f"{Path(src) / 'meta.json'}: no shards to export")
    names = list(meta["cameras"]["names"])
    fps = int(fps or max(1, round(METAWORLD_FPS / max(1, meta["action_repeat"]))))
    repo_id = repo_id or f"snerl/{out.name}"
    feats = export_features(meta, use_videos, semantic, camera_features)
    lds = LeRobotDataset.create(repo_id, fps, feats, root=out, robot_type="sawyer",
                                use_videos=use_videos, image_writer_threads=image_writer_threads,
                                video_backend="pyav", vcodec=vcodec)
    bar = _bar(ds.num_scenes, f"export {meta['task']}", progress)
    frames = 0
    first = None
    try:
        for ep in ds:
            if first is None:
                first = (ep["cam_to_world"][0], ep["intrinsics"][0])
            for i in range(int(ep["rgb"].shape[0])):
                lds.add_frame(_frame(meta, names, ep, i, feats))
                frames += 1
                bar.update(1)
            with warnings.catch_warnings():  # LeRobot's own (1,)-shaped scalars and bools
                warnings.filterwarnings("ignore", message="Converting input from bool")
                warnings.filterwarnings("ignore", message="Conversion of an array with ndim > 0")
                lds.save_episode()
    finally:
        bar.close()
        lds.finalize()
    _remove_empty_dirs(out / "images")  # LeRobot's temporary PNG folders, emptied after encoding
    snerl_meta = {k: v for k, v in meta.items() if k != "shards"}
    atomic_write_json(out / SNERL_META_FILE, {
        "snerl_meta": snerl_meta, "cameras": names, "source": str(Path(src).resolve()),
        "versions": _versions("lerobot", "torch"),
        "keys": {"image": IMAGE_KEY, "semantic": SEMANTIC_KEY if SEMANTIC_KEY.format(names[0])
                 in feats else None, "cam_to_world": POSE_KEY if camera_features else None,
                 "intrinsics": INTRINSICS_KEY if camera_features else None}})
    atomic_write_json(out / CALIBRATION_FILE, calibration_dict(meta, names, *first))
    return {"out": str(out), "repo_id": repo_id, "episodes": len(ds), "frames": frames,
            "fps": fps, "videos": use_videos, "cameras": names}


def _remove_empty_dirs(path: Path) -> None:
    if path.is_dir() and not any(p.is_file() for p in path.rglob("*")):
        for d in sorted(path.rglob("*"), key=lambda p: len(p.parts), reverse=True):
            d.rmdir()
        path.rmdir()


def _frame(meta, names, ep, i, feats) -> dict:
    frame = {"task": meta["task"]}
    for v, name in enumerate(names):
        frame[IMAGE_KEY.format(name)] = ep["rgb"][i, v]
        if SEMANTIC_KEY.format(name) in feats:
            frame[SEMANTIC_KEY.format(name)] = ep["semantic"][i, v]
        if POSE_KEY.format(name) in feats:
            frame[POSE_KEY.format(name)] = ep["cam_to_world"][i, v].astype(np.float32)
            frame[INTRINSICS_KEY.format(name)] = ep["intrinsics"][i, v].astype(np.float32)
    frame[STATE_KEY] = ep["state"][i].astype(np.float32)
    frame[ACTION_KEY] = ep["action"][i].astype(np.float32)
    frame[REWARD_KEY] = np.array([ep["reward"][i]], dtype=np.float32)
    frame[SUCCESS_KEY] = np.array([bool(ep["success"][i])], dtype=bool)
    frame[DONE_KEY] = np.array([i == len(ep["action"]) - 1], dtype=bool)
    return frame


def _bar(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc=desc, disable=not enabled, file=sys.stderr,
                dynamic_ncols=True)


# ---------------------------------------------------------------------------------------------
# import


def lerobot_info(root) -> dict:
    """``root/meta/info.json`` of a local LeRobot v3 dataset (checked)."""
    path = Path(root) / "meta" / "info.json"
    if not path.is_file():
        raise DatasetError(f"{path}: missing; {root} is not a local LeRobot dataset "
                           "(expected meta/info.json, data/, meta/episodes/ of format v3.0)")
    info = json.loads(path.read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetError(f"{path}: codebase_version {version!r}; snerl reads LeRobot format "
                           "v3.0 (convert older datasets with lerobot's "
                           "lerobot.datasets.v30.convert_dataset_v21_to_v30)")
    return info


def camera_names(features: dict) -> list[str]:
    """Camera names of the ``observation.images.*`` image/video streams, in feature order."""
    prefix = IMAGE_KEY.format("")
    return [k[len(prefix):] for k, ft in features.items()
            if k.startswith(prefix) and ft.get("dtype") in ("image", "video")]


def _native_size(ft: dict) -> tuple[int, int]:
    shape, names = list(ft["shape"]), ft.get("names") or []
    if len(shape) == 3 and names and names[0] in ("channel", "channels"):
        return int(shape[1]), int(shape[2])
    if len(shape) == 3 and shape[0] == 3 and shape[2] != 3:
        return int(shape[1]), int(shape[2])
    return int(shape[0]), int(shape[1])


def _scale_intrinsics(k: np.ndarray, src: tuple[int, int], dst: tuple[int, int]) -> np.ndarray:
    """Intrinsics for an image resized from ``src`` (H, W) to ``dst`` (pixel centres at +0.5,
    so scaling fx, cx by W'/W and fy, cy by H'/H is exact)."""
    sy, sx = dst[0] / src[0], dst[1] / src[1]
    k = np.array(k, dtype=np.float64)
    k[0, 0] *= sx
    k[0, 2] *= sx
    k[1, 1] *= sy
    k[1, 2] *= sy
    return k


def _resize(img: np.ndarray, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    if img.shape[:2] == tuple(size):
        return img
    from PIL import Image

    method = Image.Resampling.NEAREST if nearest else Image.Resampling.BILINEAR
    return np.asarray(Image.fromarray(img).resize((size[1], size[0]), method))


def _to_hwc_u8(frames) -> np.ndarray:
    """Decoded video frames (float [0,1], [n,C,H,W]) -> u8 [n,H,W,C] (exact for 8-bit video)."""
    arr = frames.numpy() if hasattr(frames, "numpy") else np.asarray(frames)
    if arr.ndim == 3:
        arr = arr[None]
    arr = np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr.transpose(0, 2, 3, 1))


def _image_column(col) -> np.ndarray:
    """An image column (numpy format) -> u8 [n,H,W,3]."""
    if isinstance(col, np.ndarray) and col.dtype != object:
        arr = col
    else:
        arr = np.stack([np.asarray(x) for x in col])
    if arr.ndim == 4 and arr.shape[1] == 3 and arr.shape[-1] != 3:
        arr = arr.transpose(0, 2, 3, 1)
    if arr.ndim == 3:  # grey images
        arr = np.repeat(arr[..., None], 3, axis=-1)
    if arr.shape[-1] == 4:
        arr = arr[..., :3]
    if arr.dtype != np.uint8:
        arr = np.clip(np.rint(arr * 255.0 if arr.max() <= 1.0 else arr), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr)


def _resolve_cameras(root, features: dict, cameras) -> list[str]:
    available = camera_names(features)
    if not available:
        raise DatasetError(f"{Path(root) / 'meta/info.json'}: no observation.images.* image or "
                           "video streams")
    if cameras is None:
        return available
    if isinstance(cameras, str):
        cameras = [c.strip() for c in cameras.split(",") if c.strip()]
    prefix = IMAGE_KEY.format("")
    names = [c[len(prefix):] if c.startswith(prefix) else c for c in cameras]
    missing = [c for c in names if c not in available]
    if missing or not names:
        raise DatasetError(f"{Path(root) / 'meta/info.json'}: camera(s) "
                           f"{', '.join(missing) or '(none given)'} not in the dataset; it has "
                           f"observation.images.{{{', '.join(available)}}}")
    if len(set(names)) != len(names):
        raise DatasetError(f"cameras: {', '.join(names)} lists a camera twice")
    return names


def import_lerobot(root, out, cameras=None, calibration=None, repo_id: str | None = None,
                   image_size=None, semantic: bool = True, video_backend: str = "pyav",
                   progress: bool = False, log=None) -> dict:
    """Import the local LeRobot dataset at ``root`` as a snerl dataset in ``out``.

    ``cameras``: names (or ``observation.images.<name>`` keys, list or comma-separated string),
    default all image streams, in the dataset's order. ``calibration``: path of a calibration
    file (docs/datasets.md); without one, the camera features embedded by
    :func:`export_lerobot` are used, and a dataset without them is an error. ``image_size``:
    (H, W) or H of the snerl dataset, default the first camera's size; other sizes are resized
    (bilinear for RGB, nearest for masks) and their intrinsics scaled, and each resize is
    reported through ``log``. Semantic masks are imported only where ``snerl.semantic.*``
    features and class names exist (and ``semantic`` is true); otherwise ``has_semantic`` is
    false. Returns a summary dict.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    LeRobotDataset = _lerobot_dataset_class()
    root, out = Path(root), Path(out)
    info = lerobot_info(root)
    features = info["features"]
    names = _resolve_cameras(root, features, cameras)
    for key in (STATE_KEY, ACTION_KEY):
        if key not in features:
            raise DatasetError(f"{root / 'meta/info.json'}: feature {key!r} missing; snerl needs "
                               f"{STATE_KEY} and {ACTION_KEY}")
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: exists and is not empty; import into a new directory")
    snerl_json = _read_snerl_json(root)
    source_meta = snerl_json.get("snerl_meta", {})
    scene, cams, calib_source = _cameras_for_import(root, features, names, calibration,
                                                    source_meta)

    native = {n: _native_size(features[IMAGE_KEY.format(n)]) for n in names}
    if image_size is None:
        size = native[names[0]]
    elif isinstance(image_size, int):
        size = (int(image_size), int(image_size))
    else:
        size = (int(image_size[0]), int(image_size[-1]))
    for n in names:
        if native[n] != size:
            log(f"import-lerobot: camera {n}: resizing {native[n][0]}x{native[n][1]} to "
                f"{size[0]}x{size[1]} (intrinsics scaled to match)")

    has_semantic = bool(semantic and source_meta.get("classes")
                        and all(SEMANTIC_KEY.format(n) in features for n in names))
    lds = LeRobotDataset(repo_id or f"local/{root.name}", root=root, video_backend=video_backend)
    episodes = lds.meta.episodes.with_format(None)
    ep_rows = sorted((episodes[i] for i in range(len(episodes))),
                     key=lambda r: int(r["episode_index"]))
    meta = _import_meta(root, info, lds, names, size, scene, cams, calib_source, source_meta,
                        has_semantic, ep_rows)
    writer = DatasetWriter(out, meta)
    hf = lds.hf_dataset.with_format("numpy")
    ep_col = np.asarray(hf["episode_index"])
    bar = _bar(len(ep_col), f"import {root.name}", progress)
    try:
        for new_e, row in enumerate(ep_rows):
            rows = np.flatnonzero(ep_col == int(row["episode_index"]))
            arrays = _episode_arrays(lds, hf, row, rows, names, native, size, cams, has_semantic,
                                     meta)
            arrays["episode"] = np.full(len(rows), new_e, dtype=np.int32)
            writer.write_episode(new_e, arrays)
            bar.update(len(rows))
    finally:
        bar.close()
    return {"out": str(out), "episodes": len(ep_rows), "scenes": int(len(ep_col)),
            "cameras": names, "image_size": list(size), "has_semantic": has_semantic,
            "calibration": calib_source}


def _read_snerl_json(root: Path) -> dict:
    path = root / SNERL_META_FILE
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from e


def _cameras_for_import(root, features, names, calibration, source_meta):
    """(scene fields, per-camera calibration or None for embedded, description of the source)."""
    if calibration is not None:
        calib = load_calibration(calibration, names)
        for name, cam in calib["cameras"].items():
            if cam["pose"] is not None and cam["pose"]["feature"] not in features:
                raise CalibrationError(f"{calibration}: camera {name!r}: pose: feature {cam['pose']['feature']!r} "
                                       f"is not in {root / 'meta/info.json'} (it has {', '.join(sorted(features))})")
        scene = {k: calib[k] for k in ("near", "far", "scene_bounds", "white_background")}
        return scene, calib["cameras"], str(calibration)
    embedded = all(POSE_KEY.format(n) in features and INTRINSICS_KEY.format(n) in features
                   for n in names)
    if not embedded:
        lacking = [n for n in names if POSE_KEY.format(n) not in features]
        raise CalibrationError(
            f"{root}: no camera calibration for camera(s) {', '.join(lacking)}: LeRobot datasets "
            f"carry none, so pass --calibration FILE, a JSON file {CALIBRATION_SCHEMA} "
            "(docs/datasets.md, 'LeRobot import/export')")
    if not all(k in source_meta for k in ("near", "far", "scene_bounds")):
        raise CalibrationError(
            f"{root / SNERL_META_FILE}: near, far and scene_bounds missing; pass --calibration "
            f"FILE with them ({CALIBRATION_SCHEMA})")
    scene = {"near": float(source_meta["near"]), "far": float(source_meta["far"]),
             "scene_bounds": source_meta["scene_bounds"],
             "white_background": bool(source_meta.get("white_background", False))}
    return scene, None, "embedded"


def _import_meta(root, info, lds, names, size, scene, cams, calib_source, source_meta,
                 has_semantic, ep_rows) -> dict:
    same_cameras = (cams is None and source_meta.get("cameras", {}).get("names") == names)
    if same_cameras:
        cameras = source_meta["cameras"]
    else:
        views = [{"kind": "pose", "name": n} for n in names]
        if cams is not None:
            for v, n in zip(views, names):
                if cams[n]["pose"] is None:
                    v["cam_to_world"] = cams[n]["cam_to_world"].tolist()
                else:  # a moving camera: the poses are in the shards, per scene
                    v["pose_feature"] = cams[n]["pose"]["feature"]
        cameras = {"layout": "explicit", "names": names,
                   "spec": {"views": views, "source": "lerobot", "calibration": calib_source}}
    tasks = list(lds.meta.tasks.index) if lds.meta.tasks is not None else []
    lengths = [int(r["length"]) for r in ep_rows]
    return {
        "task": source_meta.get("task") or (str(tasks[0]) if tasks else root.name),
        "env_id": source_meta.get("env_id") or f"lerobot:{root.name}",
        "versions": _versions("numpy", "lerobot", "torch"),
        "image_size": [int(size[0]), int(size[1])], "num_views": len(names), "cameras": cameras,
        "has_semantic": has_semantic,
        "classes": list(source_meta["classes"]) if has_semantic else ["background"],
        "near": scene["near"], "far": scene["far"], "scene_bounds": scene["scene_bounds"],
        "white_background": scene["white_background"],
        "policy": source_meta.get("policy", "lerobot"), "seed": int(source_meta.get("seed", 0)),
        "episodes": len(ep_rows), "steps_per_episode": max(lengths) if lengths else 0,
        "action_repeat": int(source_meta.get("action_repeat", 1)),
        "state_dim": int(info["features"][STATE_KEY]["shape"][0]),
        "action_dim": int(info["features"][ACTION_KEY]["shape"][0]), "features": None,
    }


def _episode_arrays(lds, hf, ep_row, rows, names, native, size, cams, has_semantic, meta
                    ) -> dict[str, np.ndarray]:
    from lerobot.datasets.video_utils import decode_video_frames

    part = hf.select(rows.tolist())
    order = np.argsort(np.asarray(part["frame_index"]), kind="stable")
    n = len(order)
    features = lds.meta.features
    rgb = np.empty((n, len(names), size[0], size[1], 3), dtype=np.uint8)
    sem = np.empty((n, len(names), size[0], size[1]), dtype=np.uint8) if has_semantic else None
    poses = np.empty((n, len(names), 4, 4), dtype=np.float32)
    ks = np.empty((n, len(names), 3, 3), dtype=np.float32)
    for v, name in enumerate(names):
        key = IMAGE_KEY.format(name)
        if features[key]["dtype"] == "video":
            ts = np.asarray(part["timestamp"], dtype=np.float64)[order]
            start = float(ep_row[f"videos/{key}/from_timestamp"])
            path = lds.root / lds.meta.get_video_file_path(int(ep_row["episode_index"]), key)
            imgs = _to_hwc_u8(decode_video_frames(path, (start + ts).tolist(), lds.tolerance_s,
                                                  lds.video_backend))
        else:
            imgs = _image_column(part[key])[order]
        for i in range(n):
            rgb[i, v] = _resize(imgs[i], size)
        if has_semantic:
            masks = np.asarray(part[SEMANTIC_KEY.format(name)])[order].astype(np.uint8)
            for i in range(n):
                sem[i, v] = _resize(masks[i], size, nearest=True)
        if cams is None:
            poses[:, v] = np.asarray(part[POSE_KEY.format(name)], dtype=np.float32)[order]
            k_src = np.asarray(part[INTRINSICS_KEY.format(name)], dtype=np.float64)[order]
            ks[:, v] = [_scale_intrinsics(k, native[name], size) for k in k_src]
        else:
            cam = cams[name]
            if cam["pose"] is None:
                poses[:, v] = cam["cam_to_world"].astype(np.float32)
            else:
                where = f"{lds.root}: episode {int(ep_row['episode_index'])}: camera {name!r}"
                values = np.asarray(part[cam["pose"]["feature"]])[order]
                poses[:, v] = poses_from_feature(values, cam["pose"], cam["convention"], where).astype(np.float32)
            ks[:, v] = _scale_intrinsics(cam["intrinsics"], cam["image_size"] or native[name],
                                         size)
    out = {"rgb": rgb, "cam_to_world": poses, "intrinsics": ks,
           "state": _column(part, STATE_KEY, order, (n, meta["state_dim"])),
           "action": _column(part, ACTION_KEY, order, (n, meta["action_dim"])),
           "reward": (_column(part, REWARD_KEY, order, (n,)) if REWARD_KEY in features
                      else np.zeros(n, np.float32)),
           "success": (_column(part, SUCCESS_KEY, order, (n,)).astype(np.uint8)
                       if SUCCESS_KEY in features else np.zeros(n, np.uint8)),
           "step": np.arange(n, dtype=np.int32)}
    if has_semantic:
        out["semantic"] = sem
    return out


def _column(part, key, order, shape) -> np.ndarray:
    col = np.asarray(part[key])[order]
    if key == SUCCESS_KEY:
        return col.reshape(shape).astype(bool)
    return col.reshape(shape).astype(np.float32)


__all__ = ["export_lerobot", "import_lerobot", "load_calibration", "calibration_dict",
           "export_features", "camera_names", "LeRobotMissing", "CalibrationError",
           "INSTALL_HINT", "CALIBRATION_FILE", "SNERL_META_FILE"]
