"""``snerl bench sac``: SAC throughput: env steps/s (with and without rendering) and updates/s
of the Rust agent for the state encoder and the frozen-z path."""

from __future__ import annotations

import json
import time

import numpy as np

NAME = "sac"
HELP = "SAC env steps/s (multi-view rendering / state only) and updates/s (state, frozen z)"


def add_arguments(parser) -> None:
    parser.add_argument("--task", default="window-open")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--env-steps", type=int, default=100, help="timed environment steps")
    parser.add_argument("--updates", type=int, default=20, help="timed updates per observation kind")
    parser.add_argument("--z-dim", type=int, default=63,
                        help="width of the synthetic z (the frozen path, until the encoder exists)")
    parser.add_argument("--sac", default="{}", help="SacConfig overrides as JSON (default: the paper's)")


def _agent(frame_dim: int, action_dim: int, overrides: dict):
    from snerl._snerl import Sac

    # No random steps: the timed updates run the full network sizes from the first call.
    cfg = {"frame_dim": frame_dim, "action_dim": action_dim, "initial_random_steps": 0, **overrides}
    return Sac(json.dumps(cfg))


def _fill(agent, frame_dim: int, n: int, rng) -> None:
    """n transitions of random frames (stacked consistently) and actions."""
    from snerl._snerl import FrameStack

    cfg = json.loads(agent.config_json)
    fs = FrameStack(cfg["frame_stack"], frame_dim)
    obs = fs.reset(rng.standard_normal(frame_dim).astype(np.float32))
    for _ in range(n):
        nxt = fs.push(rng.standard_normal(frame_dim).astype(np.float32))
        agent.observe(obs, rng.uniform(-1, 1, cfg["action_dim"]).astype(np.float32), float(rng.standard_normal()), nxt, False)
        obs = nxt


def _updates_per_s(agent, n: int) -> float:
    agent.update()  # warm up (allocations)
    t = time.perf_counter()
    for _ in range(n):
        agent.update()
    return n / (time.perf_counter() - t)


def run(args) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from snerl import _snerl
    from snerl.envs import make_env
    from snerl.rl import StateEnv

    overrides = json.loads(args.sac)
    rng = np.random.default_rng(0)
    agent = _agent(39, 4, overrides)
    cfg = json.loads(agent.config_json)
    repeat, k = cfg["action_repeat"], cfg["frame_stack"]
    print(f"SAC, hidden {cfg['hidden']}, batch {cfg['batch_size']}, frame stack {k}, "
          f"action repeat {repeat}, {_snerl.num_threads()} threads")

    # Env steps/s with rendering (what the SNeRL encoder's input costs) and acting on z.
    env = make_env(args.task, image_size=args.image_size, action_repeat=repeat, seed=0)
    zagent = _agent(args.z_dim, 4, overrides)
    _fill(zagent, args.z_dim, 1, rng)  # leaves the initial random steps: act runs the actor
    env.reset(seed=0)
    z = np.zeros(k * args.z_dim, np.float32)
    t = time.perf_counter()
    for _ in range(args.env_steps):
        a = zagent.act(z[None])[0]
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset(seed=0)
    rendered = args.env_steps / (time.perf_counter() - t)
    views = env.num_views
    env.close()

    senv = StateEnv(args.task, repeat, 0)
    s = np.zeros(k * senv.frame_dim, np.float32)
    _fill(agent, 39, 1, rng)
    senv.reset(seed=0)
    t = time.perf_counter()
    for i in range(args.env_steps):
        a = agent.act(s[None])[0]
        frame, _, term, trunc, _ = senv.step(a)
        if term or trunc:
            senv.reset(seed=i)
    state_only = args.env_steps / (time.perf_counter() - t)
    senv.close()

    print(f"env steps/s (x{repeat} physics steps each, actor acting):")
    print(f"  rendered {views} views RGB+semantic at {args.image_size}px  {rendered:8.1f}")
    print(f"  state only (no rendering)                      {state_only:8.1f}")

    n_fill = max(cfg["batch_size"], 1000)
    _fill(agent, 39, n_fill, rng)
    _fill(zagent, args.z_dim, n_fill, rng)
    u_state = _updates_per_s(agent, args.updates)
    u_z = _updates_per_s(zagent, args.updates)
    print("updates/s (critic every update, actor + temperature + targets every 2nd):")
    print(f"  state  obs {k}x39 = {k * 39:4d}                    {u_state:8.2f}")
    print(f"  frozen z obs {k}x{args.z_dim} = {k * args.z_dim:4d} (synthetic z)     {u_z:8.2f}")
    return 0
