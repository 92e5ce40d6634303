"""The multi-view tasks through gymnasium: registered ids, gymnasium's own environment
checker, rgb_array rendering (views tiled) and vector environments."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import snerl.envs  # noqa: F401  (registers snerl/TASK-v0)


def test_every_task_is_registered_and_makes_from_a_plain_import():
    ids = snerl.envs.register_all()
    assert {"snerl/window-open-v0", "snerl/hammer-v0", "snerl/drawer-open-v0", "snerl/soccer-v0"} <= set(ids)
    assert len(ids) == 50  # every Meta-World v3 task
    code = "import gymnasium, snerl.envs; e = gymnasium.make('snerl/window-open-v0', image_size=16); print(e.spec.id)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={"MUJOCO_GL": "egl"})
    assert out.returncode == 0 and "snerl/window-open-v0" in out.stdout, out.stderr[-2000:]


def test_gymnasiums_env_checker_passes():
    env = gymnasium.make("snerl/window-open-v0", image_size=24, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_without_pixels_the_observation_is_the_state_and_the_same_as_with_them():
    plain = gymnasium.make("snerl/window-open-v0", pixels=False, action_repeat=5)
    full = gymnasium.make("snerl/window-open-v0", image_size=16, action_repeat=5)
    check_env(plain.unwrapped)
    (a, _), (b, _) = plain.reset(seed=4), full.reset(seed=4)
    assert list(a) == ["state"] and list(plain.observation_space.spaces) == ["state"]
    for _ in range(3):
        action = np.array([0.3, -0.2, 0.1, 0.5], np.float32)
        (a, ra, *_), (b, rb, *_) = plain.step(action), full.step(action)
        np.testing.assert_array_equal(a["state"], b["state"])
        assert ra == rb


def test_rgb_array_render_tiles_the_views_and_fps_follows_the_action_repeat():
    env = gymnasium.make("snerl/hammer-v0", image_size=(16, 20), action_repeat=4, render_mode="rgb_array")
    obs, _ = env.reset(seed=3)
    frame = env.render()
    assert frame.shape == (16, 3 * 20, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, np.concatenate(list(obs["rgb"]), axis=1))
    assert env.metadata["render_fps"] == 20
    assert gymnasium.make("snerl/hammer-v0", image_size=16).unwrapped.render() is None  # no render mode
    with pytest.raises(ValueError, match="render_mode"):
        snerl.envs.make_env("hammer", image_size=16, render_mode="ansi")


def test_vector_environments_step_in_lockstep():
    venv = gymnasium.make_vec("snerl/window-open-v0", num_envs=2, vectorization_mode="sync", image_size=16)
    obs, _ = venv.reset(seed=0)
    assert obs["rgb"].shape == (2, 3, 16, 16, 3) and obs["cam_to_world"].shape == (2, 3, 4, 4)
    obs, reward, terminated, truncated, _ = venv.step(venv.action_space.sample())
    assert reward.shape == (2,) and not terminated.any() and not truncated.any()
    venv.close()
