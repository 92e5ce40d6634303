"""``snerl bench lerobot``: pretraining on a LeRobot dataset directly (``lerobot:ROOT``,
frames through LeRobot's loader) against converting it first (``snerl import-lerobot``, then
memory-mapped shards), measured in the same run: the conversion's time, scene reads per
second, and pretraining steps per second on each, with the ratios and the number of steps
after which converting has paid for itself.

Without ``--root`` it makes its own data: a window-open collection exported as a LeRobot
dataset twice, with PNG images and with videos (LeRobot's default codec, AV1).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

NAME = "lerobot"
HELP = "pretraining on lerobot:ROOT directly vs converted first (import-lerobot): reads/s, steps/s, break-even"


def add_arguments(parser) -> None:
    parser.add_argument("--root", help="a local LeRobot dataset (default: make one from a window-open collection)")
    parser.add_argument("--cameras", help="its cameras (as for import-lerobot)")
    parser.add_argument("--calibration", help="its calibration file (as for import-lerobot)")
    parser.add_argument("--episodes", type=int, default=4, help="episodes of the made dataset")
    parser.add_argument("--steps", type=int, default=25, help="steps per episode of the made dataset")
    parser.add_argument("--image-size", type=int, default=128, help="image size of the made dataset")
    parser.add_argument("--reads", type=int, default=60, help="timed scene reads (random scenes)")
    parser.add_argument("--train-steps", type=int, default=10, help="timed pretraining steps on each")
    parser.add_argument("--size", choices=["paper", "small", "tiny"], default="paper", help="model size")
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--json", help="also write the figures to this JSON file")


def _made_datasets(tmp: Path, args) -> dict[str, Path]:
    from snerl.collect import collect
    from snerl.lerobot_io import export_lerobot

    src = tmp / "collected"
    collect("window-open", src, episodes=args.episodes, steps=args.steps, image_size=args.image_size,
            policy="mixed", seed=0, progress=False)
    roots = {"png": tmp / "lerobot-png", "video": tmp / "lerobot-video"}
    export_lerobot(src, roots["png"])
    export_lerobot(src, roots["video"], use_videos=True)
    return roots


def _reads_per_s(read, n_scenes: int, n: int) -> float:
    order = np.random.default_rng(0).integers(0, n_scenes, n)
    read(int(order[0]))  # warm up (files opened, decoders made)
    t0 = time.perf_counter()
    for i in order:
        read(int(i))
    return n / (time.perf_counter() - t0)


def _steps_per_s(scenes, args) -> float:
    from snerl import pretrain

    model = pretrain.model_config(scenes, size=args.size, features=False)
    trainer, _ = pretrain.make_trainer(scenes, model, {"rays": args.rays, "seed": 0, "precrop_steps": 0})
    trainer.train(1, None, 0)  # warm up
    t0 = time.perf_counter()
    trainer.train(args.train_steps, None, 0)
    return args.train_steps / (time.perf_counter() - t0)


def run(args) -> int:
    from snerl import _snerl
    from snerl.lerobot_io import import_lerobot
    from snerl.scene_sources import LeRobotScenes

    with tempfile.TemporaryDirectory(prefix="snerl-bench-lerobot-") as tmp:
        tmp = Path(tmp)
        roots = {"given": Path(args.root)} if args.root else _made_datasets(tmp, args)
        figures = {}
        for kind, root in roots.items():
            t0 = time.perf_counter()
            converted = import_lerobot(root, tmp / f"converted-{kind}", cameras=args.cameras,
                                       calibration=args.calibration, log=lambda m: None)["out"]
            convert_s = time.perf_counter() - t0
            ds = _snerl.Dataset(converted)
            direct = LeRobotScenes(root, cameras=args.cameras, calibration=args.calibration)
            n, v = len(direct), direct.meta["num_views"]
            f = {"scenes": n, "views": v, "image_size": direct.meta["image_size"], "convert_s": convert_s,
                 "reads_per_s_converted": _reads_per_s(lambda i: [np.asarray(ds.rgb(i, j)) for j in range(v)],
                                                       n, args.reads),
                 "reads_per_s_direct": _reads_per_s(direct.scene, n, args.reads),
                 "steps_per_s_converted": _steps_per_s(str(converted), args),
                 "steps_per_s_direct": _steps_per_s(direct, args)}
            per_step = 1 / f["steps_per_s_direct"] - 1 / f["steps_per_s_converted"]
            f["break_even_steps"] = convert_s / per_step if per_step > 0 else None
            figures[kind] = f
            _print(kind, root, f, args)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0


def _print(kind: str, root: Path, f: dict, args) -> None:
    h, w = f["image_size"]
    print(f"{root.name} ({kind}): {f['scenes']} scenes x {f['views']} views at {h}x{w}")
    print(f"  convert (import-lerobot)   {f['convert_s']:8.2f} s   ({f['convert_s'] / f['scenes'] * 1e3:.1f} ms a scene)")
    print(f"  scene reads/s   converted {f['reads_per_s_converted']:9.1f}   direct {f['reads_per_s_direct']:8.1f}"
          f"   converted/direct {f['reads_per_s_converted'] / f['reads_per_s_direct']:6.1f}x")
    print(f"  pretraining steps/s ({args.size}, {args.rays} rays)   converted {f['steps_per_s_converted']:6.2f}"
          f"   direct {f['steps_per_s_direct']:6.2f}   converted/direct "
          f"{f['steps_per_s_converted'] / f['steps_per_s_direct']:5.2f}x")
    be = f["break_even_steps"]
    print("  converting pays off after " + (f"{be:,.0f} steps" if be is not None else "no step (direct is as fast)"))
