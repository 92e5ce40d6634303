"""Quick start: collect a small multi-view window-open dataset, look at it, and pretrain a
small SNeRL model on it briefly on the CPU.

Writes runs/quickstart/: the dataset (dataset/), its contact sheet (preview.png: the three
reference views of a few scenes, with their semantic masks), the pretraining run
(pretrain/: checkpoint, log.jsonl, renders/step_*.png — a view rendered next to its ground
truth, RGB and semantic — and losses.png) and report.json. Every figure in the report is
measured in this run. Takes a few minutes on 2 CPU cores.

    .venv/bin/python recipes/quickstart.py [--out runs/quickstart] [--episodes 2] [--steps 30]
        [--pretrain-steps 300] [--no-pretrain] [--device cpu|wgpu]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from snerl import _snerl  # noqa: E402  (the engine: fails early if the extension is missing)
from snerl.collect import collect  # noqa: E402
from snerl.preview import contact_sheet  # noqa: E402
from snerl.store import Dataset  # noqa: E402


def pretrain_config(dataset, seed: int = 0, rays: int = 512) -> tuple[dict, dict]:
    """The quickstart's pretraining: the small SNeRL model; (model, train) configs."""
    from snerl import pretrain

    model = pretrain.model_config(dataset, size="small")
    # The reference's 500 centre-crop steps are a 2.4M-step run's start; this 300-step run
    # crops its first 50.
    return model, {"seed": seed, "rays": rays, "lr": 1e-3, "precrop_steps": 50}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/quickstart", help="output directory")
    p.add_argument("--task", default="window-open")
    p.add_argument("--episodes", type=int, default=2, help="episodes (even: expert, odd: random)")
    p.add_argument("--steps", type=int, default=30, help="scenes per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pretrain-steps", type=int, default=300, help="pretraining steps (small model)")
    p.add_argument("--rays", type=int, default=512, help="rays per pretraining step")
    p.add_argument("--no-pretrain", action="store_true", help="collect and preview only")
    p.add_argument("--device", default="cpu", choices=["cpu", "wgpu"], help="where to pretrain (docs/backends.md)")
    args = p.parse_args()

    out = Path(args.out)
    t0 = time.perf_counter()
    summary = collect(args.task, out / "dataset", episodes=args.episodes, steps=args.steps,
                      policy="mixed", seed=args.seed)
    ds = Dataset(out / "dataset")
    sheet = contact_sheet(out / "dataset", out / "preview.png", scenes=4)
    report = {
        "task": ds.meta["task"],
        "env_id": ds.meta["env_id"],
        "scenes": sum(s["scenes"] for s in ds.meta["shards"]),
        "views": ds.meta["num_views"],
        "image_size": ds.meta["image_size"],
        "classes": ds.meta["classes"],
        "collection": {k: v for k, v in summary.items() if isinstance(v, (int, float, str))},
        "engine": {"snerl_core": _snerl.core_version(), "threads": _snerl.num_threads()},
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if not args.no_pretrain:
        from snerl import pretrain

        t1 = time.perf_counter()
        model, train = pretrain_config(out / "dataset", args.seed, args.rays)
        every = max(1, args.pretrain_steps // 3)
        run = pretrain.run(out / "dataset", out / "pretrain", model=model, train=train,
                           steps=args.pretrain_steps, render_every=every, checkpoint_every=every,
                           scene=0, view=0, progress_every=25, device=args.device)
        first, last = run["renders"][0], run["renders"][-1]
        report["pretrain"] = {
            "steps": run["steps"], "seconds": round(time.perf_counter() - t1, 1),
            "rays_per_step": run["rays_per_step"], "rays_per_s": run["rays_per_s"],
            "parameters": run["parameters"], "heads": run["heads"], "aux": run["aux"],
            "first_losses": run["first_losses"], "final_losses": run["final_losses_mean_last_10pct"],
            "view_psnr_db": {"step_0": round(first["view_psnr"], 2), f"step_{last['step']}": round(last["view_psnr"], 2)},
            "renders": [r["path"] for r in run["renders"]], "loss_plot": run["loss_plot"],
            "checkpoint": run["checkpoint"],
        }
        report["seconds"] = round(time.perf_counter() - t0, 1)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(f"dataset: {out / 'dataset'} ({report['scenes']} scenes x {report['views']} views)")
    print(f"preview: {sheet}")
    if "pretrain" in report:
        r = report["pretrain"]
        print(f"pretrain: {r['steps']} steps in {r['seconds']} s ({r['rays_per_s']:.0f} rays/s); "
              f"view PSNR {r['view_psnr_db']}; renders {out / 'pretrain' / 'renders'}; plot {r['loss_plot']}")
    print(f"report:  {out / 'report.json'}")


if __name__ == "__main__":
    main()
