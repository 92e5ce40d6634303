"""Collecting multi-view datasets from Meta-World (``snerl collect``).

Every episode is determined by ``(seed, episode)`` alone: its environment seed and its action
RNG are drawn from ``numpy.random.SeedSequence([seed, episode])``, so a resumed collection
writes bitwise the same shards as an uninterrupted one, and episodes can be collected in any
order. Each episode is one shard, written atomically; episodes already listed in meta.json are
skipped, never rewritten.

Policies (per episode e):
  random            uniform actions in [-1, 1]^4
  expert            Meta-World's scripted policy for the task
  mixed             expert for even e, random for odd e (half each, the paper's default)
  expert-perturbed  all episodes start from the same initial state (that of episode 0);
                    episode 0 follows the expert for all its steps, episode e > 0 follows the
                    expert up to a branch step b_e drawn uniformly in [0, steps) and takes
                    random actions from there on

``expert_noise`` (default 0) adds Gaussian noise of that standard deviation to every expert
action (before clipping): on tasks whose initial state is fixed (window-open) the scripted
policy is deterministic, so without noise every expert episode of a dataset is the same.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from snerl.errors import InputError

POLICIES = ("random", "expert", "mixed", "expert-perturbed")


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """The RNG of one episode, a pure function of (seed, episode)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(episode)]))


def episode_env_seed(seed: int, episode: int) -> int:
    """Meta-World's reset seed for one episode (object and goal placement)."""
    return int(episode_rng(seed, episode).integers(0, 2**31 - 1))


def expert_policy(env_id: str):
    """Meta-World's scripted policy for ``env_id`` (e.g. SawyerWindowOpenV3Policy)."""
    from metaworld.policies import ENV_POLICY_MAP

    if env_id not in ENV_POLICY_MAP:
        raise InputError(f"no scripted expert policy for {env_id}")
    return ENV_POLICY_MAP[env_id]()


class _Plan:
    """Which action to take at each step of one episode."""

    def __init__(self, policy: str, seed: int, episode: int, steps: int, expert, expert_noise: float = 0.0):
        self.rng = episode_rng(seed, episode)
        self.env_seed = int(self.rng.integers(0, 2**31 - 1))
        self.expert, self.expert_noise = expert, float(expert_noise)
        if policy == "mixed":
            policy = "expert" if episode % 2 == 0 else "random"
        if policy == "expert-perturbed":
            self.env_seed = episode_env_seed(seed, 0)  # one shared initial state
            self.branch = steps if episode == 0 else int(self.rng.integers(0, steps))
        else:
            self.branch = steps if policy == "expert" else 0

    def action(self, step: int, state: np.ndarray) -> np.ndarray:
        if step < self.branch:
            a = self.expert.get_action(state)
            if self.expert_noise > 0:
                a = a + self.rng.normal(0.0, self.expert_noise, size=4)
        else:
            a = self.rng.uniform(-1.0, 1.0, size=4)
        return np.clip(np.asarray(a, dtype=np.float32), -1.0, 1.0)


def run_episode(env, plan: _Plan, episode: int, steps: int) -> dict[str, np.ndarray]:
    """Roll out one episode; returns its shard tensors (n = steps scenes)."""
    obs, _ = env.reset(seed=plan.env_seed)
    rec = {k: [] for k in ("rgb", "semantic", "cam_to_world", "intrinsics", "state",
                           "action", "reward", "success")}
    for t in range(steps):
        action = plan.action(t, env.last_state)
        for k in ("rgb", "semantic", "cam_to_world", "intrinsics", "state"):
            rec[k].append(obs[k])
        obs, reward, terminated, truncated, info = env.step(action)
        rec["action"].append(action)
        rec["reward"].append(np.float32(reward))
        rec["success"].append(np.uint8(bool(info.get("success", 0))))
        if (terminated or truncated) and t + 1 < steps:
            raise RuntimeError(f"{env.env_id}: episode ended after {t + 1} of {steps} steps; "
                               f"use --steps <= {env.max_episode_steps}")
    out = {k: np.stack(v) for k, v in rec.items()}
    out["episode"] = np.full(steps, episode, dtype=np.int32)
    out["step"] = np.arange(steps, dtype=np.int32)
    return out


def dataset_meta(env, policy: str, seed: int, episodes: int, steps: int, expert_noise: float = 0.0) -> dict:
    """meta.json fields (all but shards) for a collection with ``env``."""
    from snerl.envs import SCENE_BOUNDS, package_versions

    return {
        "task": env.task, "env_id": env.env_id, "versions": package_versions(),
        "image_size": [env.height, env.width], "num_views": env.num_views,
        "cameras": env.camera_layout(), "has_semantic": True, "classes": list(env.classes),
        "near": env.near, "far": env.far, "scene_bounds": SCENE_BOUNDS,
        "white_background": env.white_background, "policy": policy, "seed": int(seed),
        **({"expert_noise": float(expert_noise)} if expert_noise else {}),
        "episodes": int(episodes), "steps_per_episode": int(steps),
        "action_repeat": env.action_repeat,
        "state_dim": int(env.observation_space["state"].shape[0]),
        "action_dim": int(env.action_space.shape[0]), "features": None,
    }


def collect(task: str, out, episodes: int = 120, steps: int = 120, policy: str = "mixed",
            seed: int = 0, cameras=None, image_size=128, action_repeat: int = 1,
            white_background: bool = True, progress: bool = True,
            on_episode: Callable[[int, dict], None] | None = None, expert_noise: float = 0.0) -> dict:
    """Collect (or resume) a dataset in ``out``. Returns a summary with the measured speed.

    ``on_episode(episode, shard_entry)`` is called after each shard is durably written.
    """
    from snerl.envs import make_env
    from snerl.store import DatasetWriter

    # Meta-World's scripted policies warn on every run that their gains exceed [-1, 1];
    # actions are clipped anyway.
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
    if policy not in POLICIES:
        raise InputError(f"policy: expected one of {POLICIES}, got {policy!r}")
    if not expert_noise >= 0:
        raise InputError(f"expert_noise: expected a standard deviation >= 0, got {expert_noise}")
    if episodes < 1 or steps < 1:
        raise InputError(f"episodes and steps must be >= 1, got {episodes}, {steps}")
    env = make_env(task, cameras=cameras, image_size=image_size, action_repeat=action_repeat,
                   white_background=white_background, seed=seed)
    try:
        if steps > env.max_episode_steps:
            raise InputError(f"steps: {env.env_id} episodes last at most "
                             f"{env.max_episode_steps} steps, got {steps}")
        writer = DatasetWriter(out, dataset_meta(env, policy, seed, episodes, steps, expert_noise))
        todo = [e for e in range(episodes) if e not in writer.done()]
        expert = expert_policy(env.env_id) if policy != "random" else None
        plan = lambda e: _Plan(policy, seed, e, steps, expert, expert_noise)  # noqa: E731
        return _collect_loop(env, writer, todo, episodes, steps, plan, progress, on_episode)
    finally:
        env.close()


def _collect_loop(env, writer, todo, episodes, steps, plan, progress, on_episode) -> dict:
    bar = _progress(episodes * steps, (episodes - len(todo)) * steps, env.task, progress)
    start = time.perf_counter()
    try:
        for e in todo:
            arrays = run_episode(env, plan(e), e, steps)
            entry = writer.write_episode(e, arrays)
            bar.update(steps)
            if on_episode is not None:
                on_episode(e, entry)
    finally:
        bar.close()
    elapsed = time.perf_counter() - start
    scenes = len(todo) * steps
    return {"out": str(writer.root), "episodes_written": len(todo),
            "episodes_total": len(writer.done()), "scenes": scenes, "seconds": elapsed,
            "scenes_per_second": scenes / elapsed if elapsed > 0 else float("nan")}


def _progress(total: int, initial: int, task: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="scene", desc=f"collect {task}",
                disable=not enabled, file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


__all__ = ["collect", "POLICIES", "episode_rng", "episode_env_seed", "run_episode",
           "dataset_meta", "expert_policy", "Path"]
