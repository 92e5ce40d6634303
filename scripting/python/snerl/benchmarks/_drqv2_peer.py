"""DrQ-v2's update written in PyTorch the way the authors' ``drqv2.py`` writes it, the peer of
the DrQ-v2 row of ``snerl bench sac``: random shift by ``grid_sample`` on replicate-padded
frames, the encoder on ``obs / 255 - 0.5`` (4 convolutions, the first stride 2), the critic
and encoder stepped on the TD loss of both Q heads, the actor stepped on ``-min(Q1, Q2)``
with the encoder output detached, then the Polyak update of the target critic. Random
batches: the cost does not depend on the values. Sizes come from the Rust agent's
``DrqV2Config`` (JSON), so both sides time the same update. Needs torch (the ``torch`` extra).

Worker (a fresh process, so that its threads and memory are its own):
``python -m snerl.benchmarks._drqv2_peer --worker torch --config JSON --updates N --threads T``
prints ``{"updates_per_s": ...}`` (:func:`snerl.benchmarks._peer.run_worker` starts it).
"""

from __future__ import annotations

import argparse
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def _encoder(channels: int, filters: int) -> nn.Sequential:
    layers = [nn.Conv2d(channels, filters, 3, stride=2), nn.ReLU()]
    for _ in range(3):
        layers += [nn.Conv2d(filters, filters, 3, stride=1), nn.ReLU()]
    return nn.Sequential(*layers, nn.Flatten())


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def _trunk(repr_dim: int, feature_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


class Actor(nn.Module):
    def __init__(self, repr_dim: int, cfg: dict):
        super().__init__()
        self.trunk = _trunk(repr_dim, cfg["feature_dim"])
        self.policy = _mlp([cfg["feature_dim"], *cfg["hidden"], cfg["action_dim"]])

    def forward(self, h: torch.Tensor, std: float, clip: float) -> torch.Tensor:
        mu = torch.tanh(self.policy(self.trunk(h)))
        noise = (torch.randn_like(mu) * std).clamp(-clip, clip)
        return (mu + noise).clamp(-1.0, 1.0)


class Critic(nn.Module):
    def __init__(self, repr_dim: int, cfg: dict):
        super().__init__()
        self.trunk = _trunk(repr_dim, cfg["feature_dim"])
        sizes = [cfg["feature_dim"] + cfg["action_dim"], *cfg["hidden"], 1]
        self.q1, self.q2 = _mlp(sizes), _mlp(sizes)

    def forward(self, h: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.trunk(h), action], dim=-1)
        return self.q1(x), self.q2(x)


def random_shift(x: torch.Tensor, pad: int) -> torch.Tensor:
    """drqv2.py's ``RandomShiftsAug``: replicate padding, then an integer shift of up to
    ``pad`` pixels per image, sampled bilinearly on the shifted grid."""
    n, _, h, w = x.shape
    x = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    eps = 1.0 / (h + 2 * pad)
    arange = torch.linspace(-1.0 + eps, 1.0 - eps, h + 2 * pad)[:h]
    arange = arange.unsqueeze(0).repeat(h, 1).unsqueeze(2)
    base = torch.cat([arange, arange.transpose(1, 0)], dim=2).unsqueeze(0).repeat(n, 1, 1, 1)
    shift = torch.randint(0, 2 * pad + 1, (n, 1, 1, 2)).float() * 2.0 / (h + 2 * pad)
    return F.grid_sample(x, base + shift, padding_mode="zeros", align_corners=False)


class DrqV2Update:
    """One DrQ-v2 agent at the sizes of a ``DrqV2Config`` and a random batch; ``step()`` is
    one update (the ``std`` of the exploration noise fixed at its schedule's start)."""

    def __init__(self, cfg: dict, seed: int = 0):
        torch.manual_seed(seed)
        h, w = cfg["image_size"]
        channels = 3 * cfg["frame_stack"] * cfg["views"]
        self.cfg, self.pad = cfg, cfg["shift_pad"]
        self.std, self.clip = cfg["std_schedule"]["init"], cfg["std_clip"]
        self.encoder = _encoder(channels, cfg["filters"])
        repr_dim = self.encoder(torch.zeros(1, channels, h, w)).shape[1]
        self.actor, self.critic = Actor(repr_dim, cfg), Critic(repr_dim, cfg)
        self.critic_target = Critic(repr_dim, cfg)
        self.critic_target.load_state_dict(self.critic.state_dict())
        lr = cfg["lr"]
        self.encoder_opt = torch.optim.Adam(self.encoder.parameters(), lr=lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        b, a = cfg["batch_size"], cfg["action_dim"]
        self.obs = torch.randint(0, 256, (b, channels, h, w)).float()
        self.next_obs = torch.randint(0, 256, (b, channels, h, w)).float()
        self.action = torch.rand(b, a) * 2 - 1
        self.reward = torch.rand(b, 1)
        self.discount = torch.full((b, 1), cfg["discount"] ** cfg["n_step"])

    def _encode(self, frames: torch.Tensor) -> torch.Tensor:
        return self.encoder(random_shift(frames, self.pad) / 255.0 - 0.5)

    def step(self) -> None:
        obs = self._encode(self.obs)
        with torch.no_grad():
            next_obs = self._encode(self.next_obs)
            next_action = self.actor(next_obs, self.std, self.clip)
            target_q1, target_q2 = self.critic_target(next_obs, next_action)
            target_q = self.reward + self.discount * torch.min(target_q1, target_q2)
        q1, q2 = self.critic(obs, self.action)
        critic_loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        self.encoder_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.encoder_opt.step()

        obs = obs.detach()
        q1, q2 = self.critic(obs, self.actor(obs, self.std, self.clip))
        actor_loss = -torch.min(q1, q2).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        tau = self.cfg["critic_target_tau"]
        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                tp.lerp_(p, tau)


def updates_per_s(cfg: dict, updates: int, threads: int) -> float:
    """Updates per second after one warm-up update, on ``threads`` threads."""
    torch.set_num_threads(threads)
    agent = DrqV2Update(cfg)
    agent.step()
    t0 = time.perf_counter()
    for _ in range(updates):
        agent.step()
    return updates / (time.perf_counter() - t0)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--worker", choices=["torch"], required=True)
    p.add_argument("--config", required=True, help="the Rust agent's DrqV2Config as JSON")
    p.add_argument("--updates", type=int, required=True)
    p.add_argument("--threads", type=int, required=True)
    a = p.parse_args()
    print(json.dumps({"updates_per_s": updates_per_s(json.loads(a.config), a.updates, a.threads)}))
