"""Scene sources (snerl.scene_sources): the engine's Trainer pretrains on a Python object that
hands over scenes as arrays exactly as on the dataset it came from, and refuses a source whose
arrays are not what the protocol says, naming the source, the scene and the field. (The
LeRobot source is tested in test_lerobot.py.)"""

from __future__ import annotations

import json

import numpy as np
import pytest

from snerl import pretrain
from snerl.errors import InputError
from snerl.store import Dataset


class ArrayScenes:
    """The scenes of a snerl dataset, copied into numpy arrays (a stand-in for any loader)."""

    def __init__(self, root, change=None):
        ds = Dataset(root)
        eps = [ds.episode(e) for e in range(len(ds))]
        self.arrays = {k: np.concatenate([e[k] for e in eps]) for k in ("rgb", "semantic", "cam_to_world",
                                                                         "intrinsics")}
        self.meta = {k: ds.meta[k] for k in ("image_size", "num_views", "near", "far", "has_semantic", "classes",
                                             "white_background", "features")}
        self.name, self.change = f"arrays:{root}", change or (lambda scene: scene)

    def __len__(self):
        return len(self.arrays["rgb"])

    def scene(self, i):
        return self.change({k: v[i] for k, v in self.arrays.items()})

    def rgb(self, scene, view):
        return self.arrays["rgb"][scene, view]

    def semantic(self, scene, view):
        return self.arrays["semantic"][scene, view]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from snerl.collect import collect

    root = tmp_path_factory.mktemp("scenes") / "ds"
    collect("window-open", root, episodes=2, steps=3, policy="mixed", seed=0, image_size=32, progress=False)
    return root


def _run(scenes, out):
    model = pretrain.model_config(scenes, size="tiny")
    pretrain.run(scenes, out, model=model, train={"rays": 64, "seed": 0, "precrop_steps": 0}, steps=3,
                 render_every=3, checkpoint_every=3, progress_every=0)
    return [{k: v for k, v in json.loads(line).items() if k.startswith("loss/")}
            for line in (out / "log.jsonl").read_text().splitlines()]


def test_a_python_scene_source_trains_as_its_dataset(dataset, tmp_path):
    direct = _run(ArrayScenes(dataset), tmp_path / "source")
    assert direct == _run(dataset, tmp_path / "dataset")
    assert "loss/semantic" in direct[0]
    assert json.loads((tmp_path / "source" / "summary.json").read_text())["dataset"] == f"arrays:{dataset}"


@pytest.mark.parametrize("change, message", [
    (lambda s: {**s, "rgb": s["rgb"].astype(np.float32)}, "rgb: expected a u8 array of shape [3, 32, 32, 3]"),
    (lambda s: {**s, "cam_to_world": s["cam_to_world"][:2]},
     r"cam_to_world: expected a float32 array of shape [3, 4, 4], got shape [2, 4, 4]"),
    (lambda s: {k: v for k, v in s.items() if k != "intrinsics"}, "intrinsics: expected a float32 array"),
    (lambda s: {k: v for k, v in s.items() if k != "semantic"}, "semantic: expected a u8 array"),
])
def test_a_source_with_wrong_arrays_is_refused_naming_scene_and_field(dataset, tmp_path, change, message):
    with pytest.raises(InputError) as e:
        _run(ArrayScenes(dataset, change), tmp_path / "bad")
    assert f"arrays:{dataset}" in str(e.value) and "scene " in str(e.value) and message in str(e.value)


def test_a_source_with_teacher_features_is_refused(dataset, tmp_path):
    scenes = ArrayScenes(dataset)
    scenes.meta["features"] = {"dim": 8}
    with pytest.raises(InputError, match="meta: features: teacher features are read from snerl datasets only"):
        pretrain.make_trainer(scenes, pretrain.model_config(scenes, size="tiny", features=False), {})
