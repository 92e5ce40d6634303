"""``snerl teacher run DIR``: compute teacher (DINO) features for every view of a dataset and
store them in its shards (docs/teacher.md)."""

from __future__ import annotations

import json

from snerl.errors import InputError

NAME = "teacher"
HELP = "teacher features: `snerl teacher run DIR` stores DINO features in a dataset"


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="teacher_command", required=True, metavar="ACTION")
    r = sub.add_parser("run", help="compute features once per view and store them (resumable)")
    r.add_argument("dir", help="dataset directory")
    r.add_argument("--config", metavar="FILE",
                   help="JSON with any of arch, weights, stride, facet, layer, mean, std, pca (flags override)")
    r.add_argument("--arch", help="dino_vits8 (default), dino_vits16, or tiny (the test network)")
    r.add_argument("--weights", metavar="PATH",
                   help="timm safetensors weights (default: $SNERL_DINO_WEIGHTS, then the Hugging Face cache)")
    r.add_argument("--stride", type=int, help="patch stride (default 4)")
    r.add_argument("--facet", choices=["key", "query", "value", "token"], help="default key")
    r.add_argument("--layer", type=int, help="block to read (default: the last)")
    r.add_argument("--pca", type=int, metavar="K", help="reduce to K channels (basis stored in meta.json)")
    r.add_argument("--normalisation", choices=["ref", "imagenet"],
                   help="input normalisation: ref (default, the reference code's (x - 0.45) / 0.225) or "
                        "imagenet (the DINO extractor's own); any other: mean/std in --config")
    r.add_argument("--batch", type=int, default=8, help="images per forward pass")
    r.add_argument("--force", action="store_true", help="replace features already present")
    r.add_argument("--no-progress", action="store_true")


def _settings(args) -> dict:
    s = {"arch": "dino_vits8", "weights": None, "stride": 4, "facet": "key", "layer": None, "pca": None,
         "mean": None, "std": None}
    if args.config:
        with open(args.config) as f:
            cfg = json.load(f)
        unknown = set(cfg) - set(s)
        if unknown:
            raise InputError(f"{args.config}: unknown keys {sorted(unknown)}; expected some of {sorted(s)}")
        s.update(cfg)
    for key in s:
        if getattr(args, key, None) is not None:
            s[key] = getattr(args, key)
    if getattr(args, "normalisation", None):
        from snerl import _snerl

        mean, std = _snerl.teacher_normalisations()[args.normalisation]
        s["mean"], s["std"] = list(mean), list(std)
    for key in ("mean", "std"):
        v = s[key]
        if v is not None and (not isinstance(v, list) or len(v) != 3 or not all(isinstance(x, (int, float)) for x in v)):
            raise InputError(f"{args.config}: {key}: expected three numbers, got {v!r}")
    return s


def run(args) -> int:
    from snerl.teacher import make_teacher, run as run_teacher

    s = _settings(args)
    teacher = make_teacher(s["arch"], s["weights"], s["stride"], s["facet"], s["layer"],
                           mean=s["mean"], std=s["std"])
    out = run_teacher(args.dir, teacher, pca=s["pca"], batch=args.batch, force=args.force,
                      progress=not args.no_progress)
    f = out["features"]
    rate = out["computed"] / out["seconds"] if out["seconds"] > 0 else float("nan")
    print(f"{args.dir}: features {f['teacher']} grid {f['grid'][0]}x{f['grid'][1]} x {f['dim']} "
          f"({'PCA' if f['pca'] else 'full'}), {out['images']} images ({out['computed']} computed "
          f"now, {rate:.2f} images/s)")
    return 0
