"""snerl.collect and its CLI: seeded, resumable (bitwise), policies, dataset commands."""

from pathlib import Path

import numpy as np
import pytest

from snerl.cli import main
from snerl.collect import collect
from snerl.store import Dataset, shard_name, validate

SMALL = dict(episodes=3, steps=4, image_size=32, progress=False)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


class Interrupt(Exception):
    pass


def test_resume_after_interruption_equals_uninterrupted(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    collect("window-open", full, policy="mixed", seed=3, **SMALL)

    def stop_after_first(episode, entry):
        raise Interrupt

    with pytest.raises(Interrupt):
        collect("window-open", cut, policy="mixed", seed=3, on_episode=stop_after_first,
                **SMALL)
    assert len(Dataset(cut)) == 1
    # what a crash mid-write leaves: a temporary file and a torn, unlisted shard
    (cut / (shard_name(1) + ".tmp")).write_bytes(b"torn")
    (cut / shard_name(1)).write_bytes(b"torn")
    first = (cut / shard_name(0)).read_bytes()
    collect("window-open", cut, policy="mixed", seed=3, **SMALL)
    assert (cut / shard_name(0)).read_bytes() == first, "an existing shard was rewritten"
    assert files(cut) == files(full)
    assert validate(cut) == []


def test_seed_fixes_the_dataset(tmp_path):
    a = collect("soccer", tmp_path / "a", policy="random", seed=1, episodes=1, steps=3,
                image_size=32, progress=False)
    b = collect("soccer", tmp_path / "b", policy="random", seed=2, episodes=1, steps=3,
                image_size=32, progress=False)
    ea, eb = Dataset(a["out"]).episode(0), Dataset(b["out"]).episode(0)
    assert not np.array_equal(ea["action"], eb["action"])
    assert not np.array_equal(ea["state"][0], eb["state"][0])


def test_expert_perturbed_branches_from_the_expert(tmp_path):
    out = tmp_path / "ep"
    collect("window-open", out, policy="expert-perturbed", seed=0, episodes=3, steps=6,
            image_size=32, progress=False)
    ds = Dataset(out)
    expert = ds.episode(0)
    for e in (1, 2):
        ep = ds.episode(e)
        np.testing.assert_array_equal(ep["state"][0], expert["state"][0])  # same start
        np.testing.assert_array_equal(ep["rgb"][0], expert["rgb"][0])
        same = np.all(ep["action"] == expert["action"], axis=1)
        branch = int(np.argmin(same)) if not same.all() else len(same)
        assert same[:branch].all() and not same[branch:].any()


def test_expert_solves_window_open(tmp_path):
    out = tmp_path / "expert"
    collect("window-open", out, policy="expert", seed=0, episodes=1, steps=110,
            image_size=16, progress=False)
    assert Dataset(out).episode(0)["success"].any()


def test_cli_collect_info_check_preview(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["collect", "--task", "drawer-open", "--episodes", "2", "--steps", "3",
                 "--image-size", "32", "--policy", "random", "--out", str(out),
                 "--quiet", "--cameras", "hemi-1-1,corner"]) == 0
    assert "scenes/s" in capsys.readouterr().out
    assert main(["dataset", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "drawer-open-v3" in text and "hemi-1-1, corner" in text and "drawer" in text
    assert main(["dataset", "check", str(out)]) == 0
    png = tmp_path / "sheet.png"
    assert main(["dataset", "preview", str(out), "--out", str(png), "--scenes", "2"]) == 0
    from PIL import Image
    im = Image.open(png)
    assert im.width >= 4 * 128 and im.height >= 2 * 128
    # a broken dataset fails the check with the file and tensor named
    m = (out / "meta.json").read_text().replace('"scenes": 3', '"scenes": 2', 1)
    (out / "meta.json").write_text(m)
    assert main(["dataset", "check", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{shard_name(0)}: rgb: expected shape [2, 2, 32, 32, 3]" in err
