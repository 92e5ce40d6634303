"""snerl.store: write -> read round trip, atomicity, and every validation error."""

import json

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from snerl.store import Dataset, DatasetError, DatasetWriter, shard_name, validate
from snerl.store.io import sha256_file

V, H, W, S, A, N = 2, 8, 10, 39, 4, 5
CLASSES = ["background", "table", "arm", "gripper", "window"]


def meta(**over):
    m = {"task": "window-open", "env_id": "window-open-v3", "versions": {"snerl": "0.1.0"},
         "image_size": [H, W], "num_views": V,
         "cameras": {"layout": "hemisphere", "names": ["hemi-1-1", "hemi-7-4"], "spec": {}},
         "has_semantic": True, "classes": CLASSES, "near": 0.05, "far": 1.2,
         "scene_bounds": [[-0.6, 0.1, -0.1], [0.6, 1.1, 0.7]], "white_background": True,
         "policy": "random", "seed": 0, "episodes": 2, "steps_per_episode": N,
         "action_repeat": 1, "state_dim": S, "action_dim": A, "features": None}
    m.update(over)
    return m


def episode(e, rng=None):
    rng = rng or np.random.default_rng(e)
    pose = np.tile(np.eye(4, dtype=np.float32), (N, V, 1, 1))
    pose[..., :3, 3] = rng.normal(size=(N, V, 3))
    k = np.tile(np.array([[5, 0, 5], [0, 5, 4], [0, 0, 1]], np.float32), (N, V, 1, 1))
    return {"rgb": rng.integers(0, 256, (N, V, H, W, 3), dtype=np.uint8),
            "semantic": rng.integers(0, len(CLASSES), (N, V, H, W), dtype=np.uint8),
            "cam_to_world": pose, "intrinsics": k,
            "state": rng.normal(size=(N, S)).astype(np.float32),
            "action": rng.uniform(-1, 1, (N, A)).astype(np.float32),
            "reward": rng.normal(size=N).astype(np.float32),
            "success": np.zeros(N, np.uint8), "episode": np.full(N, e, np.int32),
            "step": np.arange(N, dtype=np.int32)}


@pytest.fixture
def dataset(tmp_path):
    w = DatasetWriter(tmp_path / "ds", meta())
    for e in range(2):
        w.write_episode(e, episode(e))
    return tmp_path / "ds"


def test_round_trip(dataset):
    ds = Dataset(dataset)
    assert len(ds) == 2 and ds.num_scenes == 2 * N and ds.classes == CLASSES
    for e in range(2):
        got, want = ds.episode(e, verify=True), episode(e)
        assert set(got) == set(want)
        for k in want:
            assert got[k].dtype == want[k].dtype
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    m = json.loads((dataset / "meta.json").read_text())
    assert m["format"] == "snerl-dataset" and m["format_version"] == 1
    assert [s["file"] for s in m["shards"]] == [shard_name(0), shard_name(1)]
    assert m["shards"][1]["sha256"] == sha256_file(dataset / shard_name(1))
    assert not list(dataset.rglob("*.tmp")), "temporary files left behind"
    assert validate(dataset) == []


def test_shards_are_never_rewritten(dataset):
    w = DatasetWriter(dataset, meta())
    assert w.done() == {0, 1}
    with pytest.raises(DatasetError, match="already written"):
        w.write_episode(0, episode(5))
    with pytest.raises(DatasetError, match="'seed'"):
        DatasetWriter(dataset, meta(seed=1))


def test_unlisted_partial_shard_is_ignored_and_overwritten(tmp_path):
    root = tmp_path / "ds"
    w = DatasetWriter(root, meta())
    w.write_episode(0, episode(0))
    (root / shard_name(1)).write_bytes(b"half a shard")  # an interrupted write
    assert validate(root) == [] and len(Dataset(root)) == 1
    DatasetWriter(root, meta()).write_episode(1, episode(1))
    assert validate(root) == [] and len(Dataset(root)) == 2


def test_writer_rejects_wrong_tensors(tmp_path):
    w = DatasetWriter(tmp_path / "ds", meta())
    bad = episode(0)
    bad["rgb"] = bad["rgb"].astype(np.float32)
    with pytest.raises(DatasetError, match="'rgb': expected dtype uint8"):
        w.write_episode(0, bad)
    bad = episode(0)
    del bad["semantic"]
    with pytest.raises(DatasetError, match="'semantic' missing"):
        w.write_episode(0, bad)


def rewrite(root, e, fn):
    """Apply fn to episode e's tensors, save, and fix the checksum (one error at a time)."""
    path = root / shard_name(e)
    t = load_file(path)
    fn(t)
    save_file(t, path)
    m = json.loads((root / "meta.json").read_text())
    m["shards"][e]["sha256"] = sha256_file(path)
    (root / "meta.json").write_text(json.dumps(m))


def set_at(name, index, value):
    def fn(t):
        t[name][index] = value
    return fn


def set_tensor(name, value):
    def fn(t):
        t[name] = value(t[name])
    return fn


def drop(name):
    def fn(t):
        del t[name]
    return fn


BROKEN = [  # (breakage, tensor/field named, index named or None, words in the message)
    (set_at("cam_to_world", (3, 1, 0, 3), np.nan), "cam_to_world", [3, 1], "expected finite values, found NaN at [0][3]"),
    (set_at("cam_to_world", (2, 0, 0, 1), 0.5), "cam_to_world", [2, 0], "orthonormal"),
    (set_at("cam_to_world", (1, 1, 3, 0), 0.2), "cam_to_world", [1, 1], "last row"),
    (set_at("semantic", (4, 1, 2, 3), 9), "semantic", [4, 1], "class id 9 at pixel (u=3, v=2) is not < "),
    (set_at("intrinsics", (0, 1, 0, 1), 2.0), "intrinsics", [0, 1], "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"),
    (set_at("state", (2, 5), np.inf), "state", [2], "expected finite values, found inf at element 5"),
    (set_at("action", (1, 0), np.nan), "action", [1], "expected finite values, found NaN at element 0"),
    (set_at("success", 3, 2), "success", [3], "0 or 1"),
    (set_at("step", 2, 7), "step", [2], "expected 2"),
    (set_at("episode", 4, 0), "episode", [4], "expected 1"),
    (set_tensor("rgb", lambda a: a[:, :, :-1]), "rgb", None, "expected shape [5, 2, 8, 10, 3]"),
    (set_tensor("reward", lambda a: a.astype(np.float64)), "reward", None, "expected dtype"),
    (drop("semantic"), "semantic", None, "tensor is missing"),
    (set_tensor("extra", lambda a: None), "extra", None, "unexpected tensor"),
]


@pytest.mark.parametrize("breakage,field,index,words", BROKEN,
                         ids=[f"{b[1]}-{b[3]}" for b in BROKEN])
def test_each_validation_error_names_file_tensor_index(dataset, breakage, field, index, words):
    if field == "extra":
        breakage = lambda t: t.__setitem__("extra", np.zeros(3, np.float32))  # noqa: E731
    rewrite(dataset, 1, breakage)
    issues = validate(dataset)
    assert len(issues) == 1, [str(i) for i in issues]
    issue = issues[0]
    assert issue.file == shard_name(1) and issue.field == field
    assert (list(issue.index) if issue.index is not None else None) == index
    assert words in issue.message
    assert str(issue).startswith(f"{shard_name(1)}: {field}")


def test_checksum_and_missing_file_errors(dataset):
    path = dataset / shard_name(0)
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    issues = {(i.file, i.field): i.message for i in validate(dataset)}
    assert "meta.json shards[0].sha256 expects" in issues[(shard_name(0), "file")]
    (dataset / shard_name(1)).unlink()
    (issue,) = validate(dataset)
    assert issue.file == shard_name(1) and "No such file" in issue.message


@pytest.mark.parametrize("edit,field,words", [
    (lambda m: m.pop("classes"), "classes", "missing"),
    (lambda m: m.update(num_views="2"), "num_views", "expected a non-negative integer"),
    (lambda m: m.update(near=2.0), "far", "expected a finite number > near"),
    (lambda m: m["cameras"].update(names=["a"]), "cameras.names", "expected num_views = 2 names"),
    (lambda m: m.update(episodes=1), "shards", "2 shards listed"),
])
def test_meta_errors(dataset, edit, field, words):
    m = json.loads((dataset / "meta.json").read_text())
    edit(m)
    (dataset / "meta.json").write_text(json.dumps(m))
    issues = validate(dataset)
    assert any(i.file == "meta.json" and i.field == field and words in i.message
               for i in issues), [str(i) for i in issues]


def test_not_a_dataset(tmp_path):
    assert "missing" in str(validate(tmp_path)[0])
    (tmp_path / "meta.json").write_text("{nope")
    assert "not valid JSON" in str(validate(tmp_path)[0])
    (tmp_path / "meta.json").write_text(json.dumps({"format": "other"}))
    assert 'format: expected "snerl-dataset"' in str(validate(tmp_path)[0])
