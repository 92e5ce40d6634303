"""snerl.envs: determinism, the pose convention (projection onto semantic pixels), class maps."""

import numpy as np
import pytest

from snerl.envs import make_env
from snerl.envs.cameras import hemisphere_offset, look_at, parse_cameras
from snerl.envs.semantics import TASK_OBJECTS

TASKS = ["window-open", "hammer", "drawer-open", "soccer"]


def project(point, cam_to_world, k):
    """Pixel (u, v) (column, row; row 0 at the top) of a world point, per docs/datasets.md."""
    p = np.linalg.inv(cam_to_world.astype(np.float64)) @ np.append(point, 1.0)
    x, y, z = p[:3]
    assert z < 0, "point behind the camera"
    u = k[0, 2] + k[0, 0] * x / -z - 0.5
    v = k[1, 2] - k[1, 1] * y / -z - 0.5
    return u, v


def test_observation_matches_space():
    env = make_env("window-open", image_size=32, seed=0)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["rgb"].shape == (3, 32, 32, 3) and obs["rgb"].dtype == np.uint8
    assert obs["semantic"].shape == (3, 32, 32) and obs["semantic"].dtype == np.uint8
    assert obs["cam_to_world"].dtype == np.float32 and obs["intrinsics"].dtype == np.float32
    assert obs["state"].shape == (39,)
    assert env.classes == ["background", "table", "arm", "gripper", "window"]
    assert env.env_id == "window-open-v3"
    obs, reward, term, trunc, info = env.step(np.zeros(4, np.float32))
    assert isinstance(reward, float) and "success" in info
    env.close()


def test_seeded_determinism():
    def rollout():
        env = make_env("soccer", image_size=32, seed=7)
        obs, _ = env.reset(seed=11)
        frames = [obs]
        rng = np.random.default_rng(0)
        for _ in range(3):
            frames.append(env.step(rng.uniform(-1, 1, 4).astype(np.float32))[0])
        env.close()
        return frames

    a, b = rollout(), rollout()
    for fa, fb in zip(a, b):
        for key in fa:
            np.testing.assert_array_equal(fa[key], fb[key], err_msg=key)
    env = make_env("soccer", image_size=32, seed=7)
    other, _ = env.reset(seed=12)
    assert not np.array_equal(other["state"], a[0]["state"]), "reset seed must matter"
    env.close()


@pytest.mark.parametrize("cameras", [
    None,  # the reference hemisphere cells
    ["corner", "corner2", "corner3"],  # Meta-World's: these render upside down natively
    [(0, 0), (10, 3), "hemi-5-2"],
])
def test_projection_of_ball_centre_lands_on_ball(cameras):
    """The ball is a sphere: its centre must project onto ball pixels, at the mask centroid."""
    env = make_env("soccer", cameras=cameras, image_size=128, seed=0)
    obs, _ = env.reset(seed=0)
    ball = env.classes.index("ball")
    centre = env.data.body("soccer_ball").xpos.copy()
    for v in range(env.num_views):
        u, row = project(centre, obs["cam_to_world"][v], obs["intrinsics"][v])
        mask = obs["semantic"][v] == ball
        assert mask.any(), f"view {env.cameras[v].name}: ball not visible"
        assert mask[int(round(row)), int(round(u))], \
            f"view {env.cameras[v].name}: centre projects to ({u:.1f}, {row:.1f}), not on ball"
        rows, cols = np.nonzero(mask)
        assert abs(cols.mean() - u) < 1.5 and abs(rows.mean() - row) < 1.5, \
            f"view {env.cameras[v].name}: mask centroid far from the projected centre"
    env.close()


def test_explicit_pose_and_hemisphere_convention():
    """An explicit pose equals the hemisphere cell with the same eye and target."""
    env = make_env("soccer", image_size=48, seed=0)
    env.reset(seed=0)
    centre = env.centre
    pose = look_at(centre + hemisphere_offset((3, 2)), centre)
    env.close()
    env = make_env("soccer", cameras=[(3, 2), {"cam_to_world": pose, "fovy": 90.0}],
                   image_size=48, seed=0)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["cam_to_world"][0], obs["cam_to_world"][1], atol=1e-6)
    np.testing.assert_array_equal(obs["rgb"][0], obs["rgb"][1])
    # image up is world up: the camera's +y has a positive z component
    assert obs["cam_to_world"][0][2, 1] > 0
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_every_rendered_geom_maps_to_a_class(task):
    env = make_env(task, cameras="hemisphere-all", image_size=24, seed=0)
    obs, _ = env.reset(seed=0)
    objtype, objid = env._renderer.geom_lut()
    import mujoco
    rendered = objid[1:][objid[1:] >= 0]
    assert (objtype[1:][objid[1:] >= 0] == int(mujoco.mjtObj.mjOBJ_GEOM)).all()
    assert len(rendered) > 0
    assert (env._geom_class[rendered] < len(env.classes)).all()
    seen = set(np.unique(obs["semantic"]).tolist())
    for name in ["table", "arm", "gripper", *TASK_OBJECTS[task].values()]:
        assert env.classes.index(name) in seen, f"{task}: class {name} never rendered"
    env.close()


def test_white_background_and_far_plane():
    white = make_env("window-open", image_size=32, seed=0)
    plain = make_env("window-open", image_size=32, seed=0, white_background=False)
    a, _ = white.reset(seed=0)
    b, _ = plain.reset(seed=0)
    np.testing.assert_array_equal(a["semantic"], b["semantic"])
    whitened = np.all(a["rgb"] == 255, axis=-1) & np.any(b["rgb"] != 255, axis=-1)
    assert whitened.mean() > 0.05, "white background changed nothing"
    assert (a["semantic"][whitened] == 0).all(), "only background pixels become white"
    # elsewhere only translucent geoms (window glass) blend with what is behind them
    changed = np.any(a["rgb"] != b["rgb"], axis=-1) & ~whitened
    assert changed.mean() < 0.1
    white.close()
    plain.close()


def test_camera_errors_name_the_choices():
    with pytest.raises(ValueError, match="corner"):
        parse_cameras(["nope"], {"corner", "topview"})
    with pytest.raises(ValueError, match="longitude"):
        parse_cameras([(20, 0)], set())
    with pytest.raises(ValueError, match="unknown Meta-World task"):
        make_env("not-a-task")


def test_reset_does_not_depend_on_the_previous_episode():
    """reset(seed=s) after another, played episode equals reset(seed=s) of a fresh env."""
    def first_frames(env, seed):
        obs, _ = env.reset(seed=seed)
        centre = env.centre
        step = env.step(np.full(4, 0.5, np.float32))[0]
        return obs, step, centre

    fresh = make_env("soccer", image_size=16, seed=0)
    want = first_frames(fresh, 21)
    fresh.close()
    used = make_env("soccer", image_size=16, seed=0)
    used.reset(seed=20)
    rng = np.random.default_rng(0)
    for _ in range(5):
        used.step(rng.uniform(-1, 1, 4).astype(np.float32))
    got = first_frames(used, 21)
    used.close()
    for frame_want, frame_got in zip(want[:2], got[:2]):
        for key in frame_want:
            np.testing.assert_array_equal(frame_got[key], frame_want[key], err_msg=key)
    np.testing.assert_array_equal(got[2], want[2], err_msg="hemisphere centre")
