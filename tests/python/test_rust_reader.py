"""Python writes, Rust reads: the Rust dataset reader (``snerl._snerl.Dataset``) against the
Python store (``snerl.store``) on a real dataset collected with ``snerl.collect.collect``."""

from __future__ import annotations

import gc
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

_snerl = pytest.importorskip("snerl._snerl")
if not hasattr(_snerl, "Dataset"):
    pytest.skip("snerl._snerl has no Dataset: rebuild with bash scripting/setup.sh",
                allow_module_level=True)

from snerl.store import Dataset as PyDataset  # noqa: E402
from snerl.store import DatasetWriter, validate  # noqa: E402

EPISODES, STEPS, SIZE = 2, 3, 32
TASK = "window-open"


@pytest.fixture(scope="module")
def collected(tmp_path_factory) -> Path:
    """A tiny real dataset: 2 episodes x 3 steps, 32x32, random policy."""
    from snerl.collect import collect

    root = tmp_path_factory.mktemp("rust_reader") / "ds"
    collect(TASK, root, episodes=EPISODES, steps=STEPS, policy="random", seed=3,
            image_size=SIZE, progress=False)
    return root


@pytest.fixture(scope="module")
def ds(collected):
    return _snerl.Dataset(str(collected))


def _python_scenes(root: Path):
    """(global scene, episode tensors, index within the shard) for every scene, Python side."""
    py = PyDataset(root)
    g = 0
    for i in range(len(py)):
        t = py.episode(i)
        for local in range(t["rgb"].shape[0]):
            yield g, t, local, py.shards[i]["file"]
            g += 1


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# ------------------------------------------------------------------------------ round trip

def test_properties_match_meta(ds, collected):
    meta = json.loads((collected / "meta.json").read_text())
    assert ds.meta == meta
    assert ds.num_scenes == EPISODES * STEPS == PyDataset(collected).num_scenes
    assert ds.num_shards == EPISODES
    assert ds.num_views == meta["num_views"]
    assert ds.image_size == (SIZE, SIZE) == tuple(meta["image_size"])
    assert ds.classes == meta["classes"]
    assert ds.has_semantic is True and ds.has_features is False
    assert ds.near == pytest.approx(meta["near"]) and ds.far == pytest.approx(meta["far"])
    assert (ds.state_dim, ds.action_dim) == (meta["state_dim"], meta["action_dim"])
    assert Path(ds.path) == collected


def test_every_tensor_of_every_scene_and_view_matches_the_python_reader(ds, collected):
    seen = 0
    for g, t, local, file in _python_scenes(collected):
        assert ds.location(g) == (g // STEPS, local)
        assert Path(ds.shard_path(g)) == collected / file
        for v in range(ds.num_views):
            rgb = ds.rgb(g, v)
            assert rgb.dtype == np.uint8 and rgb.shape == (SIZE, SIZE, 3)
            np.testing.assert_array_equal(rgb, t["rgb"][local, v])
            sem = ds.semantic(g, v)
            assert sem.dtype == np.uint8 and sem.shape == (SIZE, SIZE)
            np.testing.assert_array_equal(sem, t["semantic"][local, v])
            c2w, k = ds.cam_to_world(g, v), ds.intrinsics(g, v)
            assert (c2w.dtype, c2w.shape, k.dtype, k.shape) == (np.float32, (4, 4), np.float32, (3, 3))
            np.testing.assert_array_equal(c2w, t["cam_to_world"][local, v])
            np.testing.assert_array_equal(k, t["intrinsics"][local, v])
            assert ds.features(g, v) is None
            seen += 1
        np.testing.assert_array_equal(ds.state(g), t["state"][local])
        np.testing.assert_array_equal(ds.action(g), t["action"][local])
        assert ds.reward(g) == t["reward"][local]  # f32 both sides: exact
        assert ds.success(g) == bool(t["success"][local])
        assert (ds.episode(g), ds.step(g)) == (t["episode"][local], t["step"][local])
        imgs = ds.images(g, [0, ds.num_views - 1])
        np.testing.assert_array_equal(imgs, t["rgb"][local, [0, ds.num_views - 1]] / np.float32(255))
    assert seen == EPISODES * STEPS * ds.num_views


def test_views_are_zero_copy_read_only_and_keep_the_dataset_alive(collected):
    d = _snerl.Dataset(str(collected))
    rgb, state = d.rgb(1, 0), d.state(1)
    assert isinstance(rgb.base, _snerl.Dataset) and isinstance(state.base, _snerl.Dataset)
    assert not rgb.flags.writeable and not state.flags.writeable
    with pytest.raises(ValueError):
        rgb[0, 0, 0] = 1
    with pytest.raises(ValueError):
        rgb.setflags(write=True)
    want = rgb.copy()
    del d
    gc.collect()
    np.testing.assert_array_equal(rgb, want)  # the mapping is still there
    # Computed arrays are fresh and writeable.
    c2w = _snerl.Dataset(str(collected)).cam_to_world(0, 0)
    assert c2w.flags.writeable and c2w.flags.c_contiguous


def test_rust_finds_no_problem(ds, collected):
    assert ds.validate() == []
    ds.check()
    assert validate(collected) == []


# ------------------------------------------------------------------------------ errors

def test_index_and_open_errors(ds, tmp_path):
    for call in (lambda: ds.rgb(ds.num_scenes, 0), lambda: ds.rgb(-1, 0),
                 lambda: ds.semantic(0, ds.num_views), lambda: ds.state(99),
                 lambda: ds.cam_to_world(0, 7), lambda: ds.ray(0, 0, SIZE, 0),
                 lambda: ds.images(0, [0, 9])):
        with pytest.raises(IndexError, match="out of range"):
            call()
    assert issubclass(_snerl.DatasetError, ValueError)
    with pytest.raises(_snerl.DatasetError, match="nowhere: dataset directory: does not exist"):
        _snerl.Dataset(str(tmp_path / "nowhere"))
    (tmp_path / "meta.json").write_text("{not json")
    with pytest.raises(_snerl.DatasetError, match="meta.json"):
        _snerl.Dataset(str(tmp_path))


def test_missing_shard_names_the_file(collected, tmp_path):
    root = _copy(collected, tmp_path / "ds")
    meta = json.loads((root / "meta.json").read_text())
    (root / meta["shards"][1]["file"]).unlink()
    with pytest.raises(_snerl.DatasetError, match=meta["shards"][1]["file"]):
        _snerl.Dataset(str(root))


def test_flipped_byte_is_a_checksum_problem_naming_the_shard(collected, tmp_path):
    root = _copy(collected, tmp_path / "ds")
    meta = json.loads((root / "meta.json").read_text())
    shard = root / meta["shards"][1]["file"]
    data = bytearray(shard.read_bytes())
    header_len = int.from_bytes(data[:8], "little")
    start = json.loads(data[8:8 + header_len])["rgb"]["data_offsets"][0]
    data[8 + header_len + start + 100] ^= 0xFF  # one pixel value: structure stays valid
    shard.write_bytes(bytes(data))
    problems = _snerl.Dataset(str(root)).validate()
    assert len(problems) == 1, problems
    (p,) = problems
    assert Path(p["path"]) == shard and p["tensor"] == "file"
    assert "sha256" in p["message"] and meta["shards"][1]["sha256"] in p["message"]
    assert (p["scene"], p["view"]) == (None, None)
    with pytest.raises(_snerl.DatasetError, match="sha256") as e:
        _snerl.Dataset(str(root)).check()
    assert str(shard) in str(e.value)
    assert any(meta["shards"][1]["file"] in str(i) for i in validate(root))
    # It opens (the checksum is read when a shard is first used), but no scene of the shard
    # can be read; the other shard's can.
    ds = _snerl.Dataset(str(root))
    first = ds.num_scenes - STEPS
    with pytest.raises(_snerl.DatasetError, match="sha256"):
        ds.rgb(first, 0)
    assert ds.rgb(0, 0).shape == (SIZE, SIZE, 3)


def test_nan_pose_written_by_the_python_writer_is_named(collected, tmp_path):
    """Rewrite the dataset with DatasetWriter (valid checksums), one pose entry NaN."""
    src = PyDataset(collected)
    meta = {k: v for k, v in src.meta.items() if k != "shards"}
    root = tmp_path / "nan"
    writer = DatasetWriter(root, meta)
    for i in range(len(src)):
        t = {k: v.copy() for k, v in src.episode(i).items()}
        if i == 1:
            t["cam_to_world"][2, 1, 0, 3] = np.nan  # shard 1, scene 2, view 1
        writer.write_episode(int(t["episode"][0]), t)
    problems = _snerl.validate_dataset(str(root))
    assert len(problems) == 1, problems
    (p,) = problems
    assert Path(p["path"]) == root / src.shards[1]["file"]
    assert p["tensor"] == "cam_to_world"
    assert (p["scene"], p["global_scene"], p["view"]) == (2, STEPS + 2, 1)
    assert "finite" in p["message"] and "nan" in p["message"].lower()
    assert "cam_to_world[scene 2 (dataset scene 5), view 1]" in p["text"]
    # Opening refuses it: the pose is checked where the data enters.
    with pytest.raises(_snerl.DatasetError, match=r"cam_to_world\[scene 2 \(dataset scene 5\), view 1\]"):
        _snerl.Dataset(str(root))


# ------------------------------------------------------------------------------ rays

def _numpy_rays(c2w: np.ndarray, k: np.ndarray, h: int, w: int):
    """docs/datasets.md: d_cam = ((u+.5-cx)/fx, -(v+.5-cy)/fy, -1), d = normalize(R d_cam)."""
    c2w, k = c2w.astype(np.float64), k.astype(np.float64)
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    d_cam = np.stack([(u + 0.5 - k[0, 2]) / k[0, 0], -(v + 0.5 - k[1, 2]) / k[1, 1],
                      -np.ones_like(u, dtype=np.float64)], axis=-1).reshape(-1, 3)
    d = d_cam @ c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(c2w[:3, 3], d.shape), d


def test_rays_match_numpy_from_the_documented_convention(ds):
    h, w = ds.image_size
    for g in (0, ds.num_scenes - 1):
        for v in range(ds.num_views):
            o, d = ds.view_rays(g, v)
            assert o.shape == d.shape == (h * w, 3) and o.dtype == d.dtype == np.float32
            want_o, want_d = _numpy_rays(ds.cam_to_world(g, v), ds.intrinsics(g, v), h, w)
            np.testing.assert_allclose(o, want_o, atol=1e-6)
            np.testing.assert_allclose(d, want_d, atol=1e-6)
            np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
            for u_, v_ in ((0, 0), (w - 1, 0), (3, h - 1)):
                ro, rd = ds.ray(g, v, u_, v_)
                np.testing.assert_array_equal(ro, o[v_ * w + u_])
                np.testing.assert_array_equal(rd, d[v_ * w + u_])


# ------------------------------------------------------------------------------ sampler

def _batches(ds, sampler, seed, n=3):
    rng = _snerl.Rng(seed)
    return [sampler.sample(ds, rng) for _ in range(n)]


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_sampler_is_deterministic_per_seed(ds):
    s = _snerl.RaySampler(128, input_views=2, target="held-out")
    a, b, c = _batches(ds, s, 7), _batches(ds, s, 7), _batches(ds, s, 8)
    assert all(_same(x, y) for x, y in zip(a, b))
    assert not all(_same(x, y) for x, y in zip(a, c))
    # fork derives a stream without advancing its parent.
    r = _snerl.Rng(7)
    f1, f2 = r.fork(1).next_u64(), r.fork(1).next_u64()
    assert f1 == f2 and r.next_u64() == _snerl.Rng(7).next_u64()


def test_batches_agree_with_the_dataset(ds):
    h, w = ds.image_size
    s = _snerl.RaySampler(200, input_views=2, target="held-out")
    for b in _batches(ds, s, 1, n=4):
        n = 200
        assert b["origins"].shape == b["directions"].shape == b["rgb"].shape == (n, 3)
        assert b["pixels"].shape == (n, 2) and b["semantic"].shape == b["pixel_index"].shape == (n,)
        assert b["input_views"].shape == (2,) and b["target_view"] not in b["input_views"]
        assert list(b["input_views"]) == sorted(b["input_views"])
        assert (b["near"], b["far"]) == (ds.near, ds.far)
        assert len(set(b["pixel_index"].tolist())) == n, "no replacement"
        sc, tv, idx = b["scene"], b["target_view"], b["pixel_index"].astype(np.int64)
        u, v = idx % w, idx // w
        np.testing.assert_array_equal(b["pixels"], np.stack([u + 0.5, v + 0.5], 1).astype(np.float32))
        np.testing.assert_array_equal(b["rgb"], ds.rgb(sc, tv)[v, u] / np.float32(255))
        np.testing.assert_array_equal(b["semantic"], ds.semantic(sc, tv)[v, u])
        o, d = ds.view_rays(sc, tv)
        np.testing.assert_array_equal(b["origins"], o[idx])
        np.testing.assert_array_equal(b["directions"], d[idx])


def test_sampler_options_and_errors(ds):
    h, w = ds.image_size
    s = _snerl.RaySampler(64, centre_crop=0.5, target="input", input_views=1, scenes=[1, 4])
    assert (s.rays, s.input_views, s.target, s.centre_crop, s.with_replacement) == \
        (64, 1, "input", 0.5, False)
    for b in _batches(ds, s, 2, n=5):
        assert b["scene"] in (1, 4) and list(b["input_views"]) == [b["target_view"]]
        px = b["pixels"]
        assert ((px >= [w // 4, h // 4]) & (px < [3 * w // 4, 3 * h // 4])).all()
    s.centre_crop = None
    assert s.centre_crop is None
    with pytest.raises(ValueError, match="target"):
        _snerl.RaySampler(8, target="sideways")
    with pytest.raises(ValueError, match="without replacement"):
        _snerl.RaySampler(h * w + 1).sample(ds, _snerl.Rng(0))
    _snerl.RaySampler(h * w + 1, with_replacement=True).check(ds)
    with pytest.raises(ValueError, match="HeldOut"):
        _snerl.RaySampler(8, target="held-out").check(ds)
    with pytest.raises(ValueError, match="scene 99"):
        _snerl.RaySampler(8, scenes=[99]).check(ds)


# ------------------------------------------------------------------------------ CLI

def test_cli_check_reports_every_problem(collected, tmp_path, capsys):
    from snerl.cli import main

    assert main(["dataset", "check", str(collected)]) == 0
    out = capsys.readouterr().out
    assert f"{collected}: ok (2 shards, 6 scenes, checksums match)" in out
    root = _copy(collected, tmp_path / "ds")
    meta = json.loads((root / "meta.json").read_text())
    meta["shards"][0]["sha256"] = "0" * 64
    (root / "meta.json").write_text(json.dumps(meta))
    assert main(["dataset", "check", str(root)]) == 1
    err = capsys.readouterr().err
    assert f"{root}/{meta['shards'][0]['file']}: file: sha256 is" in err
    assert f"{root}: 1 problem(s)" in err
