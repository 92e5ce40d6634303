"""Downstream RL with SAC (the Rust agent ``snerl._snerl.Sac``) on Meta-World.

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
agent) works now; ``frozen`` (z of the pretrained SNeRL encoder, computed once per step),
``reference`` and ``finetune`` need the pretrained encoder and raise until it exists.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from snerl.store.io import atomic_write_bytes

ENCODERS = ("state", "frozen", "reference", "finetune")
NEEDS_PRETRAINED = ("frozen", "reference", "finetune")


@dataclass
class RunConfig:
    """Settings of the environment loop; ``sac`` holds the agent's (``SacConfig`` fields)."""
    task: str = "window-open"
    encoder: str = "state"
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
    sac: dict = field(default_factory=dict)


class StateEnv:
    """Meta-World with its state vector as the observation and no rendering (the ``state``
    encoder needs no images). Same task resolution, randomness and action repeat as
    :class:`snerl.envs.MultiViewMetaWorld`."""

    def __init__(self, task: str, action_repeat: int, seed: int):
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE
        from snerl.envs import metaworld_env as mwe

        self.task, self.env_id = mwe.resolve_task(task)
        self._mw = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{self.env_id}-goal-observable"](seed=seed)
        # As MultiViewMetaWorld._configure_randomness: Meta-World's own seeded RNG, not numpy's global one.
        self._mw.seeded_rand_vec = True
        self._mw._freeze_rand_vec = self.task in mwe._FIXED_INIT
        if self.task in mwe._FIXED_INIT:
            self._mw._last_rand_vec = np.asarray(self._mw.init_config["obj_init_pos"], dtype=np.float64)
        self.action_repeat = action_repeat
        self.action_dim = int(self._mw.action_space.shape[0])
        self.frame_dim = int(self._mw.observation_space.shape[0])

    def reset(self, seed: int) -> np.ndarray:
        self._mw.seed(int(seed))
        state, _ = self._mw.reset()
        return np.asarray(state, dtype=np.float32)

    def step(self, action):
        total, info, terminated, truncated = 0.0, {}, False, False
        for _ in range(self.action_repeat):
            state, reward, terminated, truncated, info = self._mw.step(np.asarray(action, dtype=np.float32))
            total += float(reward)
            if terminated or truncated:
                break
        return np.asarray(state, dtype=np.float32), total, bool(terminated), bool(truncated), info

    def close(self):
        self._mw.close()


def make_env(cfg: RunConfig, seed: int):
    """The training or evaluation environment of ``cfg.encoder``."""
    if cfg.encoder not in ENCODERS:
        raise ValueError(f"encoder: expected one of {ENCODERS}, got {cfg.encoder!r}")
    if cfg.encoder in NEEDS_PRETRAINED:
        raise NotImplementedError(
            f"encoder {cfg.encoder!r} needs the pretrained SNeRL encoder (the Encoder "
            "component of the pretraining issue), which does not exist yet: use --encoder state")
    return StateEnv(cfg.task, int(cfg.sac.get("action_repeat", 5)), seed)


def sac_config(cfg: RunConfig, env) -> dict:
    """The agent's SacConfig for this run: the problem's widths, the run's seed, overrides."""
    return {"frame_dim": env.frame_dim, "action_dim": env.action_dim, "seed": cfg.seed, **cfg.sac}


def evaluate(agent, cfg: RunConfig, env, frame_stack: int) -> dict:
    """Deterministic episodes: success rate (Meta-World's ``success`` at the episode's last
    step, as the reference's evaluation) and mean return."""
    from snerl._snerl import FrameStack

    returns, successes = [], []
    for i in range(cfg.eval_episodes):
        fs = FrameStack(frame_stack, env.frame_dim)
        obs = fs.reset(env.reset(seed=10**9 + cfg.seed * 1_000 + i))
        ret, info = 0.0, {}
        while True:
            action = agent.act(obs[None], deterministic=True)[0]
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
    fig.tight_layout()
    tmp = png_path.with_name(png_path.name + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, png_path)


def _due(step: int, every: int, last: int) -> bool:
    """Whether a multiple of ``every`` lies in (last, step] (or nothing was done yet)."""
    return last < 0 or step // every > last // every


def train(cfg: RunConfig, out: Path, resume: bool = False, quiet: bool = False) -> dict:
    """Runs (or resumes) SAC training; returns the final summary (last evaluation, rates)."""
    from snerl._snerl import FrameStack, Sac

    out.mkdir(parents=True, exist_ok=True)
    log_path, run_path = out / "log.jsonl", out / "run.json"
    env = make_env(cfg, cfg.seed)
    eval_env = make_env(cfg, cfg.seed + 1)
    agent = Sac(json.dumps(sac_config(cfg, env)))
    sac = json.loads(agent.config_json)
    k = sac["frame_stack"]
    state = {"step": 0, "episode": 0, "last_eval": -1, "last_checkpoint": -1, "checkpoint": None,
             "config": asdict(cfg)}
    if resume and run_path.exists():
        saved = json.loads(run_path.read_text())
        # Everything but the length must match: a resume may extend a run, not change it.
        diff = [key for key in saved["config"] if key != "steps" and saved["config"][key] != asdict(cfg).get(key)]
        if diff:
            raise ValueError(f"{run_path}: config: resuming with other settings ({', '.join(diff)}); "
                             "use another --out or the same arguments")
        saved["config"] = asdict(cfg)
        agent.load(str(out / saved["checkpoint"]))
        state = saved
        # Lines past the checkpoint are produced again by the resumed run.
        if log_path.exists():
            kept = [l for l in open(log_path) if json.loads(l)["step"] <= state["step"]]
            atomic_write_bytes(log_path, "".join(kept).encode())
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
            result = evaluate(agent, cfg, eval_env, k)
            state["last_eval"] = step
            entry = {"type": "eval", "step": step, "episode": state["episode"], **result,
                     "alpha": agent.alpha, "eval_seconds": round(time.perf_counter() - t0, 2)}
            log(entry)
            plot_curve(log_path, out / "curve.png", f"SAC {cfg.task} ({cfg.encoder})")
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

        fs = FrameStack(k, env.frame_dim)
        obs = fs.reset(env.reset(seed=cfg.seed * 1_000_003 + state["episode"]))
        while True:
            action = agent.act(obs[None])[0]
            for _ in range(agent.updates_due()):
                for key, v in agent.update().items():
                    window["metrics"].setdefault(key, []).append(v)
                window["updates"] += 1
            frame, reward, terminated, truncated, info = env.step(action)
            next_obs = fs.push(frame)
            # A time limit is not a terminal state: the critic bootstraps through it (as the reference).
            agent.observe(obs, action, reward, next_obs, terminated)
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
                    print(f"step {step}/{cfg.steps}: {entry['env_steps_per_s']:.1f} env steps/s, "
                          f"{entry['updates_per_s']:.1f} updates/s, critic loss "
                          f"{entry.get('critic_loss', float('nan')):.4f}, alpha {agent.alpha:.4f}", flush=True)
                window = {"t": time.perf_counter(), "steps": 0, "updates": 0, "metrics": {}}
            if terminated or truncated:
                break
        state["episode"] += 1
        state["step"] = step
    env.close()
    eval_env.close()
    return summary


def add_arguments(p) -> None:
    """The command-line options of ``snerl train-sac`` and the recipe."""
    d = RunConfig()
    p.add_argument("--task", default=d.task)
    p.add_argument("--encoder", default=d.encoder, choices=ENCODERS,
                   help="observation: state (works now), or z of the pretrained encoder (frozen, "
                        "reference, finetune: need the pretrained encoder, docs/sac.md)")
    p.add_argument("--steps", type=int, default=d.steps, help="environment steps")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default=None, help="run directory (default runs/sac-TASK-ENCODER-sSEED)")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--sac", default="{}",
                   help='SacConfig overrides as JSON, e.g. \'{"hidden": [256, 256], "batch_size": 64}\'')


def run_from_args(args) -> int:
    try:
        overrides = json.loads(args.sac)
    except json.JSONDecodeError as e:
        raise SystemExit(f"--sac: not a JSON object: {e}")
    if not isinstance(overrides, dict):
        raise SystemExit(f"--sac: expected a JSON object, got {args.sac!r}")
    cfg = RunConfig(task=args.task, encoder=args.encoder, steps=args.steps, seed=args.seed,
                    eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                    log_every=args.log_every, checkpoint_every=args.checkpoint_every, sac=overrides)
    out = Path(args.out or f"runs/sac-{args.task}-{args.encoder}-s{args.seed}")
    try:
        summary = train(cfg, out, resume=args.resume)
    except NotImplementedError as e:
        raise SystemExit(str(e))
    print(f"done: {out}/log.jsonl, {out}/curve.png; last eval: success "
          f"{summary.get('success_rate', float('nan')):.2f}, return {summary.get('mean_return', float('nan')):.1f}")
    return 0
