"""SAC with TorchRL's ``SACLoss`` on a snerl environment: the registered gymnasium task
through TorchRL's ``GymWrapper``, frames stacked by TorchRL's ``CatFrames``, and either
Meta-World's state (``--observation state``) or the z of a frozen SNeRL encoder
(``--observation z --encoder CKPT``, through :class:`snerl.torchrl.SNeRLTransform`).

The settings are snerl's SAC defaults, the paper's (docs/sac.md: hidden 1024 x 2, batch 128,
actor and critic Adam at 1e-3, temperature Adam at 1e-4 with beta1 0.5, initial temperature
0.1, target entropy -|A|, gamma 0.99, tau 0.01, actor, temperature and target updates every
second update, 1,000 random steps, replay 100,000, frame stack 2, log-std in [-10, 2]); the budget flags
default to those of the transfer study's state run (docs/results.md), so the two curves
compare step for step:

    .venv/bin/python recipes/torchrl_sac.py --out runs/torchrl-sac
    .venv/bin/python recipes/torchrl_sac.py --out runs/torchrl-sac --stage figure \\
        --compare runs/window-open/rl/window-open/state-s0/log.jsonl --figure docs/figures/torchrl_vs_snerl_sac.png

Writes ``OUT/log.jsonl`` (snerl's run-log format: train and eval lines), ``OUT/curve.png``
and ``OUT/checkpoint.pt`` (every ``--checkpoint-every`` steps, at an episode boundary;
rerunning the command resumes from it). Needs the extra ``torchrl``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

# Hyperparameters: snerl's SacConfig defaults (docs/sac.md), with their sources there.
HIDDEN = 1024
BATCH = 128
ACTOR_LR, CRITIC_LR, ALPHA_LR, ALPHA_BETA1 = 1e-3, 1e-3, 1e-4, 0.5
INIT_TEMPERATURE = 0.1
GAMMA, TAU = 0.99, 0.01
ACTOR_UPDATE_EVERY = TARGET_UPDATE_EVERY = 2
INITIAL_RANDOM_STEPS = 1000
REPLAY_CAPACITY = 100_000
FRAME_STACK = 2
LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/torchrl-sac")
    p.add_argument("--task", default="window-open")
    p.add_argument("--observation", choices=["state", "z"], default="state")
    p.add_argument("--encoder", help="--observation z: a snerl pretraining checkpoint (frozen)")
    p.add_argument("--image-size", type=int, default=128, help="--observation z: the rendered views' size")
    p.add_argument("--steps", type=int, default=20_000, help="agent steps")
    p.add_argument("--action-repeat", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=2_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--log-every", type=int, default=1_000)
    p.add_argument("--checkpoint-every", type=int, default=2_000)
    p.add_argument("--hidden", type=int, default=HIDDEN)
    p.add_argument("--batch-size", type=int, default=BATCH)
    p.add_argument("--initial-random-steps", type=int, default=INITIAL_RANDOM_STEPS)
    p.add_argument("--replay-capacity", type=int, default=REPLAY_CAPACITY)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--stage", choices=["train", "figure"], default="train")
    p.add_argument("--compare", help="figure: a snerl train-sac log.jsonl to draw beside this run")
    p.add_argument("--figure", help="figure: where to write it (default OUT/comparison.png)")
    args = p.parse_args(argv)
    if args.observation == "z" and not args.encoder:
        p.error("--observation z needs --encoder CKPT")
    return args


def obs_key(args) -> str:
    """Where the observation lies in the TensorDict: GymWrapper names a lone ``state`` entry
    ``observation``; SNeRLTransform writes ``z``."""
    return "z" if args.observation == "z" else "observation"


def make_env(args, seed: int):
    """The task through TorchRL: GymWrapper on ``snerl/TASK-v0``, ``success`` read from the
    info, the observation (the state, or z) stacked in place by CatFrames."""
    import gymnasium
    import snerl.envs  # noqa: F401  (registers snerl/TASK-v0)
    from torchrl.envs import CatFrames, Compose, GymWrapper, TransformedEnv
    from torchrl.envs.gym_like import default_info_dict_reader

    pixels = args.observation == "z"
    gym_env = gymnasium.make(f"snerl/{args.task}-v0", pixels=pixels, action_repeat=args.action_repeat,
                             seed=seed, image_size=args.image_size)
    env = GymWrapper(gym_env)

    class SuccessReader(default_info_dict_reader):
        """Meta-World's info holds Python floats; TorchRL's reader takes arrays."""

        def __call__(self, info_dict, tensordict):
            return super().__call__({"success": np.float32(info_dict.get("success", 0.0))}, tensordict)

    env.set_info_dict_reader(SuccessReader(["success"]))
    transforms = []
    if pixels:
        from snerl.torchrl import SNeRLTransform

        transforms.append(SNeRLTransform(args.encoder))
    transforms.append(CatFrames(N=FRAME_STACK, dim=-1, in_keys=[obs_key(args)]))
    return TransformedEnv(env, Compose(*transforms))


def orthogonal_init(module):
    """The reference's ``weight_init``: orthogonal weights, zero biases."""
    import torch

    for m in module.modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.orthogonal_(m.weight)
            torch.nn.init.zeros_(m.bias)


def make_loss(env, key: str, hidden: int):
    """Actor (tanh-Gaussian, the reference's log-std squashing), twin critics and
    ``SACLoss`` with a TD(0) target."""
    import torch
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import SACLoss, ValueEstimators

    obs_dim = env.observation_spec[key].shape[-1]
    a = env.action_spec.shape[-1]

    class GaussianParams(torch.nn.Module):
        """[mu, x] -> (loc mu, scale exp(min + (max - min) (tanh(x) + 1) / 2))."""

        def forward(self, out):
            mu, x = out.chunk(2, dim=-1)
            log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(x) + 1)
            return mu, log_std.exp()

    trunk = MLP(in_features=obs_dim, out_features=2 * a, num_cells=[hidden, hidden],
                activation_class=torch.nn.ReLU)
    orthogonal_init(trunk)
    actor = ProbabilisticActor(
        TensorDictModule(torch.nn.Sequential(trunk, GaussianParams()), in_keys=[key],
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False}, return_log_prob=False)
    q = MLP(in_features=obs_dim + a, out_features=1, num_cells=[hidden, hidden], activation_class=torch.nn.ReLU)
    orthogonal_init(q)
    critic = ValueOperator(q, in_keys=[key, "action"])
    loss = SACLoss(actor, critic, num_qvalue_nets=2, loss_function="l2", alpha_init=INIT_TEMPERATURE,
                   target_entropy=-float(a), delay_qvalue=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    return actor, loss


class Run:
    """Networks, optimisers, replay, counters: what a checkpoint holds."""

    def __init__(self, args):
        import torch
        from torchrl.data import LazyTensorStorage, ReplayBuffer
        from torchrl.objectives import SoftUpdate

        torch.manual_seed(args.seed)
        self.env = make_env(args, args.seed)
        self.env.set_seed(args.seed)
        self.actor, self.loss = make_loss(self.env, obs_key(args), args.hidden)
        self.target = SoftUpdate(self.loss, tau=TAU)
        self.actor_opt = torch.optim.Adam(self.loss.actor_network_params.flatten_keys().values(), lr=ACTOR_LR)
        self.critic_opt = torch.optim.Adam(self.loss.qvalue_network_params.flatten_keys().values(), lr=CRITIC_LR)
        self.alpha_opt = torch.optim.Adam([self.loss.log_alpha], lr=ALPHA_LR, betas=(ALPHA_BETA1, 0.999))
        self.replay = ReplayBuffer(storage=LazyTensorStorage(args.replay_capacity), batch_size=args.batch_size)
        self.state = {"step": 0, "episode": 0, "updates": 0, "last_eval": -1, "last_checkpoint": -1}

    def update(self) -> dict:
        """One SAC update: the critic step every time; the actor and temperature steps and the
        target update every second update (the reference's schedule)."""
        batch = self.replay.sample()
        out = self.loss(batch)
        actor_turn = self.state["updates"] % ACTOR_UPDATE_EVERY == 0
        total = out["loss_qvalue"] + (out["loss_actor"] + out["loss_alpha"] if actor_turn else 0.0)
        opts = [self.critic_opt] + ([self.actor_opt, self.alpha_opt] if actor_turn else [])
        for o in opts:
            o.zero_grad()
        total.backward()
        for o in opts:
            o.step()
        if self.state["updates"] % TARGET_UPDATE_EVERY == 0:
            self.target.step()
        self.state["updates"] += 1
        return {"critic_loss": float(out["loss_qvalue"].detach()), "actor_loss": float(out["loss_actor"].detach()),
                "alpha": float(out["alpha"].detach())}

    def save(self, path: Path) -> None:
        import torch

        blob = {"loss": self.loss.state_dict(), "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict(), "alpha_opt": self.alpha_opt.state_dict(),
                "replay": self.replay.state_dict(), "state": self.state, "torch_rng": torch.get_rng_state()}
        tmp = path.with_suffix(".tmp")
        torch.save(blob, tmp)
        os.replace(tmp, path)

    def load(self, path: Path) -> None:
        import torch

        blob = torch.load(path, weights_only=False)
        self.loss.load_state_dict(blob["loss"])
        for name in ("actor_opt", "critic_opt", "alpha_opt"):
            getattr(self, name).load_state_dict(blob[name])
        self.replay.load_state_dict(blob["replay"])
        self.state = blob["state"]
        torch.set_rng_state(blob["torch_rng"])


def evaluate(run: Run, args, env) -> dict:
    """Deterministic episodes (the policy's mean), seeded as ``snerl train-sac`` seeds its own:
    success at the episode's last step, mean return."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    successes, returns = [], []
    for i in range(args.eval_episodes):
        env.set_seed(10**9 + args.seed * 1_000 + i)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(10**6, run.actor, break_when_any_done=True)
        returns.append(float(td["next", "reward"].sum()))
        successes.append(float(td["next", "success"][-1]))
    return {"success_rate": float(np.mean(successes)), "mean_return": float(np.mean(returns))}


def train(args) -> None:
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    torch.set_num_threads(args.threads)
    from snerl import machine, runlog

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path, ckpt = out / "log.jsonl", out / "checkpoint.pt"
    run = Run(args)
    if ckpt.exists():
        run.load(ckpt)
        print(f"resumed at step {run.state['step']}", flush=True)
        # Lines past the checkpoint are written again.
        runlog.truncate_after(log_path, run.state["step"])
    elif log_path.exists():
        log_path.unlink()
    eval_env = make_env(args, args.seed + 1)

    def log(entry):
        with open(log_path, "a") as f:
            f.write(json.dumps(entry) + "\n")

    log(machine.log_entry(run.state["step"]))

    def due(every, last):
        return last < 0 or run.state["step"] // every > last // every

    window = {"t": time.perf_counter(), "steps": 0, "metrics": {}}
    while True:
        s = run.state
        if due(args.eval_every, s["last_eval"]) or s["step"] >= args.steps:
            t0 = time.perf_counter()
            result = evaluate(run, args, eval_env)
            s["last_eval"] = s["step"]
            log({"type": "eval", "step": s["step"], "episode": s["episode"], **result,
                 "eval_seconds": round(time.perf_counter() - t0, 2)})
            print(f"[eval] step {s['step']}: success {result['success_rate']:.2f}, "
                  f"return {result['mean_return']:.1f}", flush=True)
            plot([(log_path, "TorchRL SACLoss")], out / "curve.png", f"TorchRL SAC {args.task} ({args.observation})")
            window["t"] += time.perf_counter() - t0
        if s["step"] >= args.steps:
            run.save(ckpt)
            break
        if due(args.checkpoint_every, s["last_checkpoint"]) and s["step"] > 0:
            s["last_checkpoint"] = s["step"]
            run.save(ckpt)
        td = run.env.reset()
        while True:
            if s["step"] < args.initial_random_steps:
                td = run.env.rand_action(td)
            else:
                with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                    td = run.actor(td)
                for key, v in run.update().items():
                    window["metrics"].setdefault(key, []).append(v)
            td = run.env.step(td)
            run.replay.add(td.exclude("loc", "scale").clone())
            s["step"] += 1
            window["steps"] += 1
            done = bool(td["next", "done"])
            if s["step"] % args.log_every == 0:
                dt = time.perf_counter() - window["t"]
                rate = window["steps"] / dt
                log({"type": "train", "step": s["step"], "episode": s["episode"], "env_steps_per_s": round(rate, 2),
                     **{k: float(np.mean(v)) for k, v in window["metrics"].items()}})
                eta = (args.steps - s["step"]) / max(rate, 1e-9) / 60
                print(f"step {s['step']}/{args.steps}: {rate:.1f} steps/s, ETA {eta:.0f} min (evaluations not "
                      "included)", flush=True)
                window = {"t": time.perf_counter(), "steps": 0, "metrics": {}}
            td = step_mdp(td)
            if done:
                break
        s["episode"] += 1
    print(f"done: {log_path}, {out / 'curve.png'}", flush=True)


def plot(runs: list[tuple[Path, str]], png: Path, title: str) -> None:
    """Success rate and mean return against agent steps, one line per (log, label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from snerl import machine, runlog
    from snerl.figures import save_figure

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    logs = [runlog.read(path) for path, _ in runs]
    for log, (_, label) in zip(logs, runs):
        evals = runlog.evaluations(log)
        steps = [e["step"] for e in evals]
        a1.plot(steps, [e["success_rate"] for e in evals], marker="o", label=label)
        a2.plot(steps, [e["mean_return"] for e in evals], marker="o", label=label)
    a1.set(xlabel="agent steps", ylabel="success rate", ylim=(-0.05, 1.05), title=title)
    a2.set(xlabel="agent steps", ylabel="mean return")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend()
    save_figure(fig, png, machine=machine.runs_caption(logs))


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.stage == "figure":
        runs = [(Path(args.out) / "log.jsonl", "TorchRL SACLoss")]
        if args.compare:
            runs.append((Path(args.compare), "snerl SAC (Rust)"))
        png = Path(args.figure or Path(args.out) / "comparison.png")
        plot(runs, png, f"SAC on {args.task} ({args.observation})")
        print(f"wrote {png}")
        return 0
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
