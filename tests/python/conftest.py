"""Shared setup for the Python tests: headless MuJoCo and the in-tree package."""

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
_PKG = Path(__file__).resolve().parents[2] / "scripting" / "python"
if str(_PKG) not in sys.path:
    sys.path.insert(0, str(_PKG))
