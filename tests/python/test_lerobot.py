"""LeRobot interop (snerl.lerobot_io, snerl export-lerobot / import-lerobot).

Round trip of a tiny collected dataset (exact with PNG images), LeRobot's own loader on the
export, import of a foreign LeRobot dataset with a calibration file (resizing), the
calibration errors, and the commands without lerobot installed.
"""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from conftest import _pose, calibration  # noqa: E402
from snerl.cli import main  # noqa: E402
from snerl.store import Dataset, validate  # noqa: E402

HAVE_LEROBOT = importlib.util.find_spec("lerobot") is not None
needs_lerobot = pytest.mark.skipif(not HAVE_LEROBOT, reason="needs the extra snerl[lerobot]")
TASK = "window-open"


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    from snerl.collect import collect

    out = tmp_path_factory.mktemp("lerobot") / "src"
    collect(TASK, out, episodes=2, steps=4, image_size=32, policy="mixed", seed=0,
            progress=False)
    return out


@pytest.fixture(scope="module")
def exported(collected):
    out = collected.parent / "exported"
    assert main(["export-lerobot", str(collected), "--out", str(out), "--quiet"]) == 0
    return out


@needs_lerobot
def test_round_trip_is_exact(collected, exported, tmp_path):
    out = tmp_path / "back"
    assert main(["import-lerobot", "--root", str(exported), "--out", str(out), "--quiet"]) == 0
    assert validate(out) == []
    src, back = Dataset(collected), Dataset(out)
    assert len(back) == len(src) == 2
    for e in range(2):
        a, b = src.episode(e), back.episode(e)
        assert set(a) == set(b)
        for name in a:  # rgb, semantic, poses, intrinsics, state, action, reward, success...
            assert a[name].dtype == b[name].dtype, name
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    for key in ("task", "env_id", "image_size", "num_views", "cameras", "has_semantic",
                "classes", "near", "far", "scene_bounds", "white_background", "policy",
                "state_dim", "action_dim", "steps_per_episode"):
        assert back.meta[key] == src.meta[key], key


@needs_lerobot
def test_lerobot_loads_the_export(collected, exported):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    lds = LeRobotDataset(f"snerl/{exported.name}", root=exported, video_backend="pyav")
    assert lds.num_episodes == 2 and len(lds) == 8 and lds.fps == 80
    names = Dataset(collected).meta["cameras"]["names"]
    assert lds.meta.camera_keys == [f"observation.images.{n}" for n in names]
    ep = Dataset(collected).episode(1)
    item = lds[4 + 2]  # episode 1, step 2
    assert item["episode_index"].item() == 1 and item["frame_index"].item() == 2
    assert item["task"] == TASK
    for v, n in enumerate(names):
        img = (item[f"observation.images.{n}"].numpy() * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(img.transpose(1, 2, 0), ep["rgb"][2, v])
        np.testing.assert_array_equal(item[f"snerl.semantic.{n}"].numpy(), ep["semantic"][2, v])
        np.testing.assert_array_equal(item[f"snerl.cam_to_world.{n}"].numpy(),
                                      ep["cam_to_world"][2, v])
    np.testing.assert_array_equal(item["observation.state"].numpy(), ep["state"][2])
    np.testing.assert_array_equal(item["action"].numpy(), ep["action"][2])
    assert item["next.reward"].item() == pytest.approx(float(ep["reward"][2]), abs=0)
    assert bool(item["next.success"].item()) == bool(ep["success"][2])
    # next.done marks each episode's last frame (4 steps an episode).
    assert [bool(lds[i]["next.done"].item()) for i in range(8)] == [False, False, False, True] * 2


@needs_lerobot
def test_video_export_is_close(collected, tmp_path):
    from snerl.lerobot_io import import_lerobot

    out = tmp_path / "videos"
    assert main(["export-lerobot", str(collected), "--out", str(out), "--videos",
                 "--quiet"]) == 0
    assert not (out / "images").exists()
    back = import_lerobot(out, tmp_path / "back", log=lambda msg: None)
    src, b = Dataset(collected).episode(1), Dataset(back["out"]).episode(1)
    assert np.abs(src["rgb"].astype(int) - b["rgb"]).mean() < 8  # lossy, but the same pictures
    for name in ("semantic", "cam_to_world", "state", "action", "reward", "success"):
        np.testing.assert_array_equal(src[name], b[name], err_msg=name)


@needs_lerobot
def test_import_with_the_exported_calibration_file(collected, exported, tmp_path):
    out = tmp_path / "calib"
    calib = exported / "snerl_calibration.json"
    assert main(["import-lerobot", "--root", str(exported), "--cameras", "hemi-7-4,hemi-1-1",
                 "--calibration", str(calib), "--no-semantic", "--out", str(out),
                 "--quiet"]) == 0
    assert validate(out) == []
    back = Dataset(out)
    assert back.meta["has_semantic"] is False and back.meta["classes"] == ["background"]
    assert back.meta["cameras"]["names"] == ["hemi-7-4", "hemi-1-1"]
    src = Dataset(collected).episode(0)
    b = back.episode(0)
    assert "semantic" not in b
    order = [1, 0]  # hemi-7-4 is view 1 of the source
    np.testing.assert_array_equal(b["rgb"], src["rgb"][:, order])
    # the file holds the first scene's poses and intrinsics, exactly (float32 -> JSON -> float32)
    np.testing.assert_array_equal(b["cam_to_world"][0], src["cam_to_world"][0, order])
    np.testing.assert_array_equal(b["intrinsics"][0], src["intrinsics"][0, order])


@needs_lerobot
def test_foreign_dataset_with_calibration_is_resized(foreign, tmp_path):
    from snerl.lerobot_io import import_lerobot

    notes = []
    out = tmp_path / "imported"
    summary = import_lerobot(foreign, out, cameras="front,wrist",
                             calibration=calibration(tmp_path / "calib.json"), log=notes.append)
    assert summary["image_size"] == [24, 32] and summary["has_semantic"] is False
    assert len(notes) == 1 and "wrist" in notes[0] and "12x16 to 24x32" in notes[0]
    assert validate(out) == []
    ds = Dataset(out)
    m = ds.meta
    assert m["has_semantic"] is False and m["num_views"] == 2 and m["episodes"] == 2
    assert m["near"] == 0.05 and m["far"] == 2.0 and m["task"] == "pick the cube"
    assert (m["state_dim"], m["action_dim"]) == (3, 2)
    ep = ds.episode(1)
    assert ep["rgb"].shape == (3, 2, 24, 32, 3) and "semantic" not in ep
    np.testing.assert_array_equal(ep["episode"], [1, 1, 1])
    np.testing.assert_array_equal(ep["reward"], np.zeros(3, np.float32))
    # the wrist camera is upscaled 2x: its intrinsics double
    np.testing.assert_allclose(ep["intrinsics"][0, 1], [[30, 0, 16], [0, 30, 12], [0, 0, 1]])
    np.testing.assert_allclose(ep["intrinsics"][0, 0], [[30, 0, 16], [0, 30, 12], [0, 0, 1]])
    np.testing.assert_array_equal(ep["cam_to_world"][2, 1], np.asarray(_pose([0, 1, 1])))
    assert main(["dataset", "check", str(out)]) == 0


@needs_lerobot
def test_missing_calibration_is_a_clear_error(foreign, tmp_path, capsys):
    def run(*extra):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        rc = main(["import-lerobot", "--root", str(foreign), "--out", str(out), "--quiet",
                   *extra])
        return rc, capsys.readouterr().err

    rc, err = run()
    assert rc == 2 and "no camera calibration" in err and "front, wrist" in err
    assert "--calibration" in err and "cam_to_world" in err

    missing = tmp_path / "nope.json"
    rc, err = run("--calibration", str(missing))
    assert rc == 2 and str(missing) in err and "not found" in err and "intrinsics" in err

    partial = calibration(tmp_path / "front-only.json", cameras=("front",))
    rc, err = run("--calibration", str(partial))
    assert rc == 2 and str(partial) in err and "camera 'wrist'" in err and "missing" in err
    assert "cam_to_world" in err and "has cameras: front" in err

    bad = json.loads(calibration(tmp_path / "bad.json").read_text())
    bad["cameras"]["wrist"]["cam_to_world"][0][0] = 2.0
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    rc, err = run("--calibration", str(tmp_path / "bad.json"))
    assert rc == 2 and "camera 'wrist': cam_to_world" in err and "orthonormal" in err

    rc, err = run("--cameras", "front,top", "--calibration", str(partial))
    assert rc == 2 and "top" in err and "observation.images.{front, wrist}" in err


def test_commands_without_lerobot(tmp_path, monkeypatch, capsys):
    for mod in ("lerobot", "lerobot.datasets", "lerobot.datasets.lerobot_dataset"):
        monkeypatch.setitem(sys.modules, mod, None)  # import fails as if not installed
    rc = main(["export-lerobot", str(tmp_path / "src"), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'snerl[lerobot]'" in err
    rc = main(["import-lerobot", "--root", str(tmp_path), "--out", str(tmp_path / "y")])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'snerl[lerobot]'" in err


def test_snerl_imports_without_lerobot():
    code = ("import sys; sys.modules['lerobot'] = None\n"
            "import snerl, snerl.lerobot_io\n"
            "from snerl.cli import build_parser\n"
            "help = build_parser().format_help()\n"
            "assert 'import-lerobot' in help and 'export-lerobot' in help, help\n"
            "assert sys.modules['lerobot'] is None\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "scripting"
                                           / "python")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)


def test_opencv_convention_calibration_is_converted(tmp_path):
    """A calibration in OpenCV's convention (+z forward, +y down) gives snerl's poses: the
    same camera, its y and z axes flipped; an unknown convention is refused by name."""
    import json

    from snerl.lerobot_io import CalibrationError, load_calibration

    path = calibration(tmp_path / "gl.json")
    gl = load_calibration(path, ["front"])["cameras"]["front"]["cam_to_world"]
    calib = json.loads(path.read_text())
    cv = np.array(calib["cameras"]["front"]["cam_to_world"]) @ np.diag([1.0, -1.0, -1.0, 1.0])
    calib["cameras"]["front"]["cam_to_world"] = cv.tolist()
    calib["convention"] = "opencv"
    (tmp_path / "cv.json").write_text(json.dumps(calib))
    got = load_calibration(tmp_path / "cv.json", ["front"])["cameras"]["front"]["cam_to_world"]
    np.testing.assert_allclose(got, gl, atol=1e-12)
    calib["convention"] = "blender"
    (tmp_path / "bad.json").write_text(json.dumps(calib))
    with pytest.raises(CalibrationError, match="bad.json: field 'convention'"):
        load_calibration(tmp_path / "bad.json", ["front"])


def _quat_xyzw(angle: float, axis) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([*(np.sin(angle / 2) * axis), np.cos(angle / 2)])


@needs_lerobot
def test_a_moving_camera_takes_its_pose_per_frame_from_the_end_effector(tmp_path):
    """A wrist camera: its pose per frame is the end effector's (position and xyzw quaternion
    in observation.state[0:7]) times a fixed hand-eye transform; the fixed camera keeps its
    matrix. Bad pose sources are refused naming the file, camera and field."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from snerl.lerobot_io import CalibrationError, import_lerobot

    feats = {"observation.images.front": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]},
             "observation.images.wrist": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]},
             "observation.state": {"dtype": "float32", "shape": (9,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None}}
    root = tmp_path / "arm"
    lds = LeRobotDataset.create("test/arm", 10, feats, root=root, use_videos=False)
    rng = np.random.default_rng(1)
    states = []
    for t in range(4):
        state = np.concatenate([[0.1 * t, 0.2, 0.5 - 0.05 * t], _quat_xyzw(0.3 * t, [0, 0, 1]), [0.0, 1.0]])
        states.append(state)
        lds.add_frame({"task": "reach", "observation.images.front": rng.integers(0, 256, (8, 8, 3), dtype=np.uint8),
                       "observation.images.wrist": rng.integers(0, 256, (8, 8, 3), dtype=np.uint8),
                       "observation.state": state.astype(np.float32), "action": np.zeros(2, np.float32)})
    lds.save_episode()
    lds.finalize()

    hand_eye = np.eye(4)
    hand_eye[:3, 3] = [0.0, 0.0, 0.05]
    calib = json.loads(calibration(tmp_path / "calib.json").read_text())
    del calib["cameras"]["wrist"]["cam_to_world"]
    calib["cameras"]["wrist"].update(pose={"feature": "observation.state", "format": "xyz_xyzw", "slice": [0, 7],
                                           "hand_eye": hand_eye.tolist()}, image_size=[8, 8])
    calib["cameras"]["front"]["image_size"] = [8, 8]
    (tmp_path / "moving.json").write_text(json.dumps(calib))
    import_lerobot(root, tmp_path / "out", calibration=tmp_path / "moving.json", log=lambda m: None)
    ep = Dataset(tmp_path / "out").episode(0)
    for t, state in enumerate(states):
        c, s = np.cos(0.3 * t), np.sin(0.3 * t)
        ee = np.array([[c, -s, 0, state[0]], [s, c, 0, state[1]], [0, 0, 1, state[2]], [0, 0, 0, 1]])
        np.testing.assert_allclose(ep["cam_to_world"][t, 1], ee @ hand_eye, atol=1e-6)
        np.testing.assert_array_equal(ep["cam_to_world"][t, 0], np.asarray(_pose([0, 0, 1]), np.float32))
    assert "pose_feature" in Dataset(tmp_path / "out").meta["cameras"]["spec"]["views"][1]

    def refused(change, message):
        bad = json.loads(json.dumps(calib))
        change(bad["cameras"]["wrist"])
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(CalibrationError, match=message):
            import_lerobot(root, tmp_path / f"bad-{len(os.listdir(tmp_path))}", calibration=tmp_path / "bad.json")

    refused(lambda w: w["pose"].update(feature="observation.ee"), r"bad.json: camera 'wrist': pose: feature 'observation.ee'")
    refused(lambda w: w["pose"].update(slice=[0, 6]), r"camera 'wrist': pose: slice: expected \[start, start \+ 7\]")
    refused(lambda w: w["pose"].update(format="euler"), r"camera 'wrist': pose: format")
    refused(lambda w: w.update(cam_to_world=np.eye(4).tolist()), "exactly one of 'cam_to_world'")
    refused(lambda w: w["pose"].update(slice=[2, 9]), r"frame 0: quaternion .* is not a unit quaternion")


# ---------------------------------------------------------------------------------------------
# Pretraining on a LeRobot dataset directly (lerobot:ROOT, snerl.scene_sources)

TINY = ["--size", "tiny", "--rays", "64", "--render-every", "3", "--progress-every", "3",
        "--precrop-steps", "0"]


def _losses(run: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k.startswith("loss/")} for r in rows]


@needs_lerobot
def test_pretraining_on_a_lerobot_dataset_equals_pretraining_on_its_import(collected, exported, tmp_path):
    """The same scenes, in the same order, with the same poses and masks: the run on
    lerobot:ROOT (frames through LeRobot's loader) is the run on the converted dataset, loss
    for loss; and it resumes."""
    back = tmp_path / "back"
    assert main(["import-lerobot", "--root", str(exported), "--out", str(back), "--quiet"]) == 0
    direct, converted = tmp_path / "direct", tmp_path / "converted"
    assert main(["pretrain", f"lerobot:{exported}", "--out", str(direct), "--steps", "3", *TINY]) == 0
    assert main(["pretrain", str(back), "--out", str(converted), "--steps", "3", *TINY]) == 0
    assert _losses(direct) == _losses(converted)
    assert "loss/semantic" in _losses(direct)[0]  # the masks snerl exported are read too
    summary = json.loads((direct / "summary.json").read_text())
    assert summary["dataset"] == f"lerobot:{exported}" and (direct / "renders" / "step_000003.png").exists()
    assert main(["pretrain", f"lerobot:{exported}", "--out", str(direct), "--steps", "5", "--resume", *TINY]) == 0
    assert main(["pretrain", str(back), "--out", str(converted), "--steps", "5", "--resume", *TINY]) == 0
    assert _losses(direct) == _losses(converted) and len(_losses(direct)) == 5


@needs_lerobot
def test_a_foreign_lerobot_dataset_pretrains_with_a_calibration_file(foreign, tmp_path, capsys):
    from snerl.lerobot_io import import_lerobot
    from snerl.scene_sources import open_scenes

    calib = calibration(tmp_path / "calib.json")
    scenes = open_scenes(f"lerobot:{foreign}", cameras="front,wrist", calibration=calib)
    imported = import_lerobot(foreign, tmp_path / "imported", cameras="front,wrist", calibration=calib,
                              log=lambda m: None)
    ds = Dataset(imported["out"])
    assert len(scenes) == 6 and scenes.meta["has_semantic"] is False
    for i, e, t in ((0, 0, 0), (4, 1, 1)):  # scenes are frames in order: episode 1 starts at 3
        s, ep = scenes.scene(i), ds.episode(e)
        np.testing.assert_array_equal(s["rgb"], ep["rgb"][t])  # the wrist camera resized alike
        np.testing.assert_array_equal(s["cam_to_world"], ep["cam_to_world"][t])
        np.testing.assert_allclose(s["intrinsics"], ep["intrinsics"][t], rtol=1e-6)
    direct, converted = tmp_path / "direct", tmp_path / "converted"
    args = ["--steps", "3", "--no-semantic", *TINY]
    assert main(["pretrain", f"lerobot:{foreign}", "--cameras", "front,wrist", "--calibration", str(calib),
                 "--out", str(direct), *args]) == 0
    assert main(["pretrain", imported["out"], "--out", str(converted), *args]) == 0
    assert _losses(direct) == _losses(converted)
    # Without a calibration the error is import-lerobot's; the LeRobot options are refused
    # for a snerl dataset.
    capsys.readouterr()
    assert main(["pretrain", f"lerobot:{foreign}", "--out", str(tmp_path / "x"), *args]) == 2
    assert "no camera calibration" in capsys.readouterr().err
    assert main(["pretrain", imported["out"], "--calibration", str(calib), "--out", str(tmp_path / "y"), *args]) == 2
    err = capsys.readouterr().err
    assert "--calibration: only for a lerobot:ROOT dataset" in err and imported["out"] in err


@needs_lerobot
def test_bench_lerobot_measures_both_paths(tmp_path, capsys):
    figures = tmp_path / "bench.json"
    assert main(["bench", "lerobot", "--episodes", "1", "--steps", "4", "--image-size", "32", "--size", "tiny",
                 "--rays", "32", "--reads", "4", "--train-steps", "2", "--json", str(figures)]) == 0
    out = capsys.readouterr().out
    assert "lerobot-png (png): 4 scenes x 3 views at 32x32" in out and "lerobot-video (video)" in out
    assert out.count("converting pays off after") == 2
    f = json.loads(figures.read_text())
    for kind in ("png", "video"):
        assert f[kind]["convert_s"] > 0 and f[kind]["reads_per_s_direct"] > 0 and f[kind]["steps_per_s_converted"] > 0
