"""``snerl probe CKPT --dataset DIR``: linear probes of what a representation knows."""

from __future__ import annotations

from snerl.errors import InputError

NAME = "probe"
HELP = ("ridge probes of a pretrained (or random) encoder's z and pooled conv features for the "
        "Meta-World state (hand, gripper, objects): held-out R^2, spread, scatter plots")


def add_arguments(parser) -> None:
    parser.add_argument("checkpoint", help="pretraining checkpoint.safetensors (SNeRL or NeRF-RL), "
                                           "or 'random' (a freshly initialised encoder, --seed)")
    parser.add_argument("--dataset", required=True, help="dataset directory (snerl collect) with 'state'")
    parser.add_argument("--heldout-episodes", type=int, default=None,
                        help="whole episodes held out (default: ~20%%, at least 1; includes an "
                             "expert episode when the dataset has some)")
    parser.add_argument("--out", help="output directory (default: next to the checkpoint, probe/; "
                                      "for random, probe-random/ next to the dataset)")
    parser.add_argument("--sizes", default="50,200,all",
                        help="probe training sizes in scenes, comma-separated ('all': every "
                             "training scene)")
    parser.add_argument("--ridge", default=None,
                        help="lambda grid, comma-separated (default 1e-3,1e-2,...,1e5; chosen per "
                             "target by K-fold CV over training episodes)")
    parser.add_argument("--folds", type=int, default=5, help="CV folds (over training episodes)")
    parser.add_argument("--grid", type=int, default=4, help="conv features pooled to GRID x GRID per map")
    parser.add_argument("--batch", type=int, default=32, help="scenes encoded at a time")
    parser.add_argument("--seed", type=int, default=0, help="split, subsets and the random encoder")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _parse_sizes(text: str) -> list:
    sizes = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        if part == "all":
            sizes.append("all")
            continue
        try:
            n = int(part)
        except ValueError:
            n = 0
        if n < 1:
            raise InputError(f"--sizes: expected positive integers or 'all', got {part!r}")
        sizes.append(n)
    if not sizes:
        raise InputError(f"--sizes: expected positive integers or 'all', got {text!r}")
    return sizes


def _parse_ridge(text: str | None) -> list[float]:
    from snerl.probe import DEFAULT_RIDGE

    if text is None:
        return list(DEFAULT_RIDGE)
    try:
        grid = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        grid = []
    if not grid or any(not lam > 0 for lam in grid):
        raise InputError(f"--ridge: expected positive numbers, comma-separated, got {text!r}")
    return grid


def _default_out(args):
    from pathlib import Path

    if args.checkpoint == "random":
        return Path(args.dataset).resolve().parent / "probe-random"
    return Path(args.checkpoint).resolve().parent / "probe"


def run(args) -> int:
    from snerl import probe

    sizes, ridge = _parse_sizes(args.sizes), _parse_ridge(args.ridge)
    if args.folds < 2:
        raise InputError(f"--folds: expected at least 2, got {args.folds}")
    ds = probe.open_dataset(args.dataset)
    encoder = probe.load_encoder(args.checkpoint, ds, seed=args.seed)
    probe.check_encoder(encoder, ds)
    report = probe.probe(encoder, ds, heldout_episodes=args.heldout_episodes, sizes=sizes,
                         ridge=ridge, seed=args.seed, grid=args.grid, batch=args.batch,
                         folds=args.folds, progress=not args.quiet,
                         checkpoint="random" if args.checkpoint == "random" else str(args.checkpoint))
    out = args.out or _default_out(args)
    json_path, png_path = probe.write_outputs(report, out)
    print(probe.format_table(report))
    print(f"wrote {json_path} and {png_path}")
    return 0
