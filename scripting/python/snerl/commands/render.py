"""``snerl render CKPT --scene i --view j``: render a view from a pretraining checkpoint."""

from __future__ import annotations

NAME = "render"
HELP = "render a dataset view from a pretraining checkpoint next to its ground truth (PNG)"


def add_arguments(parser) -> None:
    parser.add_argument("checkpoint", help="checkpoint.safetensors of a pretraining run")
    parser.add_argument("--dataset", help="dataset directory (default: the one the run trained on)")
    parser.add_argument("--scene", type=int, default=0)
    parser.add_argument("--view", type=int, default=0)
    parser.add_argument("--out", help="PNG path (default: next to the checkpoint)")
    parser.add_argument("--chunk", type=int, default=4096, help="rays per rendering chunk")
    parser.add_argument("--device", choices=["cpu", "wgpu"], default="cpu", help="where to render (docs/backends.md)")


def run(args) -> int:
    from pathlib import Path

    from snerl import _snerl, pretrain

    meta = _snerl.checkpoint_metadata(args.checkpoint)
    dataset = args.dataset or meta.get("dataset")
    # The checkpoint's plugin heads come from the same plugins the trainer used.
    maps = _snerl.render_checkpoint(args.checkpoint, dataset, args.scene, args.view, args.chunk, device=args.device)
    out = Path(args.out or Path(args.checkpoint).with_name(f"render_s{args.scene}_v{args.view}_step{meta.get('step', 0)}.png"))
    pretrain.save_png(pretrain.render_panel(maps, dataset, args.scene, args.view), out)
    print(f"{out}  (step {meta.get('step')}; panels: GT RGB | RGB | "
          + " | ".join(k for k in ("semantic", "feature") if k in maps) + (" | " if len(maps) > 3 else "") + "depth)")
    return 0
