"""Downstream RL with SAC (the Rust agent ``sac`` of the ``snerl-sac`` plugin, driven
through the plugin C ABI as :class:`snerl._snerl.Agent`) on Meta-World.

Shared by ``snerl train-sac`` and ``recipes/train_sac.py``. A run directory holds:

* ``log.jsonl``: one JSON object a line; ``{"type": "train", ...}`` every ``log_every`` env
  steps (mean metrics, env steps/s, updates/s) and ``{"type": "eval", ...}`` after each
  evaluation (success rate and mean return over ``eval_episodes`` deterministic episodes);
* ``curve.png``: the learning curve (success rate and mean return against env steps);
* ``checkpoint-<step>.safetensors`` and ``run.json``: the agent (networks, targets, optimiser
  states, temperature, replay buffer, random counters) and the loop's state. ``run.json`` is
  written after the checkpoint it names, both atomically, so a crash at any point leaves a
  consistent pair; ``--resume`` continues from it and reproduces the uninterrupted run exactly.

Exactness: checkpoints are taken at episode boundaries, and training episode ``k`` is reset
with seed ``seed * 1_000_003 + k``, so the environment needs no saved state. Evaluation uses
its own environment and seeds, so it never disturbs training.

Encoders (docs/sac.md): ``state`` (Meta-World's 39-d state; the upper bound that checks the
agent), ``random`` (a randomly initialised multi-view encoder) or the path of a pretraining
checkpoint (SNeRL or NeRF-RL). A pixel encoder is used in one of three modes
(``encoder_mode``): ``frozen`` (z computed once per step, the replay buffer stores z),
``reference`` (as the reference code: convolutions frozen, the layers after them train with
the critic and actor) or ``finetune`` (everything trains); the last two keep the frames.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from snerl import runlog
from snerl.store.io import atomic_write_bytes
from snerl.errors import InputError

ENCODER_MODES = ("frozen", "reference", "finetune")


@dataclass
class RunConfig:
    """Settings of the environment loop; ``sac`` holds the agent's (``SacConfig`` fields)."""
    task: str = "window-open"
    encoder: str = "state"
    """``state``, ``random`` (a fresh multi-view encoder), ``random:NAME`` (a fresh encoder
    of the registry, e.g. ``random:pixel``), the path of a pretraining checkpoint (its
    encoder), or ``pixels`` (the frames themselves, for an agent with its own encoder:
    ``drqv2``)."""
    encoder_mode: str = "reference"
    """How a pixel encoder is used: reference (the paper's and the reference code's: only the
    convolutions carry over frozen, the layers after them train with the agent), frozen or
    finetune (ignored for ``state``)."""
    steps: int = 100_000
    """Environment (agent) steps; each repeats its action ``sac['action_repeat']`` times."""
    seed: int = 0
    eval_every: int = 5_000
    """Evaluate at the first episode boundary at or after every multiple of this."""
    eval_episodes: int = 10
    log_every: int = 1_000
    checkpoint_every: int = 10_000
    """Checkpoint at the first episode boundary at or after every multiple of this (and at the end)."""
    image_size: int = 128
    cameras: str | None = None
    z_norm_episodes: int = 0
    """Frozen mode: standardise each z dimension by its mean and std over this many episodes
    of uniformly random actions (own environment and seed, computed at the start, so a
    resumed run computes the same). A frozen SNeRL z moves little between scenes (its
    LayerNorm normalises across dimensions, not across scenes), which the reference mode's
    trainable layers can rescale but a frozen encoder cannot. 0: off (as the paper)."""
    sac: dict = field(default_factory=dict)
    agent: str = "sac"
    """The agent of the registry: ``sac``; ``curl`` (SAC with CURL's contrastive loss on
    random crops: the frames are rendered at ``sac['frame_size']`` and cropped to the
    encoder's size; ``finetune`` mode); or ``drqv2`` (DrQ-v2 on ``pixels`` at
    ``image_size``; ``sac`` then holds DrqV2Config fields)."""


AGENTS = ("sac", "curl", "drqv2")
# The action repeat of each agent's own defaults (SacConfig: 1, the reference's effective
# value; DrqV2Config: 2, DrQ-v2's).
DEFAULT_ACTION_REPEAT = {"sac": 1, "curl": 1, "drqv2": 2}


class StateEnv:
    """Meta-World with its state vector as the observation and no rendering (the ``state``
    encoder needs no images). Same task resolution, randomness and action repeat as
    :class:`snerl.envs.MultiViewMetaWorld`."""

    def __init__(self, task: str, action_repeat: int, seed: int):
        from snerl.envs import metaworld_env as mwe

        self.task, self.env_id = mwe.resolve_task(task)
        self._mw, _ = mwe.make_metaworld(self.task, self.env_id, seed)
        self.action_repeat = action_repeat
        self.action_dim = int(self._mw.action_space.shape[0])
        self.frame_dim = int(self._mw.observation_space.shape[0])

    def reset(self, seed: int) -> np.ndarray:
        self._mw.seed(int(seed))
        state, _ = self._mw.reset()
        return np.asarray(state, dtype=np.float32)

    def step(self, action):
        from snerl.envs.metaworld_env import repeat_action

        state, total, terminated, truncated, info = repeat_action(self._mw, action, self.action_repeat)
        return np.asarray(state, dtype=np.float32), total, terminated, truncated, info

    def close(self):
        self._mw.close()


class PixelEnv:
    """Meta-World seen by the SNeRL cameras (:class:`snerl.envs.MultiViewMetaWorld`, at the
    encoder's image size). A frame is z of the frozen ``encoder`` (``frame_dim`` wide) or,
    when the agent trains its own encoder copies or its own encoder (``raw=True``; then
    ``encoder`` may be None and ``frame_size`` is needed), the views themselves: (images
    uint8 [V, H, W, 3], cam_to_world float32 [V, 4, 4])."""

    def __init__(self, task: str, action_repeat: int, seed: int, encoder, raw: bool, cameras=None,
                 frame_size=None):
        from snerl.envs import make_env as make_multiview

        # Agents that crop (CURL) see frames larger than the encoder's input.
        h, w = frame_size or encoder.image_size
        self._env = make_multiview(task, cameras=cameras, image_size=(h, w),
                                   action_repeat=action_repeat, seed=seed)
        self.encoder, self.raw = encoder, raw
        self.z_mean, self.z_std = None, None
        self.action_dim = int(self._env.action_space.shape[0])
        self.frame_dim = encoder.latent_dim if encoder is not None else None
        self.views = self._env.num_views
        self.max_episode_steps = self._env.max_episode_steps

    def _frame(self, obs):
        if self.raw:
            return obs["rgb"], obs["cam_to_world"]
        z = self.encoder.encode(obs["rgb"][None], obs["cam_to_world"][None])[0]
        if self.z_mean is not None:
            z = ((z - self.z_mean) / self.z_std).astype(np.float32)
        return z

    def z_statistics(self, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension mean and std of z over ``episodes`` episodes of uniformly random
        actions (seeded), on this environment."""
        rng = np.random.default_rng(seed)
        zs = []
        for i in range(episodes):
            zs.append(self.reset(seed=seed * 1_000 + i))
            while True:
                z, _, terminated, truncated, _ = self.step(rng.uniform(-1, 1, self.action_dim))
                zs.append(z)
                if terminated or truncated:
                    break
        zs = np.stack(zs)
        return zs.mean(0), np.maximum(zs.std(0), 1e-6)

    def reset(self, seed: int):
        obs, _ = self._env.reset(seed=int(seed))
        return self._frame(obs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self._env.step(np.asarray(action, dtype=np.float32))
        return self._frame(obs), reward, terminated, truncated, info

    def close(self):
        self._env.close()


def load_encoder(name: str, seed: int, image_size: int = 128):
    """The pixel encoder called ``name``: ``random`` (the multi-view encoder freshly
    initialised from ``seed`` at the paper's sizes and ``image_size``), ``random:ENCODER``
    (encoder ENCODER of the registry, e.g. ``pixel``, its default sizes) or the path of a
    pretraining checkpoint."""
    from snerl._snerl import PixelEncoder

    if name == "random" or name.startswith("random:"):
        spec = {"image_size": [image_size, image_size]}
        if name.startswith("random:"):
            spec["name"] = name.split(":", 1)[1]
        return PixelEncoder.random(json.dumps(spec), seed)
    path = Path(name)
    if not path.exists():
        raise InputError(f"encoder: {name!r} is neither 'state', 'random', 'random:ENCODER' nor an "
                         "existing pretraining checkpoint (e.g. runs/pretrain/checkpoint.safetensors)")
    return PixelEncoder.load(str(path))


def action_repeat(cfg: RunConfig) -> int:
    """The run's action repeat: ``sac['action_repeat']``, else the agent config's default
    (:data:`DEFAULT_ACTION_REPEAT`)."""
    return int(cfg.sac.get("action_repeat", DEFAULT_ACTION_REPEAT[cfg.agent]))


def check_agent(cfg: RunConfig) -> None:
    """An agent and an observation that do not go together are an error naming both."""
    if cfg.agent not in AGENTS:
        raise InputError(f"agent: expected one of {AGENTS}, got {cfg.agent!r}")
    if (cfg.agent == "drqv2") != (cfg.encoder == "pixels"):
        raise InputError(f"encoder: {cfg.encoder!r} with agent {cfg.agent!r}: DrQ-v2 trains its own encoder on "
                         "the frames (--agent drqv2 --encoder pixels), and only DrQ-v2 does")


def make_env(cfg: RunConfig, seed: int, encoder=None):
    """The training or evaluation environment of ``cfg.encoder`` (``encoder``: the loaded
    pixel encoder, unless the state is observed)."""
    repeat = action_repeat(cfg)
    if cfg.encoder == "state":
        return StateEnv(cfg.task, repeat, seed)
    if cfg.encoder == "pixels":
        size = cfg.sac.get("image_size", [cfg.image_size, cfg.image_size])
        return PixelEnv(cfg.task, repeat, seed, None, raw=True, cameras=cfg.cameras, frame_size=size)
    if cfg.encoder_mode not in ENCODER_MODES:
        raise InputError(f"encoder_mode: expected one of {ENCODER_MODES}, got {cfg.encoder_mode!r}")
    return PixelEnv(cfg.task, repeat, seed, encoder, raw=cfg.encoder_mode != "frozen", cameras=cfg.cameras,
                    frame_size=cfg.sac.get("frame_size"))


class FrameStack:
    """The last ``k`` frames of an episode, oldest first; ``reset(frame)`` fills every slot
    with the first frame (as the reference's ``FrameStack`` wrapper), ``push(frame)`` drops
    the oldest. A frame is a vector [frame_dim] (stacked: [k * frame_dim]) or a pair
    (images uint8 [V, H, W, 3], poses float32 [V, 4, 4]) (stacked: images [k, V, H, W, 3],
    poses [k, V, 4, 4])."""

    def __init__(self, k: int, frame_dim: int | None = None):
        if k < 1 or (frame_dim is not None and frame_dim < 1):
            raise InputError(f"FrameStack: expected k >= 1 and frame_dim >= 1, got {k} and {frame_dim}")
        self.k, self.frame_dim = k, frame_dim

    def _check(self, frame):
        if self.frame_dim is not None and np.shape(frame) != (self.frame_dim,):
            raise InputError(f"FrameStack: frame of shape {np.shape(frame)}, expected ({self.frame_dim},)")

    def reset(self, frame):
        self._check(frame)
        parts = frame if isinstance(frame, tuple) else (frame,)
        self.stacked = tuple(np.repeat(np.asarray(p)[None], self.k, axis=0) for p in parts)
        return self.observation()

    def push(self, frame):
        self._check(frame)
        parts = frame if isinstance(frame, tuple) else (frame,)
        self.stacked = tuple(np.concatenate([s[1:], np.asarray(p)[None]]) for s, p in zip(self.stacked, parts))
        return self.observation()

    def observation(self):
        if len(self.stacked) == 1:
            return np.ascontiguousarray(self.stacked[0].reshape(-1), dtype=np.float32)
        return self.stacked


def make_sac(config: dict, encoder=None, name: str = "sac"):
    """Agent ``name`` (``sac`` or ``curl``) of the ``snerl-sac`` plugin
    (:class:`snerl._snerl.Agent`) from ``SacConfig`` fields; ``encoder`` (a
    :class:`snerl._snerl.PixelEncoder`) is the pretrained encoder the pixel modes copy."""
    from snerl._snerl import Agent

    if encoder is not None:
        config = {**config, "encoder": json.loads(encoder.source_json)}
    return Agent(name, json.dumps(config))


class AgentIO:
    """How the loop talks to the agent: stacked vectors (``act`` / ``observe``) or stacked
    frames (``act_frames`` / ``observe_frames``)."""

    def __init__(self, agent, env, frame_stack: int):
        self.agent, self.k = agent, frame_stack
        self.frames = isinstance(env, PixelEnv) and env.raw
        self.frame_dim = env.frame_dim

    def stack(self) -> FrameStack:
        return FrameStack(self.k, None if self.frames else self.frame_dim)

    def act(self, obs, deterministic: bool = False):
        if self.frames:
            return self.agent.act_frames(obs[0][None], obs[1][None], deterministic=deterministic)[0]
        return self.agent.act(obs[None], deterministic=deterministic)[0]

    def observe(self, obs, action, reward, next_obs, terminal: bool) -> None:
        if self.frames:
            self.agent.observe_frames(obs[0], obs[1], action, reward, next_obs[0], next_obs[1], terminal)
        else:
            self.agent.observe(obs, action, reward, next_obs, terminal)


def sac_config(cfg: RunConfig, env) -> dict:
    """The agent's config for this run: the problem's widths, the run's seed, the encoder
    mode (SacConfig) or the frames (DrqV2Config), overrides."""
    if cfg.agent == "drqv2":
        return {"action_dim": env.action_dim, "seed": cfg.seed, "views": env.views,
                "image_size": [cfg.image_size, cfg.image_size], "min_episode_steps": env.max_episode_steps,
                "action_repeat": action_repeat(cfg), **cfg.sac}
    extra = {}
    if isinstance(env, PixelEnv) and env.raw:
        # Every episode runs to the time limit (Meta-World never terminates), so the frame
        # buffer needs only one extra frame slot per episode.
        extra = {"encoder_mode": cfg.encoder_mode, "views": env.views,
                 "min_episode_steps": env.max_episode_steps}
    return {"frame_dim": env.frame_dim, "action_dim": env.action_dim, "seed": cfg.seed, **extra, **cfg.sac}


def evaluate(io: AgentIO, cfg: RunConfig, env) -> dict:
    """Deterministic episodes: success rate (Meta-World's ``success`` at the episode's last
    step, as the reference's evaluation) and mean return."""
    returns, successes = [], []
    for i in range(cfg.eval_episodes):
        fs = io.stack()
        obs = fs.reset(env.reset(seed=10**9 + cfg.seed * 1_000 + i))
        ret, info = 0.0, {}
        while True:
            action = io.act(obs, deterministic=True)
            frame, reward, terminated, truncated, info = env.step(action)
            obs = fs.push(frame)
            ret += reward
            if terminated or truncated:
                break
        returns.append(ret)
        successes.append(float(info.get("success", 0.0)))
    return {"success_rate": float(np.mean(successes)), "mean_return": float(np.mean(returns))}


def plot_curve(log_path: Path, png_path: Path, title: str) -> None:
    """Success rate and mean return of every eval line of ``log_path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evals = [json.loads(l) for l in open(log_path) if '"eval"' in l]
    evals = [e for e in evals if e.get("type") == "eval"]
    if not evals:
        return
    steps = [e["step"] for e in evals]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    a1.plot(steps, [e["success_rate"] for e in evals], marker="o")
    a1.set(xlabel="env steps", ylabel="success rate", ylim=(-0.05, 1.05), title=title)
    a2.plot(steps, [e["mean_return"] for e in evals], marker="o", color="tab:orange")
    a2.set(xlabel="env steps", ylabel="mean return")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    from snerl.figures import save_figure

    save_figure(fig, png_path)


def make_agent(cfg: RunConfig):
    """A fresh agent for ``cfg``, its training environment and the pixel encoder (None for
    ``state``)."""
    check_agent(cfg)
    encoder = None if cfg.encoder in ("state", "pixels") else load_encoder(cfg.encoder, cfg.seed, cfg.image_size)
    env = make_env(cfg, cfg.seed, encoder)
    if cfg.z_norm_episodes > 0 and isinstance(env, PixelEnv) and not env.raw:
        stats_env = make_env(cfg, cfg.seed + 2, encoder)
        env.z_mean, env.z_std = stats_env.z_statistics(cfg.z_norm_episodes, cfg.seed + 2)
        stats_env.close()
    config = sac_config(cfg, env)
    agent = make_sac(config, encoder if config.get("encoder_mode", "none") != "none" else None, name=cfg.agent)
    return agent, env, encoder


def exploration(agent) -> dict:
    """What sets the agent's exploration now: SAC's temperature ``alpha``, DrQ-v2's noise
    ``stddev``."""
    info = agent.info
    return {k: info[k] for k in ("alpha", "stddev") if k in info}


def _due(step: int, every: int, last: int) -> bool:
    """Whether a multiple of ``every`` lies in (last, step] (or nothing was done yet)."""
    return last < 0 or step // every > last // every


def _setting(key: str, value):
    """A run setting as resumption compares it: an encoder checkpoint by its resolved path."""
    if key == "encoder" and isinstance(value, str) and Path(value).exists():
        return str(Path(value).resolve())
    return value


def train(cfg: RunConfig, out: Path, resume: bool = False, quiet: bool = False) -> dict:
    """Runs (or resumes) SAC training; returns the final summary (last evaluation, rates)."""
    out.mkdir(parents=True, exist_ok=True)
    log_path, run_path = out / "log.jsonl", out / "run.json"
    agent, env, encoder = make_agent(cfg)
    eval_env = make_env(cfg, cfg.seed + 1, encoder)
    if isinstance(env, PixelEnv):
        eval_env.z_mean, eval_env.z_std = env.z_mean, env.z_std
    io = AgentIO(agent, env, json.loads(agent.config_json)["frame_stack"])
    replay = agent.info.get("replay") or {}
    if replay and not quiet:
        cache = " with cached convolution features" if replay["conv_cache"] else ""
        print(f"replay: {replay['bytes_per_frame'] / 1e6:.3f} MB per stored frame{cache}, "
              f"{replay['bytes_full'] / 1e9:.2f} GB when full ({replay['frame_slots']:,} frame slots)", flush=True)
    state = {"step": 0, "episode": 0, "last_eval": -1, "last_checkpoint": -1, "checkpoint": None,
             "config": asdict(cfg)}
    if resume and run_path.exists():
        saved = json.loads(run_path.read_text())
        # Everything but the length must match: a resume may extend a run, not change it. The
        # same checkpoint reached through another path (a link, a relative path) is the same.
        diff = [key for key in saved["config"] if key != "steps"
                and _setting(key, saved["config"][key]) != _setting(key, asdict(cfg).get(key))]
        if diff:
            raise InputError(f"{run_path}: config: resuming with other settings ({', '.join(diff)}); "
                             "use another --out or the same arguments")
        saved["config"] = asdict(cfg)
        agent.load(str(out / saved["checkpoint"]))
        state = saved
        # Lines past the checkpoint are produced again by the resumed run.
        runlog.truncate_after(log_path, state["step"])
    elif log_path.exists():
        log_path.unlink()

    def log(entry: dict) -> None:
        with open(log_path, "a") as f:
            f.write(json.dumps(entry) + "\n")

    def checkpoint() -> None:
        name = f"checkpoint-{state['step']}.safetensors"
        agent.save(str(out / name))
        previous, state["checkpoint"], state["last_checkpoint"] = state["checkpoint"], name, state["step"]
        atomic_write_bytes(run_path, json.dumps(state, indent=1).encode())
        if previous and previous != name:
            (out / previous).unlink(missing_ok=True)

    step = state["step"]
    window = {"t": time.perf_counter(), "steps": 0, "updates": 0, "metrics": {}}
    summary = {}
    while True:
        # Episode boundary: evaluate, checkpoint, stop.
        if _due(step, cfg.eval_every, state["last_eval"]) or step >= cfg.steps:
            t0 = time.perf_counter()
            result = evaluate(io, cfg, eval_env)
            state["last_eval"] = step
            entry = {"type": "eval", "step": step, "episode": state["episode"], **result,
                     **exploration(agent), "eval_seconds": round(time.perf_counter() - t0, 2)}
            log(entry)
            plot_curve(log_path, out / "curve.png", f"SAC {cfg.task} ({encoder_label(cfg)})")
            summary = entry
            if not quiet:
                print(f"[eval] step {step}: success {result['success_rate']:.2f}, "
                      f"return {result['mean_return']:.1f}", flush=True)
            window["t"] += time.perf_counter() - t0  # throughput excludes evaluation
        if step >= cfg.steps:
            checkpoint()
            break
        if _due(step, cfg.checkpoint_every, state["last_checkpoint"]) and step > 0:
            checkpoint()

        fs = io.stack()
        obs = fs.reset(env.reset(seed=cfg.seed * 1_000_003 + state["episode"]))
        while True:
            action = io.act(obs)
            for _ in range(agent.updates_due()):
                for key, v in agent.update().items():
                    window["metrics"].setdefault(key, []).append(v)
                window["updates"] += 1
            frame, reward, terminated, truncated, info = env.step(action)
            next_obs = fs.push(frame)
            # A time limit is not a terminal state: the critic bootstraps through it (as the reference).
            io.observe(obs, action, reward, next_obs, terminated)
            obs, step = next_obs, step + 1
            window["steps"] += 1
            if step % cfg.log_every == 0:
                dt = time.perf_counter() - window["t"]
                entry = {"type": "train", "step": step, "episode": state["episode"],
                         "env_steps_per_s": round(window["steps"] / dt, 2),
                         "updates_per_s": round(window["updates"] / dt, 2),
                         **{key: float(np.mean(v)) for key, v in window["metrics"].items()}}
                log(entry)
                if not quiet:
                    loss = f"{entry['critic_loss']:.4f}" if "critic_loss" in entry else "- (random steps)"
                    eta = max(0, cfg.steps - step) / max(entry["env_steps_per_s"], 1e-9)
                    knob = ", ".join(f"{k} {v:.4f}" for k, v in exploration(agent).items())
                    print(f"step {step}/{cfg.steps}: {entry['env_steps_per_s']:.1f} env steps/s, "
                          f"{entry['updates_per_s']:.1f} updates/s, critic loss {loss}, "
                          f"{knob}, ETA {eta / 60:.0f} min (evaluations not included)", flush=True)
                window = {"t": time.perf_counter(), "steps": 0, "updates": 0, "metrics": {}}
            if terminated or truncated:
                break
        state["episode"] += 1
        state["step"] = step
    env.close()
    eval_env.close()
    return summary


def encoder_label(cfg: RunConfig) -> str:
    """``state``, or the encoder's name and mode (``snerl frozen``)."""
    if cfg.encoder == "state":
        return "state"
    if cfg.encoder == "pixels":
        return cfg.agent
    random = cfg.encoder == "random" or cfg.encoder.startswith("random:")
    name = cfg.encoder if random else Path(cfg.encoder).parent.name or Path(cfg.encoder).stem
    return f"{name} {cfg.encoder_mode}"


def add_arguments(p) -> None:
    """The command-line options of ``snerl train-sac`` and the recipe."""
    d = RunConfig()
    p.add_argument("--task", default=d.task)
    p.add_argument("--encoder", default=d.encoder,
                   help="state (Meta-World's state vector), random (a randomly initialised "
                        "multi-view encoder), random:ENCODER (a fresh encoder of the registry, e.g. "
                        "random:pixel), the path of a pretraining checkpoint (SNeRL or NeRF-RL), or pixels "
                        "(the frames, for --agent drqv2)")
    p.add_argument("--encoder-mode", default=d.encoder_mode, choices=ENCODER_MODES,
                   help="pixel encoders: frozen (z once per step), reference (as the reference "
                        "code: convolutions frozen, the rest trains with the agent), finetune")
    p.add_argument("--steps", type=int, default=d.steps, help="environment steps")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default=None, help="run directory (default runs/sac-TASK-ENCODER-sSEED)")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--z-norm-episodes", type=int, default=d.z_norm_episodes,
                   help="frozen mode: standardise z by its statistics over this many random episodes (0: off)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--sac", default="{}",
                   help='the agent config\'s overrides (SacConfig, or DrqV2Config for drqv2) as JSON, e.g. '
                        '\'{"hidden": [256, 256], "batch_size": 64}\'')
    p.add_argument("--cameras", default=d.cameras,
                   help="camera views, comma-separated (default: the three SNeRL views; one, e.g. hemi-14-2, "
                        "for single-view methods)")
    p.add_argument("--image-size", type=int, default=d.image_size,
                   help="the encoder's image size for random encoders (a checkpoint's encoder sets its own)")
    p.add_argument("--agent", default=d.agent, choices=AGENTS,
                   help="curl: SAC with CURL's contrastive loss on random crops (needs --encoder-mode finetune and "
                        "--sac '{\"frame_size\": [H, W]}', the frames' size before the crops); drqv2: DrQ-v2 on "
                        "--encoder pixels at --image-size (--sac then takes DrqV2Config fields)")


def run_from_args(args) -> int:
    try:
        overrides = json.loads(args.sac)
    except json.JSONDecodeError as e:
        raise InputError(f"--sac: expected a JSON object of SacConfig settings, got {args.sac!r} ({e})") from e
    if not isinstance(overrides, dict):
        raise InputError(f"--sac: expected a JSON object of SacConfig settings, got {args.sac!r}")
    cfg = RunConfig(task=args.task, encoder=args.encoder, encoder_mode=args.encoder_mode,
                    steps=args.steps, seed=args.seed,
                    eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                    log_every=args.log_every, checkpoint_every=args.checkpoint_every,
                    z_norm_episodes=args.z_norm_episodes, sac=overrides, agent=args.agent,
                    cameras=args.cameras, image_size=args.image_size)
    label = encoder_label(cfg).replace(" ", "-")
    out = Path(args.out or f"runs/sac-{args.task}-{label}-s{args.seed}")
    summary = train(cfg, out, resume=args.resume)
    print(f"done: {out}/log.jsonl, {out}/curve.png; last eval: success "
          f"{summary.get('success_rate', float('nan')):.2f}, return {summary.get('mean_return', float('nan')):.1f}")
    return 0
