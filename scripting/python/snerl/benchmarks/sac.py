"""``snerl bench sac``: SAC throughput: env steps/s (with and without rendering, with the
frozen encoder's z) and updates/s of the Rust agent for every encoder mode: ``state``,
``frozen`` (z stored), ``reference`` and ``finetune`` (frames stored, the agent's encoder
copies run in every update), the comparison's SAC-based end-to-end baselines (pixel-sac,
CURL, CURL-multiview), and DrQ-v2's update beside its PyTorch eager peer (drqv2.py's
update, :mod:`snerl.benchmarks._drqv2_peer`). Paper sizes by
default: hidden 1024, batch 128, 3 views of 128 px, the paper's encoder (randomly
initialised: the weights do not change the cost)."""

from __future__ import annotations

import json
import time

import gymnasium
import numpy as np

NAME = "sac"
HELP = "SAC env steps/s (rendering, frozen z, state only) and updates/s for every encoder mode"


def add_arguments(parser) -> None:
    parser.add_argument("--task", default="window-open")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--env-steps", type=int, default=100, help="timed environment steps")
    parser.add_argument("--updates", type=int, default=20, help="timed updates per observation kind")
    parser.add_argument("--pixel-updates", type=int, default=3,
                        help="timed updates of the reference and finetune modes (seconds each at paper sizes)")
    parser.add_argument("--sac", default="{}", help="SacConfig overrides as JSON (default: the paper's)")
    parser.add_argument("--drqv2", default='{"replay_capacity": 1000}',
                        help="DrqV2Config overrides as JSON (default: DrQ-v2's, a small replay)")
    parser.add_argument("--no-torch", action="store_true",
                        help="skip the PyTorch peer of the DrQ-v2 update (drqv2.py's way, snerl.benchmarks._drqv2_peer)")


def _agent(frame_dim: int, action_dim: int, overrides: dict, encoder=None, mode: str = "none", name: str = "sac"):
    from snerl.rl import make_sac

    # No random steps: the timed updates run the full network sizes from the first call.
    cfg = {"frame_dim": frame_dim, "action_dim": action_dim, "initial_random_steps": 0,
           "encoder_mode": mode, **overrides}
    return make_sac(cfg, encoder, name=name)


class _RandomFrames(gymnasium.Env):
    """A stand-in environment whose every frame is random (a vector of ``frame_dim``, or
    ``views`` views of ``size`` px and their poses), so that the agents' buffers fill through
    the training loop's own frame stack (:func:`snerl.rl.stacked`)."""

    action_space = gymnasium.spaces.Box(-1, 1, (4,), np.float32)

    def __init__(self, rng, frame_dim: int | None = None, views: int = 0, size: int = 0):
        self.rng, self.frame_dim, self.views, self.size = rng, frame_dim, views, size
        if frame_dim is not None:
            self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (frame_dim,), np.float32)
        else:
            self.observation_space = gymnasium.spaces.Dict({
                "rgb": gymnasium.spaces.Box(0, 255, (views, size, size, 3), np.uint8),
                "cam_to_world": gymnasium.spaces.Box(-np.inf, np.inf, (views, 4, 4), np.float32)})

    def _frame(self):
        if self.frame_dim is not None:
            return self.rng.standard_normal(self.frame_dim).astype(np.float32)
        return {"rgb": self.rng.integers(0, 256, (self.views, self.size, self.size, 3), dtype=np.uint8),
                "cam_to_world": np.tile(np.eye(4, dtype=np.float32), (self.views, 1, 1))}

    def reset(self, *, seed=None, options=None):
        return self._frame(), {}

    def step(self, action):
        return self._frame(), float(self.rng.standard_normal()), False, False, {}


def _fill(agent, n: int, rng, frame_dim: int | None = None, views: int = 0, size: int = 0) -> None:
    """n transitions of random frames (vectors of ``frame_dim``, else ``views`` views of
    ``size`` px), stacked as the training loop stacks them, and random actions."""
    from snerl.rl import AgentIO, stacked

    cfg = json.loads(agent.config_json)
    env = stacked(_RandomFrames(rng, frame_dim, views, size), cfg["frame_stack"])
    io = AgentIO(agent, frame_dim is None)
    obs, _ = env.reset()
    for _ in range(n):
        nxt, reward, *_ = env.step(None)
        io.observe(obs, rng.uniform(-1, 1, cfg["action_dim"]).astype(np.float32), reward, nxt, False)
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
    from snerl.rl import RunConfig, frame_env

    overrides = json.loads(args.sac)
    rng = np.random.default_rng(0)
    encoder = _snerl.PixelEncoder.random(json.dumps({"image_size": [args.image_size] * 2}), 0)
    d = encoder.latent_dim
    agent = _agent(39, 4, overrides)
    cfg = json.loads(agent.config_json)
    repeat, k = cfg["action_repeat"], cfg["frame_stack"]
    print(f"SAC, hidden {cfg['hidden']}, batch {cfg['batch_size']}, frame stack {k}, "
          f"action repeat {repeat}, {_snerl.num_threads()} threads")

    # Env steps/s with rendering (the pixel modes' input), plus the frozen encoder's z.
    env = make_env(args.task, image_size=args.image_size, action_repeat=repeat, seed=0)
    views = env.num_views
    zagent = _agent(d, 4, overrides)
    _fill(zagent, 1, rng, frame_dim=d)  # leaves the initial random steps: act runs the actor

    def steps_per_s(encode: bool) -> float:
        env.reset(seed=0)
        z = np.zeros(k * d, np.float32)
        t = time.perf_counter()
        for _ in range(args.env_steps):
            a = zagent.act(z[None])[0]
            obs, _, term, trunc, _ = env.step(a)
            if encode:
                z[:d], z[d:] = z[d:], encoder.encode(obs["rgb"][None], obs["cam_to_world"][None])[0]
            if term or trunc:
                env.reset(seed=0)
        return args.env_steps / (time.perf_counter() - t)

    rendered, frozen = steps_per_s(False), steps_per_s(True)
    env.close()

    senv = frame_env(RunConfig(task=args.task, encoder="state", sac={"action_repeat": repeat}), 0)
    s = np.zeros(k * senv.observation_space.shape[0], np.float32)
    _fill(agent, 1, rng, frame_dim=39)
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
    for label, rate in ((f"rendered {views} views RGB+semantic at {args.image_size}px", rendered),
                        ("rendered + frozen encoder z (no gradient)", frozen),
                        ("state only (no rendering)", state_only)):
        print(f"  {label:44s} {rate:8.1f}")

    n_fill = max(cfg["batch_size"], 1000)
    _fill(agent, n_fill, rng, frame_dim=39)
    _fill(zagent, n_fill, rng, frame_dim=d)
    rows = [(f"state          obs {k}x39 = {k * 39}", _updates_per_s(agent, args.updates)),
            (f"frozen         obs {k}x{d} = {k * d} (z stored)", _updates_per_s(zagent, args.updates))]
    # Pixel modes: a small buffer is enough to time updates; the memory of the paper's
    # capacity is reported below from the agent's own accounting.
    episode = 500 // repeat  # Meta-World's episode length in agent steps
    pixel = {**overrides, "views": views, "replay_capacity": cfg["batch_size"] + 1,
             "min_episode_steps": episode}
    memory = {}
    for mode, cache in (("reference", "none"), ("reference", "f32"), ("reference", "f16"), ("finetune", "none")):
        pagent = _agent(d, 4, {**pixel, "conv_cache": cache}, encoder, mode)
        _fill(pagent, cfg["batch_size"] + 1, rng, views=views, size=args.image_size)
        memory[(mode, cache)] = pagent.info["replay"]["bytes_per_frame"]
        label = f"{mode:14s} frames {k}x{views}x{args.image_size}px"
        label += f", {cache} conv cache" if cache != "none" else ""
        rows.append((label, _updates_per_s(pagent, args.pixel_updates)))
        del pagent
    rows += _end_to_end_rows(args, pixel, encoder, rng)
    drqv2_label, drqv2_rate, drqv2_cfg = _drqv2_row(args, rng)
    rows.append((drqv2_label, drqv2_rate))
    peer = None if args.no_torch else _drqv2_torch(drqv2_cfg, args.pixel_updates)
    if peer is not None:
        rows.append(("drqv2          PyTorch eager peer, drqv2.py's update", peer))
    print("updates/s (SAC: critic every update, actor + temperature + targets every 2nd; DrQ-v2: all every update):")
    for label, rate in rows:
        print(f"  {label:56s} {rate:8.2f}")
    if peer is not None:
        print(f"DrQ-v2 update, ours / PyTorch eager: {drqv2_rate / peer:.2f}")
    _print_replay_memory(memory, d, encoder, {**pixel, "replay_capacity": cfg["replay_capacity"]})
    return 0


def _end_to_end_rows(args, pixel: dict, multiview, rng) -> list[tuple[str, float]]:
    """The SAC-based end-to-end baselines of the comparison (docs/experiments.md), their
    encoders trained by every update: pixel-sac and CURL on one camera through the ``pixel``
    encoder, CURL-multiview on every view through ``multiview`` (the multi-view encoder).
    CURL's frames are rendered larger and cropped to ``--image-size``, as in the experiment."""
    from snerl.experiment.methods import frame_size
    from snerl.rl import load_encoder

    single = load_encoder("random:pixel", 0, args.image_size)
    crop = {"frame_size": frame_size(args.image_size)}
    rows = []
    for name, agent_name, encoder, views, extra in (("pixel-sac", "sac", single, 1, {}),
                                                    ("curl", "curl", single, 1, crop),
                                                    ("curl-multiview", "curl", multiview, pixel["views"], crop)):
        agent = _agent(encoder.latent_dim, 4, {**pixel, "views": views, **extra}, encoder, "finetune", agent_name)
        cfg = json.loads(agent.config_json)
        side = extra.get("frame_size", [args.image_size])[0]
        _fill(agent, cfg["batch_size"] + 1, rng, views=views, size=side)
        label = f"{name:14s} frames {cfg['frame_stack']}x{views}x{side}px"
        rows.append((label, _updates_per_s(agent, args.pixel_updates)))
        del agent
    return rows


def _drqv2_row(args, rng) -> tuple[str, float, dict]:
    """DrQ-v2 at its own defaults (batch 256, frame stack 3, one view, its encoder, hidden
    1024) on frames of ``--image-size``: the end-to-end baseline's update (label, updates/s,
    the agent's config)."""
    from snerl.rl import make_sac

    overrides = json.loads(args.drqv2)
    size = args.image_size
    agent = make_sac({"action_dim": 4, "image_size": [size, size], "seed_steps": 0, **overrides}, name="drqv2")
    cfg = json.loads(agent.config_json)
    # Enough transitions for an n-step window at every sampled start.
    _fill(agent, cfg["batch_size"] + cfg["n_step"], rng, views=cfg["views"], size=size)
    label = f"drqv2          frames {cfg['frame_stack']}x{cfg['views']}x{size}px, batch {cfg['batch_size']}"
    return label, _updates_per_s(agent, args.pixel_updates), cfg


def _drqv2_torch(cfg: dict, updates: int) -> float | None:
    """The PyTorch peer's DrQ-v2 updates/s at ``cfg``'s sizes, in a fresh worker process on
    as many threads as ours; None (said) when torch is not installed or the worker failed."""
    from snerl import _snerl
    from snerl.benchmarks._peer import run_worker, torch_available

    if not torch_available():
        print("DrQ-v2 PyTorch peer: torch is not installed (the torch extra); skipped")
        return None
    r = run_worker("snerl.benchmarks._drqv2_peer", "torch",
                   ["--config", json.dumps(cfg), "--updates", str(updates), "--threads", str(_snerl.num_threads())],
                   _snerl.num_threads())
    return None if r is None else r["updates_per_s"]


def _print_replay_memory(bytes_per_frame: dict, d: int, encoder, config: dict) -> None:
    """Memory per stored frame by cache precision, and whether the configured capacity fits
    here (the agent's own check: its error names the capacity that fits)."""
    print("replay memory per stored frame (images, poses, cached convolution features):")
    for (mode, cache), b in bytes_per_frame.items():
        if mode == "reference":
            print(f"  conv cache {cache:5s} {b / 1e6:8.3f} MB")
    cap, episode = config["replay_capacity"], config["min_episode_steps"]
    for cache in ("f32", "f16"):
        try:
            agent = _agent(d, 4, {**config, "conv_cache": cache}, encoder, "reference")
            full = agent.info["replay"]["bytes_full"]
            print(f"  capacity {cap:,} ({cache}, episodes >= {episode}): {full / 1e9:.1f} GB, fits")
        except (ValueError, RuntimeError) as e:
            print(f"  capacity {cap:,} ({cache}, episodes >= {episode}): {e}")
