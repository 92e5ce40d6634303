"""Multi-view Meta-World as a gymnasium environment (RGB, semantic masks, camera poses)."""

from __future__ import annotations

import importlib.metadata
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default; must precede `import mujoco`

import gymnasium as gym
import mujoco
import numpy as np

from snerl.envs.cameras import (CameraSpec, hemisphere_offset, intrinsics, look_at,
                                parse_cameras, upright)
from snerl.envs.render import MultiViewRenderer
from snerl.envs.semantics import build_class_map
from snerl.errors import InputError

# Tasks where the cameras are centred on the object's initial position (the rest: the target),
# and where the object starts at the same place every episode, as in the reference.
_CENTRE_ON_OBJECT = {"window-open"}
_FIXED_INIT = {"window-open"}
# A world box around Meta-World's table workspace (metres): bounds for scene reconstruction.
SCENE_BOUNDS = [[-0.6, 0.1, -0.1], [0.6, 1.1, 0.7]]


def all_tasks() -> list[str]:
    """Every Meta-World v3 task by its short name (``window-open``), sorted."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return sorted(k[:-3] for k in ALL_V3_ENVIRONMENTS)


def resolve_task(task: str) -> tuple[str, str]:
    """'window-open' / 'window-open-v2' / 'window-open-v3' -> ('window-open', 'window-open-v3').

    Meta-World 3 only ships -v3 tasks (the paper used -v2); the real id is recorded.
    """
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    short = task
    for suffix in ("-v1", "-v2", "-v3"):
        if short.endswith(suffix):
            short = short[: -len(suffix)]
    env_id = f"{short}-v3"
    if env_id not in ALL_V3_ENVIRONMENTS:
        known = ", ".join(sorted(k[:-3] for k in ALL_V3_ENVIRONMENTS))
        raise InputError(f"unknown Meta-World task {task!r}; known tasks: {known}")
    return short, env_id


def package_versions() -> dict[str, str]:
    """Versions of the packages that determine the data (for meta.json)."""
    import snerl

    out = {"snerl": snerl.__version__}
    for pkg in ("mujoco", "metaworld", "numpy", "gymnasium"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def make_metaworld(task: str, env_id: str, seed: int | None, random_init: bool | None = None):
    """The Meta-World v3 env of ``task`` (``env_id`` from :func:`resolve_task`), its object and
    goal placement drawn from its own seeded RNG (Meta-World otherwise draws from the global
    numpy one); ``random_init=None``: fixed for the tasks whose objects never move
    (``_FIXED_INIT``), random otherwise. Returns ``(env, random_init)``. Every snerl
    environment (the multi-view one, the state-only one of ``snerl.rl``) is made here."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    mw = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{env_id}-goal-observable"](seed=seed)
    if random_init is None:
        random_init = task not in _FIXED_INIT
    mw.seeded_rand_vec = True
    mw._freeze_rand_vec = not random_init
    if not random_init and task in _FIXED_INIT:
        mw._last_rand_vec = np.asarray(mw.init_config["obj_init_pos"], dtype=np.float64)
    return mw, bool(random_init)


def repeat_action(mw, action, repeat: int):
    """``action`` applied ``repeat`` times (stopping at the episode's end): the last state, the
    summed reward, terminated, truncated and the last info."""
    total, info, terminated, truncated, state = 0.0, {}, False, False, None
    for _ in range(repeat):
        state, reward, terminated, truncated, info = mw.step(np.asarray(action, dtype=np.float32))
        total += float(reward)
        if terminated or truncated:
            break
    return state, total, bool(terminated), bool(truncated), info


class MultiViewMetaWorld(gym.Env):
    """A Meta-World task seen by V cameras.

    Observation (gymnasium Dict): ``rgb`` uint8 [V,H,W,3], ``semantic`` uint8 [V,H,W] (class ids,
    names in ``self.classes``), ``cam_to_world`` float32 [V,4,4], ``intrinsics`` float32 [V,3,3],
    ``state`` float32 [39] (Meta-World's observation). Reward and ``info["success"]`` are
    Meta-World's; with ``action_repeat`` k the rewards of the k steps are summed and the info is
    the last one's. With ``pixels=False`` the observation is ``state`` alone and a step
    renders nothing (state baselines, e.g. ``recipes/torchrl_sac.py``).

    Registered with gymnasium as ``snerl/TASK-v0`` (:mod:`snerl.envs.registration`);
    ``render_mode="rgb_array"`` makes :meth:`render` return the views tiled side by side.
    """

    # Meta-World's simulator runs at 80 agent steps per second; action repeat k shows every k-th.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(self, task: str, cameras=None, image_size=128, action_repeat: int = 1,
                 white_background: bool = True, seed: int | None = None,
                 near: float | None = None, far: float | None = None,
                 random_init: bool | None = None, max_episode_steps: int | None = None,
                 render_mode: str | None = None, pixels: bool = True):
        if action_repeat < 1:
            raise InputError(f"action_repeat: expected >= 1, got {action_repeat}")
        if render_mode not in (None, "rgb_array"):
            raise InputError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        # Without pixels the observation is the state alone and steps render nothing (state
        # baselines); render() still draws the views.
        self.pixels = bool(pixels)
        self.metadata = {**type(self).metadata, "render_fps": 80 / action_repeat}
        self.task, self.env_id = resolve_task(task)
        self.height, self.width = _size(image_size)
        self.action_repeat = int(action_repeat)
        self.white_background = bool(white_background)
        self.seed_value = seed
        self._mw, self.random_init = make_metaworld(self.task, self.env_id, seed, random_init)
        # In agent steps: Meta-World ends an episode after max_path_length simulator steps,
        # which action repeat reaches sooner.
        limit = -(-self._mw.max_path_length // self.action_repeat)
        self.max_episode_steps = min(int(max_episode_steps or limit), limit)
        model = self._mw.model
        named = {model.camera(i).name for i in range(model.ncam)}
        self.cameras: list[CameraSpec] = parse_cameras(cameras, named)
        self.near, self.far = _near_far(self.cameras, near, far)
        self.classes, self._geom_class = build_class_map(model, self.task)
        self.num_views = len(self.cameras)
        # Made on first use: an environment without pixels may never render.
        self._renderer: MultiViewRenderer | None = None
        self._lut_key, self._lut = None, None
        self._centre = np.zeros(3)
        self.action_space = self._mw.action_space
        self.observation_space = self._make_observation_space()
        self._steps = 0

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options=None):
        """Reset the task (re-seeding Meta-World's RNG if ``seed`` is given) and re-centre."""
        super().reset(seed=seed)
        if seed is not None:
            self._mw.seed(int(seed))
        state, info = self._mw.reset()
        self._steps = 0
        self._centre = self._hemisphere_centre()
        return self._observe(state), dict(info)

    def step(self, action):
        """Apply ``action`` [4] ``action_repeat`` times. Returns (obs, reward, term, trunc, info)."""
        state, total, terminated, truncated, info = repeat_action(self._mw, action, self.action_repeat)
        self._steps += 1
        truncated = bool(truncated or self._steps >= self.max_episode_steps)
        return self._observe(state), total, bool(terminated), truncated, dict(info)

    def render(self):
        """With ``render_mode="rgb_array"``: the current views side by side, one uint8
        [H, V * W, 3] frame; otherwise None (gymnasium's contract)."""
        if self.render_mode != "rgb_array":
            return None
        views = self._render_views()[0]
        return np.ascontiguousarray(np.concatenate(list(views), axis=1))

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
        self._mw.close()

    # -- properties ------------------------------------------------------------------------

    @property
    def unwrapped_metaworld(self):
        """The underlying Meta-World environment."""
        return self._mw

    @property
    def model(self) -> mujoco.MjModel:
        return self._mw.model

    @property
    def data(self) -> mujoco.MjData:
        return self._mw.data

    @property
    def centre(self) -> np.ndarray:
        """Centre [3] of the hemisphere cameras for this episode."""
        return self._centre.copy()

    def camera_layout(self) -> dict:
        """The ``cameras`` entry of meta.json: layout, names and the full spec."""
        kinds = {c.kind for c in self.cameras}
        layout = {"hemi": "hemisphere", "named": "metaworld", "pose": "explicit"}[kinds.pop()] \
            if len(kinds) == 1 else "mixed"
        spec = {"views": [c.to_json() for c in self.cameras],
                "centre": "object-initial" if self.task in _CENTRE_ON_OBJECT else "target",
                "longitudes": 20, "latitudes": 5, "upright": True}
        return {"layout": layout, "names": [c.name for c in self.cameras], "spec": spec}

    # -- internals -------------------------------------------------------------------------

    def _hemisphere_centre(self) -> np.ndarray:
        mw = self._mw
        src = mw.obj_init_pos if self.task in _CENTRE_ON_OBJECT else mw._target_pos
        return np.asarray(src, dtype=np.float64)[:3].copy()

    def camera_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(cam_to_world float64 [V,4,4], fovy degrees [V]) of the current frame."""
        poses = np.empty((self.num_views, 4, 4))
        fovys = np.empty(self.num_views)
        for v, cam in enumerate(self.cameras):
            poses[v], fovys[v] = self._pose_of(cam)
        return poses, fovys

    def _pose_of(self, cam: CameraSpec) -> tuple[np.ndarray, float]:
        if cam.kind == "hemi":
            eye = self._centre + hemisphere_offset(cam.cell, cam.radius)
            return look_at(eye, self._centre), cam.fovy
        if cam.kind == "pose":
            return np.array(cam.cam_to_world, dtype=np.float64), cam.fovy
        model, data = self._mw.model, self._mw.data
        cid = model.camera(cam.name).id
        pose = np.eye(4)
        pose[:3, :3] = data.cam_xmat[cid].reshape(3, 3)
        pose[:3, 3] = data.cam_xpos[cid]
        return upright(pose)[0], float(model.cam_fovy[cid])

    def _render_views(self):
        if self._renderer is None:
            self._renderer = MultiViewRenderer(self._mw.model, self.num_views, self.height, self.width,
                                               self.near, self.far, skybox=not self.white_background)
        poses, fovys = self.camera_poses()
        rgb, seg = self._renderer.render(self._mw.data, poses, fovys)
        semantic = self._class_lut()[seg]
        if self.white_background:
            rgb[seg == 0] = 255  # no geometry hit: the far plane / sky
        return rgb, semantic, poses, fovys

    def _class_lut(self) -> np.ndarray:
        """uint8 [n_segments+1]: segment id -> class id (0 = background)."""
        key = self._renderer._scene.ngeom
        if key != self._lut_key:
            objtype, objid = self._renderer.geom_lut()
            lut = np.zeros(len(objid), dtype=np.uint8)
            for seg in range(1, len(objid)):
                if objtype[seg] != int(mujoco.mjtObj.mjOBJ_GEOM):
                    raise RuntimeError(
                        f"{self.env_id}: rendered object of type {objtype[seg]} (id "
                        f"{objid[seg]}) is not a geom and has no semantic class")
                lut[seg] = self._geom_class[objid[seg]]
            self._lut_key, self._lut = key, lut
        return self._lut

    def _observe(self, state) -> dict:
        self.last_state = np.asarray(state, dtype=np.float64)  # exact input for expert policies
        if not self.pixels:
            return {"state": np.asarray(state, dtype=np.float32)}
        rgb, semantic, poses, fovys = self._render_views()
        k = np.stack([intrinsics(f, self.height, self.width) for f in fovys])
        return {"rgb": rgb, "semantic": semantic, "cam_to_world": poses.astype(np.float32),
                "intrinsics": k.astype(np.float32),
                "state": np.asarray(state, dtype=np.float32)}

    def _make_observation_space(self) -> gym.spaces.Dict:
        v, h, w = self.num_views, self.height, self.width
        s = self._mw.observation_space
        # Meta-World's own bounds do not hold its goal entries (declared [0, 0]): no bounds.
        state = gym.spaces.Box(-np.inf, np.inf, s.shape, np.float32)
        if not self.pixels:
            return gym.spaces.Dict({"state": state})
        return gym.spaces.Dict({
            "rgb": gym.spaces.Box(0, 255, (v, h, w, 3), np.uint8),
            "semantic": gym.spaces.Box(0, len(self.classes) - 1, (v, h, w), np.uint8),
            "cam_to_world": gym.spaces.Box(-np.inf, np.inf, (v, 4, 4), np.float32),
            "intrinsics": gym.spaces.Box(0, np.inf, (v, 3, 3), np.float32),
            "state": state,
        })


def _size(image_size) -> tuple[int, int]:
    if isinstance(image_size, int):
        return image_size, image_size
    h, w = (int(x) for x in image_size)
    return h, w


def _near_far(cameras, near, far) -> tuple[float, float]:
    """Clip planes: 0.05..1.2 m around the hemisphere (radius 0.5), 0.05..4 m otherwise."""
    default_far = 1.2 if all(c.kind == "hemi" for c in cameras) else 4.0
    near = 0.05 if near is None else float(near)
    far = default_far if far is None else float(far)
    if not 0 < near < far:
        raise InputError(f"near/far: expected 0 < near < far, got near={near}, far={far}")
    return near, far


def make_env(task: str, cameras=None, image_size=128, action_repeat: int = 1,
             white_background: bool = True, seed: int | None = None, **kwargs):
    """Create a :class:`MultiViewMetaWorld` (see there for the observation)."""
    return MultiViewMetaWorld(task, cameras=cameras, image_size=image_size,
                              action_repeat=action_repeat, white_background=white_background,
                              seed=seed, **kwargs)
