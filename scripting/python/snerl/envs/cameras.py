"""Camera layouts and the pose convention of snerl datasets.

Convention (docs/datasets.md): ``cam_to_world`` maps camera coordinates to world coordinates;
the camera looks along its local -z, +y is up in the image, +x is right (MuJoCo / OpenGL).
Every camera here is turned into such a pose plus a vertical field of view, and the renderer
draws exactly that pose, so images and poses agree by construction.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from snerl.errors import InputError

# The reference arrangement (SNeRL, Shim et al. 2023): a hemisphere of 20 longitudes x 5
# latitudes around the task object, radius 0.5 m, fovy 90 degrees.
HEMI_LONGITUDES = 20
HEMI_LATITUDES = 5
HEMI_RADIUS = 0.5
HEMI_FOVY = 90.0
DEFAULT_CELLS = ((1, 1), (7, 4), (14, 2))

_HEMI_NAME = re.compile(r"^hemi-(\d+)-(\d+)$")


@dataclass(frozen=True)
class CameraSpec:
    """One view of a layout.

    kind: ``"hemi"`` (grid cell ``cell`` = (longitude, latitude) of the hemisphere, centred on
    the task object at every reset), ``"named"`` (a camera of the MuJoCo model, ``name``), or
    ``"pose"`` (a fixed world pose ``cam_to_world`` [4,4] with ``fovy`` degrees).
    """

    kind: str
    name: str
    cell: tuple[int, int] | None = None
    cam_to_world: tuple | None = None
    fovy: float = HEMI_FOVY
    radius: float = HEMI_RADIUS
    extra: dict = field(default_factory=dict, compare=False)

    def to_json(self) -> dict:
        out = {"kind": self.kind, "name": self.name, "fovy": self.fovy}
        if self.cell is not None:
            out["cell"] = list(self.cell)
            out["radius"] = self.radius
        if self.cam_to_world is not None:
            out["cam_to_world"] = [list(r) for r in self.cam_to_world]
        return out


def hemisphere_offset(cell: tuple[int, int], radius: float = HEMI_RADIUS) -> np.ndarray:
    """Camera position [3] relative to the hemisphere centre for grid cell (i, j).

    Longitude i in [0, 20) is the azimuth ``i * 18`` degrees measured from +y towards +x;
    latitude j in [0, 5) is the polar angle ``(j + 0.5) * 18`` degrees from the zenith, so
    j = 0 is nearly overhead and j = 4 is 9 degrees above the horizon.
    """
    i, j = cell
    if not (0 <= i < HEMI_LONGITUDES and 0 <= j < HEMI_LATITUDES):
        raise InputError(
            f"hemisphere cell {cell}: expected 0 <= longitude < {HEMI_LONGITUDES} and "
            f"0 <= latitude < {HEMI_LATITUDES}"
        )
    theta = 2.0 * math.pi * i / HEMI_LONGITUDES
    phi = 0.5 * math.pi * (j + 0.5) / HEMI_LATITUDES
    return radius * np.array(
        [math.sin(phi) * math.sin(theta), math.sin(phi) * math.cos(theta), math.cos(phi)]
    )


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """cam_to_world [4,4] (float64) of a camera at ``eye`` looking at ``target``.

    The image's up is the projection of ``up`` (world +z): the picture is upright.
    """
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:  # looking straight along `up`: any right will do
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, -forward, eye
    return pose


def upright(pose: np.ndarray) -> tuple[np.ndarray, bool]:
    """Turn a pose whose image would be upside down by 180 degrees about its view axis.

    A camera whose +y (image up) points below the horizon renders the world upside down
    (Meta-World's corner cameras do). Rotating the camera itself keeps image and pose
    consistent: the stored pose is the one the stored picture was rendered with.
    Returns (pose, turned).
    """
    if pose[2, 1] >= 0.0:
        return pose, False
    turned = pose.copy()
    turned[:3, 0] *= -1.0
    turned[:3, 1] *= -1.0
    return turned, True


def intrinsics(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """Pinhole matrix [3,3] (float64) for MuJoCo's projection: square pixels, fovy vertical."""
    fy = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return np.array([[fy, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])


def parse_cameras(cameras, named: set[str]) -> list[CameraSpec]:
    """Turn the ``cameras`` argument of :func:`snerl.envs.make_env` into specs.

    Accepted: ``None`` / ``"default"`` / ``"hemisphere"`` (the reference cells (1,1), (7,4),
    (14,2)); ``"hemisphere-all"`` (all 100 cells); or a list (or comma-separated string) whose
    items are a cell ``(i, j)``, ``"hemi-i-j"``, a MuJoCo camera name in ``named``, or a dict
    ``{"cam_to_world": [[..4x4..]], "fovy": degrees, "name": optional}``.
    """
    if cameras is None or cameras in ("default", "hemisphere"):
        cameras = list(DEFAULT_CELLS)
    elif cameras == "hemisphere-all":
        cameras = [(i, j) for i in range(HEMI_LONGITUDES) for j in range(HEMI_LATITUDES)]
    elif isinstance(cameras, str):
        cameras = [c.strip() for c in cameras.split(",") if c.strip()]
    specs = [_parse_one(c, k, named) for k, c in enumerate(cameras)]
    if not specs:
        raise InputError("cameras: expected at least one camera")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise InputError(f"cameras: duplicate camera names {names}")
    return specs


def _parse_one(item, index: int, named: set[str]) -> CameraSpec:
    if isinstance(item, dict):
        pose = np.asarray(item["cam_to_world"], dtype=np.float64)
        check_pose(pose, f"cameras[{index}].cam_to_world")
        return CameraSpec(
            "pose",
            str(item.get("name", f"pose-{index}")),
            cam_to_world=tuple(tuple(float(v) for v in row) for row in pose),
            fovy=float(item.get("fovy", HEMI_FOVY)),
        )
    if isinstance(item, (tuple, list)) and len(item) == 2:
        cell = (int(item[0]), int(item[1]))
        hemisphere_offset(cell)  # validates the range
        return CameraSpec("hemi", f"hemi-{cell[0]}-{cell[1]}", cell=cell)
    if isinstance(item, str):
        match = _HEMI_NAME.match(item)
        if match:
            return _parse_one((int(match[1]), int(match[2])), index, named)
        if item in named:
            return CameraSpec("named", item)
    raise InputError(
        f"cameras[{index}] = {item!r}: expected a hemisphere cell (i, j) or 'hemi-i-j', "
        f"one of the model's cameras {sorted(named)}, or a dict with 'cam_to_world'"
    )


def check_pose(pose: np.ndarray, what: str, tol: float = 1e-4) -> None:
    """Raise ValueError naming ``what`` unless ``pose`` is a finite rigid transform [4,4]."""
    if pose.shape != (4, 4):
        raise InputError(f"{what}: expected shape [4, 4], got {list(pose.shape)}")
    if not np.all(np.isfinite(pose)):
        raise InputError(f"{what}: non-finite values")
    rot = pose[:3, :3]
    if np.abs(rot @ rot.T - np.eye(3)).max() > tol or np.linalg.det(rot) < 0:
        raise InputError(f"{what}: rotation is not orthonormal with det +1")
    if np.abs(pose[3] - np.array([0, 0, 0, 1])).max() > tol:
        raise InputError(f"{what}: last row must be [0, 0, 0, 1]")
