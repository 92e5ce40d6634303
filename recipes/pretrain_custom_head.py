"""Pretrain SNeRL with a field head declared in Python (no Rust): the worked example of
docs/plugins.md ("Declarative heads").

The head here is a *diffuse colour* head: view-independent RGB from the trunk feature
(256 -> 64 -> 3, sigmoid), composited with the shared weights like every head and trained
with MSE against the ray colours at weight 0.1. Beside SNeRL's view-dependent RGB head it
asks the trunk feature to carry the colour without the view direction. Any per-ray target in
the dataset works the same way (``target_key``): ``rgb``, ``semantic`` (class ids, with
``loss="cross-entropy"``), ``features``.

    .venv/bin/python recipes/pretrain_custom_head.py DATASET --out runs/custom-head
        [--steps 2000] [--size small] [--weight 0.1]

Writes what ``snerl pretrain`` writes (checkpoint, log.jsonl with ``loss/diffuse``, renders
with a diffuse panel, losses.png) and prints where the head came from.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

from snerl import plugins, pretrain  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", help="dataset directory (snerl collect)")
    p.add_argument("--out", default="runs/custom-head")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--size", choices=["paper", "small", "tiny"], default="small")
    p.add_argument("--weight", type=float, default=0.1, help="weight of the diffuse head's loss")
    p.add_argument("--rays", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    # 1. Declare the head: name, layer sizes, activation, output, loss, weight, target key.
    plugins.register_head("diffuse", output_dim=3, hidden=[64], activation="relu",
                          output_activation="sigmoid", loss="mse", weight=args.weight,
                          target_key="rgb", view_dependent=False, detach_weights=True,
                          replace=True)
    # 2. Add it to the model config by name; the trainer finds it in the registry.
    model = pretrain.model_config(args.dataset, size=args.size)
    model["heads"].append({"name": "diffuse"})
    # 3. Train as any recipe does.
    summary = pretrain.run(args.dataset, args.out, model=model,
                           train={"rays": args.rays, "seed": args.seed},
                           steps=args.steps, render_every=max(1, args.steps // 4),
                           checkpoint_every=max(1, args.steps // 4))
    print(f"heads: {summary['heads']}; final losses: {summary['final_losses_mean_last_10pct']}")
    print(f"wrote {args.out}/log.jsonl, {summary['loss_plot']}, {summary['renders'][-1]['path']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
