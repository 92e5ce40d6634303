"""What the benchmarks that compare with a peer share: timing a step, and running each side
in a fresh worker subprocess with the same threads and allocator policy (so each side's time
and peak memory are its own)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time


def torch_available() -> bool:
    """Whether the PyTorch peer can run (torch installed: the ``torch`` extra), without
    importing it."""
    import importlib.util

    return importlib.util.find_spec("torch") is not None


def time_steps(step, repeats: int) -> list[float]:
    """Runs ``step`` once to warm up (allocations, thread pools), then ``repeats`` times;
    returns each timed run in milliseconds."""
    step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def run_worker(module: str, which: str, argv: list[str], threads: int) -> dict | None:
    """Runs ``python -m module --worker which *argv`` and returns the JSON object its last
    output line holds (None, with the worker's stderr printed, if it failed).

    Both sides get ``threads`` threads and the same allocator policy: the extension keeps freed
    large blocks for reuse and never trims (snerl_core::alloc); glibc's tunables do the same
    for the peer (a trim threshold of -1 is the largest size: never reached)."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads),
               MALLOC_MMAP_THRESHOLD_=str(1 << 30), MALLOC_TRIM_THRESHOLD_="-1")
    cmd = [sys.executable, "-m", module, "--worker", which, *argv]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        print(f"{which}: worker failed:\n{proc.stderr.strip()}", file=sys.stderr)
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


def alternate(spawn, sides: list[str], rounds: int) -> dict[str, dict | None]:
    """Runs each side's worker ``rounds`` times, alternating (ours, torch, ours, torch, ...),
    so a burst of load on this shared machine hits both sides rather than one; returns per
    side the merged result: every round's lists (``times_ms``, ...) joined, the largest of
    each number (peak RSS) (None if a worker failed)."""
    merged: dict[str, dict | None] = {side: {} for side in sides}
    for _ in range(max(1, rounds)):
        for side in sides:
            if merged[side] is None:
                continue
            r = spawn(side)
            if r is None:
                merged[side] = None
                continue
            m = merged[side]
            for key, value in r.items():
                if isinstance(value, list):
                    m[key] = m.get(key, []) + value
                else:
                    m[key] = max(m.get(key, value), value) if isinstance(value, (int, float)) else value
    return merged


def finish(figures: dict, json_path: str | None) -> int:
    """Prints ``speedup vs torch: X.XX`` when both ``ours_ms`` and ``torch_ms`` were measured
    (stored as ``speedup_vs_torch``), and writes ``figures`` to ``json_path`` if given."""
    if "ours_ms" in figures and "torch_ms" in figures:
        figures["speedup_vs_torch"] = figures["torch_ms"] / figures["ours_ms"]
        print(f"speedup vs torch: {figures['speedup_vs_torch']:.2f}")
    if json_path:
        with open(json_path, "w") as f:
            json.dump(figures, f, indent=2)
    return 0
