"""The Rust engine as seen from Python: the extension imports and trains."""

from snerl import _snerl


def test_extension_reports_its_version_and_threads():
    assert _snerl.core_version() == "0.1.0"
    assert _snerl.num_threads() >= 1


def test_trunk_step_reduces_its_loss():
    # A small trunk fitting a fixed random target: Adam steps must lower the MSE.
    bench = _snerl.TrunkStep(512, pe_dim=9, latent_dim=4, width=32, depth=4, skips=[2], output_dim=4, seed=3)
    losses = [bench.step() for _ in range(40)]
    assert losses[-1] < 0.8 * losses[0], losses
    assert bench.dense_flops > 0


def test_trunk_step_is_reproducible_for_a_seed():
    def run(seed):
        b = _snerl.TrunkStep(256, pe_dim=9, latent_dim=4, width=16, depth=3, skips=[1], output_dim=2, seed=seed)
        return [b.step() for _ in range(3)]

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_pretrain_bench_counts_the_trunks_matmuls():
    from snerl.benchmarks.pretrain import matmul_flops

    # The trunk part of the count equals the engine's dense count for the same trunk less
    # the latent's share (once per scene) and layer 0's input gradient.
    trunk = _snerl.TrunkStep(1024, pe_dim=63, latent_dim=63, width=256, depth=8, skips=[4], output_dim=4)
    with_heads = matmul_flops(16, 64, features=False)
    more = matmul_flops(16, 64, features=True)
    # The feature head: affine, both its layers per ray.
    assert more - with_heads == 6 * (256 * 256 + 256 * 384) * 16
    assert 0 < with_heads < 2 * trunk.dense_flops
    assert _snerl.GemmProbe(64, 64, 64).flops_per_s(1) > 1e6


def test_devices_by_name():
    import pytest

    assert _snerl.device_info("cpu") == {"device": "cpu", "adapter": "host CPU", "software": "false"}
    gpu = _snerl.device_info("wgpu")
    assert gpu["device"] == "wgpu" and gpu["adapter"]
    with pytest.raises(_snerl.InputError, match="expected one of cpu, wgpu"):
        _snerl.device_info("cuda")


def test_pretrain_bench_runs_on_wgpu_and_says_what_it_measures(capsys):
    """`snerl bench pretrain --device wgpu` times the paper-size step there; on lavapipe it
    says the figures measure correctness, not speed."""
    import argparse

    from snerl.benchmarks import pretrain as bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--device", "wgpu", "--no-torch", "--no-features", "--rays", "64", "--samples", "8",
                              "--repeats", "1", "--rounds", "1"])
    assert bench.run(args) == 0
    out = capsys.readouterr().out
    assert "ours on wgpu (" in out and "ms/step" in out and "GEMM rate on wgpu" in out
    # The semantic head is a plugin: its operands, results and gradients cross each step.
    import re

    copied = re.search(r"plugin ops copied ([0-9.]+) MB a step between the host and wgpu", out)
    assert copied and float(copied.group(1)) > 0, out
    if _snerl.device_info("wgpu")["software"] == "true":
        assert "measure correctness, not speed" in out
