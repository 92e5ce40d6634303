"""``snerl dataset info|check|preview DIR``: inspect and validate a dataset."""

from __future__ import annotations

import sys
from pathlib import Path

NAME = "dataset"
HELP = "inspect a dataset: info (summary), check (full validation), preview (contact sheet)"


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    info = sub.add_parser("info", help="print a summary")
    info.add_argument("dir")
    check = sub.add_parser("check", help="validate everything (shapes, dtypes, poses, "
                                         "class ids, checksums)")
    check.add_argument("dir")
    prev = sub.add_parser("preview", help="write a contact-sheet PNG of views and masks")
    prev.add_argument("dir")
    prev.add_argument("--out", default=None, help="PNG path (default DIR/preview.png)")
    prev.add_argument("--scenes", type=int, default=4)
    prev.add_argument("--tile", type=int, default=128, help="tile height in pixels")


def run(args) -> int:
    return {"info": _info, "check": _check, "preview": _preview}[args.action](args)


def _info(args) -> int:
    from snerl.store import Dataset

    ds = Dataset(args.dir)
    m = ds.meta
    h, w = m["image_size"]
    complete = "complete" if len(ds) == m["episodes"] else f"{len(ds)}/{m['episodes']} episodes"
    size = sum((Path(args.dir) / s["file"]).stat().st_size for s in ds.shards)
    lines = [
        f"{args.dir}: snerl dataset v{m['format_version']} ({complete})",
        f"  task        {m['task']} ({m['env_id']}), policy {m['policy']}, seed {m['seed']}",
        f"  episodes    {len(ds)} x {m['steps_per_episode']} steps = {ds.num_scenes} scenes, "
        f"action repeat {m['action_repeat']}",
        f"  views       {m['num_views']} ({m['cameras']['layout']}: "
        f"{', '.join(m['cameras']['names'])}), {h}x{w}, near {m['near']} far {m['far']}",
        f"  classes     {len(m['classes'])}: {', '.join(m['classes'])}"
        f"{'' if m['has_semantic'] else ' (no semantic masks)'}",
        f"  state/action {m['state_dim']}/{m['action_dim']}, white background "
        f"{m['white_background']}, features {m['features']['teacher'] if m['features'] else 'none'}",
        f"  versions    {', '.join(f'{k} {v}' for k, v in m['versions'].items())}",
        f"  size        {size / 2**20:.1f} MiB in {len(ds)} shards",
    ]
    print("\n".join(lines))
    return 0


def _check(args) -> int:
    from snerl.store import validate

    issues = validate(args.dir)
    for issue in issues:
        print(f"{args.dir}/{issue}", file=sys.stderr)
    if issues:
        print(f"{args.dir}: {len(issues)} problem(s)", file=sys.stderr)
        return 1
    from snerl import _snerl

    ds = _snerl.Dataset(args.dir)
    print(f"{args.dir}: ok ({ds.num_shards} shards, {ds.num_scenes} scenes, checksums match)")
    return 0


def _preview(args) -> int:
    from snerl.preview import contact_sheet

    out = args.out or str(Path(args.dir) / "preview.png")
    path = contact_sheet(args.dir, out, scenes=args.scenes, tile=args.tile)
    print(f"wrote {path}")
    return 0
