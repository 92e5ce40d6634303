"""Pretrain NeRF-RL (the RGB-only baseline): SNeRL's pipeline minus the plugins — the same
encoder, trunk and RGB head, no semantic / feature heads, no self-predictive loss.

    .venv/bin/python recipes/pretrain_nerf_rl.py DATASET --out runs/nerf_rl [--steps 100000] [--resume]
"""

from __future__ import annotations

import sys

from snerl.cli import main

if __name__ == "__main__":
    sys.exit(main(["pretrain", "--nerf-rl", *sys.argv[1:]]))
