"""Shared setup for the Python tests: headless MuJoCo, the in-tree package, and the
recipes as modules."""

import importlib.util
import os
import sys
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# The tests' SAC runs lease their replays' memory apart from the machine's real runs
# (snerl.memory_lease), so that neither waits for the other.
os.environ["SNERL_LEASE_DIR"] = tempfile.mkdtemp(prefix="snerl-test-leases-")
_PKG = Path(__file__).resolve().parents[2] / "scripting" / "python"
if str(_PKG) not in sys.path:
    sys.path.insert(0, str(_PKG))
_RECIPES = Path(__file__).resolve().parents[2] / "recipes"


@pytest.fixture
def recipe():
    """``recipe(name)``: the module of ``recipes/{name}.py``, freshly loaded."""
    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, _RECIPES / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    return load

# A LeRobot dataset not written by snerl, and a calibration file for it (the LeRobot import
# tests and the corruption suite).

@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    """A LeRobot dataset not written by snerl: two cameras of different sizes, no calibration,
    no reward or success."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("foreign") / "ds"
    feats = {
        "observation.images.front": {"dtype": "image", "shape": (24, 32, 3),
                                     "names": ["height", "width", "channels"]},
        "observation.images.wrist": {"dtype": "image", "shape": (12, 16, 3),
                                     "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    lds = LeRobotDataset.create("test/foreign", 10, feats, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(2):
        for _ in range(3):
            lds.add_frame({"task": "pick the cube",
                           "observation.images.front": rng.integers(0, 256, (24, 32, 3),
                                                                    dtype=np.uint8),
                           "observation.images.wrist": rng.integers(0, 256, (12, 16, 3),
                                                                    dtype=np.uint8),
                           "observation.state": rng.standard_normal(3).astype(np.float32),
                           "action": rng.standard_normal(2).astype(np.float32)})
        lds.save_episode()
    lds.finalize()
    return root


def _pose(t):
    import numpy as np

    p = np.eye(4)
    p[:3, 3] = t
    return p.tolist()


def calibration(path, cameras=("front", "wrist")):
    """A valid calibration of the foreign dataset's cameras at ``path``."""
    import json

    calib = {"near": 0.05, "far": 2.0, "scene_bounds": [[-1, -1, -1], [1, 1, 1]], "cameras": {}}
    if "front" in cameras:
        calib["cameras"]["front"] = {"intrinsics": {"fx": 30.0, "fy": 30.0, "cx": 16.0,
                                                    "cy": 12.0},
                                     "cam_to_world": _pose([0, 0, 1])}
    if "wrist" in cameras:
        calib["cameras"]["wrist"] = {"intrinsics": [[15.0, 0, 8.0], [0, 15.0, 6.0], [0, 0, 1]],
                                     "cam_to_world": _pose([0, 1, 1]), "image_size": [12, 16]}
    path.write_text(json.dumps(calib))
    return path


@pytest.fixture(scope="session")
def pretrained(tmp_path_factory):
    """A SNeRL checkpoint of a tiny model pretrained briefly on 32 px window-open views."""
    from snerl import pretrain
    from snerl.collect import collect

    root = tmp_path_factory.mktemp("sac-pixels")
    collect("window-open", root / "ds", episodes=1, steps=3, policy="random", seed=1, image_size=32, progress=False)
    model = pretrain.model_config(root / "ds", size="tiny", aux=False)
    pretrain.run(root / "ds", root / "pre", model=model, train={"rays": 64, "seed": 0}, steps=2,
                 render_every=0, checkpoint_every=2, progress_every=0)
    return root / "pre" / "checkpoint.safetensors"


# CI runs every test: with SNERL_FAIL_ON_SKIP=1 (set by tests/run_all.sh) a skipped test —
# a missing extra, an extension built without a component, a plugin not built — fails the
# run instead of passing silently.
_skipped: list[str] = []


def pytest_runtest_logreport(report):
    if report.skipped:
        _skipped.append(report.nodeid)


def pytest_collectreport(report):
    if report.skipped:
        _skipped.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("SNERL_FAIL_ON_SKIP") == "1" and _skipped:
        print(f"\nSNERL_FAIL_ON_SKIP: {len(_skipped)} skipped test(s) count as failures:")
        for nodeid in _skipped:
            print(f"  {nodeid}")
        session.exitstatus = 1
