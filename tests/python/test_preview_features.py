"""`snerl dataset preview` with teacher features: V more tiles per row (PCA of the features)
and a legend line; without features the sheet is unchanged. Uses the tiny ViT fixture."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

_snerl = pytest.importorskip("snerl._snerl")
if not hasattr(_snerl, "DinoTeacher"):
    pytest.skip("snerl._snerl has no DinoTeacher: rebuild with bash scripting/setup.sh",
                allow_module_level=True)

from snerl.cli import main as cli  # noqa: E402
from snerl.preview import contact_sheet, feature_pca  # noqa: E402
from snerl.store import Dataset  # noqa: E402
from snerl.teacher import make_teacher, run  # noqa: E402

WEIGHTS = Path(__file__).resolve().parents[2] / "core" / "tests" / "fixtures" / "tiny_vit.safetensors"
TILE = 64


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    from snerl.collect import collect

    base = tmp_path_factory.mktemp("preview")
    plain = base / "plain"
    collect("window-open", plain, episodes=2, steps=2, policy="random", seed=1,
            image_size=32, progress=False)
    feat = base / "feat"
    shutil.copytree(plain, feat)
    run(feat, make_teacher("tiny", WEIGHTS, stride=4), progress=False)
    return plain, feat


def test_feature_tiles_are_added(datasets, tmp_path):
    plain, feat = datasets
    a = Image.open(contact_sheet(plain, tmp_path / "plain.png", scenes=3, tile=TILE))
    b = Image.open(contact_sheet(feat, tmp_path / "feat.png", scenes=3, tile=TILE))
    views = Dataset(feat).meta["num_views"]
    assert b.width == a.width + views * (TILE + 2)
    assert b.height == a.height + 16  # the legend line naming the teacher
    px = np.asarray(b.convert("RGB"))
    # The feature tiles of the first row: after V RGB and V mask tiles.
    x0 = 2 * views * (TILE + 2)
    tiles = px[14:14 + TILE, x0:]
    assert tiles.reshape(-1, 3).std(axis=0).max() > 10
    for v in range(views):
        one = tiles[:, v * (TILE + 2):v * (TILE + 2) + TILE]
        assert len(np.unique(one.reshape(-1, 3), axis=0)) > 4


def test_without_features_the_sheet_is_unchanged(datasets, tmp_path):
    plain, _ = datasets
    png = tmp_path / "cli.png"
    assert cli(["dataset", "preview", str(plain), "--out", str(png), "--scenes", "2"]) == 0
    views = Dataset(plain).meta["num_views"]
    im = Image.open(png)
    assert im.width == 2 * views * (128 + 2) - 2 and im.height == 2 * (128 + 14) + 20


def test_feature_pca_is_shared_and_scaled():
    rng = np.random.default_rng(0)
    f = rng.normal(size=(2, 3, 5, 5, 8)).astype(np.float16)
    out = feature_pca(f)
    assert out.shape == (2, 3, 5, 5, 3) and out.dtype == np.uint8
    flat = out.reshape(-1, 3)
    assert (flat.min(axis=0) == 0).all() and (flat.max(axis=0) == 255).all()
    # Fewer than 3 channels: the missing components stay 0.
    two = feature_pca(f[..., :2])
    assert (two[..., 2] == 0).all() and two[..., 0].max() == 255
