"""Shared setup for the Python tests: headless MuJoCo and the in-tree package."""

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
_PKG = Path(__file__).resolve().parents[2] / "scripting" / "python"
if str(_PKG) not in sys.path:
    sys.path.insert(0, str(_PKG))


# CI runs every test: with SNERL_FAIL_ON_SKIP=1 (set by tests/run_all.sh) a skipped test —
# a missing extra, an extension built without a component, a plugin not built — fails the
# run instead of passing silently.
_skipped: list[str] = []


def pytest_runtest_logreport(report):
    if report.skipped:
        _skipped.append(report.nodeid)


def pytest_collectreport(report):
    if report.skipped:
        _skipped.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("SNERL_FAIL_ON_SKIP") == "1" and _skipped:
        print(f"\nSNERL_FAIL_ON_SKIP: {len(_skipped)} skipped test(s) count as failures:")
        for nodeid in _skipped:
            print(f"  {nodeid}")
        session.exitstatus = 1
