"""Downstream RL: SAC on a Meta-World task with the state or (later) SNeRL encoder.

Writes the run directory (default runs/sac-TASK-ENCODER-sSEED/): log.jsonl (train and eval
lines), curve.png (success rate and mean return against env steps), the latest checkpoint
and run.json. --resume continues an interrupted run exactly. Same options as
`snerl train-sac`; see docs/sac.md.

    .venv/bin/python recipes/train_sac.py --task window-open --encoder state --steps 20000 --seed 0
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

from snerl import _snerl  # noqa: E402,F401  (the engine: fails early if the extension is missing)
from snerl import rl  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    rl.add_arguments(p)
    return rl.run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
