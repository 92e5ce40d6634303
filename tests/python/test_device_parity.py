"""recipes/device_parity.py at toy sizes: the quickstart's pretraining on the CPU and on wgpu
(lavapipe here) with one seed give the same losses, and the recipe says so in its report."""

import argparse
import json


def test_the_wgpu_run_follows_the_cpu_run(recipe, tmp_path):
    parity = recipe("device_parity").main_with(
        argparse.Namespace(out=str(tmp_path), steps=4, episodes=1, scenes=3, rays=64, image_size=32))
    assert set(parity["largest_relative_difference"]) >= {"loss/rgb", "loss/semantic", "loss/total"}
    # One step (a forward and backward before any update) within 1e-4; the curve within 1e-2
    # (Adam's sign-like first steps amplify the devices' last-bit differences: the recipe's doc).
    assert max(parity["first_step_relative_difference"].values()) < 1e-4
    assert max(parity["largest_relative_difference"].values()) < 1e-2
    assert json.loads((tmp_path / "parity.json").read_text()) == parity
    assert (tmp_path / "parity.png").stat().st_size > 0
