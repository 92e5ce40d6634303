"""Quick start: collect a small multi-view window-open dataset and look at it.

Writes runs/quickstart/: the dataset (dataset/), its contact sheet (preview.png: the three
reference views of a few scenes, with their semantic masks) and report.json. Every figure
in the report is measured in this run. Takes about a minute on 2 CPU cores.

    .venv/bin/python recipes/quickstart.py [--out runs/quickstart] [--episodes 2] [--steps 30]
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/quickstart", help="output directory")
    p.add_argument("--task", default="window-open")
    p.add_argument("--episodes", type=int, default=2, help="episodes (even: expert, odd: random)")
    p.add_argument("--steps", type=int, default=30, help="scenes per episode")
    p.add_argument("--seed", type=int, default=0)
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
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(f"dataset: {out / 'dataset'} ({report['scenes']} scenes x {report['views']} views)")
    print(f"preview: {sheet}")
    print(f"report:  {out / 'report.json'}")


if __name__ == "__main__":
    main()
