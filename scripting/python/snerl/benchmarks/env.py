"""``snerl bench env``: multi-view environment throughput (scenes/s) with a breakdown."""

from __future__ import annotations

import time

import numpy as np

NAME = "env"
HELP = "scenes/s of the multi-view Meta-World env (3 RGB + 3 semantic views by default)"


def add_arguments(parser) -> None:
    parser.add_argument("--task", default="window-open")
    parser.add_argument("--cameras", default=None, help="as for snerl collect")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=200, help="timed steps")


def _timed(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def run(args) -> int:
    from snerl.envs import make_env

    env = make_env(args.task, cameras=args.cameras, image_size=args.image_size, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (args.steps, 4)).astype(np.float32)
    for a in actions[:10]:  # warm up (GL shaders, caches)
        env.step(a)
    env.reset(seed=0)
    it = iter(actions)
    per_scene = _timed(lambda: env.step(next(it)), args.steps)
    mw = env.unwrapped_metaworld
    physics = _timed(lambda: (mw.step(actions[0]), setattr(mw, "curr_path_length", 0)), 50)
    render = _timed(env._render_views, 50)
    poses, fovys = env.camera_poses()
    raw = _timed(lambda: env._renderer.render(env.data, poses, fovys), 50)
    v, s = env.num_views, args.image_size
    print(f"{args.task}: {v} views x (RGB + semantic) at {s}x{s}, "
          f"{', '.join(c.name for c in env.cameras)}")
    print(f"{1.0 / per_scene:.1f} scenes/s")
    print(f"  per scene   {per_scene * 1e3:6.2f} ms (step + render + observation)")
    print(f"  physics     {physics * 1e3:6.2f} ms (Meta-World step)")
    print(f"  render      {render * 1e3:6.2f} ms (all views, RGB + segmentation + class map)")
    print(f"    GL draw+read {raw * 1e3:6.2f} ms (one readback for {2 * v} tiles)")
    env.close()
    return 0
