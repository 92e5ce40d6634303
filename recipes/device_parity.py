"""The quickstart's pretraining on the CPU and on the wgpu backend, side by side: one
dataset, one seed, so the wgpu run must follow the CPU's loss curve. Writes OUT/dataset/,
OUT/cpu/ and OUT/wgpu/ (the pretraining runs), OUT/parity.json (per loss, the largest
relative difference over the steps; the adapter; the times) and OUT/parity.png (both
curves).

    .venv/bin/python recipes/device_parity.py [--out runs/device-parity] [--steps 200]
        [--episodes 2] [--scenes 30] [--rays 512] [--image-size 128]

The first step's losses (before any update) agree to about 1e-4; later steps drift apart to
about 1e-3, as PyTorch's CPU and CUDA runs do: Adam's first updates are nearly the sign of
each gradient, so gradient elements near zero, whose last bits differ between the devices,
move their weights by up to twice the learning rate either way.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/device-parity")
    p.add_argument("--steps", type=int, default=200, help="pretraining steps of each run")
    p.add_argument("--episodes", type=int, default=2, help="the quickstart's dataset: episodes")
    p.add_argument("--scenes", type=int, default=30, help="the quickstart's dataset: scenes per episode")
    p.add_argument("--rays", type=int, default=512, help="rays per step (the quickstart's: 512)")
    p.add_argument("--image-size", type=int, default=128, help="the dataset's image size (the quickstart's: 128)")
    main_with(p.parse_args())


def _quickstart():
    import importlib.util

    spec = importlib.util.spec_from_file_location("quickstart", Path(__file__).with_name("quickstart.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main_with(args) -> dict:
    """Runs both pretrainings and compares them (``args`` as the command line's)."""
    from snerl import _snerl, pretrain
    from snerl.collect import collect
    from snerl.figures import save_figure

    out = Path(args.out)
    collect("window-open", out / "dataset", episodes=args.episodes, steps=args.scenes, policy="mixed", seed=0,
            image_size=args.image_size, progress=False)
    model, train = _quickstart().pretrain_config(out / "dataset", rays=args.rays)
    seconds, runs = {}, {}
    for device in ("cpu", "wgpu"):
        t0 = time.perf_counter()
        runs[device] = pretrain.run(out / "dataset", out / device, model=model, train=train, steps=args.steps,
                                    render_every=args.steps, checkpoint_every=args.steps, progress_every=0,
                                    device=device)
        seconds[device] = round(time.perf_counter() - t0, 1)
    logs = {d: pretrain.read_log(out / d / "log.jsonl") for d in runs}
    keys = sorted(k for k in logs["cpu"][0] if k.startswith("loss/"))
    worst, first = {}, {}
    for k in keys:
        a = np.array([r[k] for r in logs["cpu"]])
        b = np.array([r[k] for r in logs["wgpu"]])
        rel = np.abs(b - a) / np.maximum(np.abs(a), 1e-3)
        worst[k], first[k] = float(np.max(rel)), float(rel[0])
    parity = {"steps": args.steps, "rays": args.rays, "image_size": args.image_size,
              "adapter": _snerl.device_info("wgpu")["adapter"],
              "first_step_relative_difference": first, "largest_relative_difference": worst, "seconds": seconds,
              "view_psnr_db": {d: round(runs[d]["renders"][-1]["view_psnr"], 3) for d in runs}}
    (out / "parity.json").write_text(json.dumps(parity, indent=2))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2), squeeze=False)
    for ax, k in zip(axes[0], keys):
        for d, style in (("cpu", "-"), ("wgpu", "--")):
            ax.plot([r["step"] for r in logs[d]], [r[k] for r in logs[d]], style, label=d)
        ax.set(title=f"{k[5:]} (largest rel. diff {worst[k]:.1e})", xlabel="step")
        ax.legend()
    fig.suptitle(f"quickstart pretraining, cpu vs wgpu ({parity['adapter']})", fontsize=9)
    save_figure(fig, out / "parity.png")
    print(json.dumps(parity, indent=2))
    return parity


if __name__ == "__main__":
    main()
