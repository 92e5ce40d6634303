"""The machine a measurement comes from: CPU model, vector unit, cores and memory.

Speed figures and run logs name it because long runs move between machines (every run
resumes), and machines of one core count still differ: faer picks its GEMM kernels and
their blocking by the CPU (vector unit, AVX-512 or AVX2, and caches), which set the speed of
an update and may change the rounding of its sums. A seed fixes a run on one kind of
machine (docs/decisions.md, "Determinism").
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

# The widest vector unit faer's kernels use, widest first: the /proc/cpuinfo flag and its name.
_VECTOR_UNITS = (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("asimd", "NEON"))


def _cpuinfo() -> dict[str, str]:
    """The first processor's ``key: value`` lines of /proc/cpuinfo (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    info = {}
    for line in text.split("\n\n", 1)[0].splitlines():
        key, sep, value = line.partition(":")
        if sep:
            info[key.strip()] = value.strip()
    return info


def memory_bytes() -> int | None:
    """Bytes of physical memory, or None where the platform does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _memory_gb() -> float | None:
    total = memory_bytes()
    return None if total is None else round(total / 1024**3, 1)


def describe() -> dict:
    """``{"cpu": "AMD EPYC", "vector": "AVX2", "cores": 2, "memory_gb": 23.5, "arch": "x86_64"}``:
    this machine, as a run log records it (``vector`` is the widest unit the CPU reports)."""
    info = _cpuinfo()
    flags = set((info.get("flags") or info.get("Features") or "").split())
    vector = next((name for flag, name in _VECTOR_UNITS if flag in flags), None)
    return {"cpu": info.get("model name") or platform.processor() or "unknown CPU", "vector": vector,
            "cores": os.cpu_count(), "memory_gb": _memory_gb(), "arch": platform.machine()}


def label(machine: dict | None = None) -> str:
    """``AMD EPYC (AVX2), 2 cores, 23.5 GB``: ``machine`` (a :func:`describe` dict; this
    machine when None) in a line."""
    m = machine or describe()
    unit = f" ({m['vector']})" if m.get("vector") else ""
    memory = f", {m['memory_gb']} GB" if m.get("memory_gb") else ""
    return f"{m['cpu']}{unit}, {m['cores']} cores{memory}"


def log_entry(step: int) -> dict:
    """The line a run's ``log.jsonl`` gets each time the run starts or resumes at ``step``:
    the machine that runs it from ``step`` on (until the log's next machine line)."""
    return {"type": "machine", "step": step, "machine": describe()}


def runs_caption(logs: list[list[dict]]) -> str:
    """The caption of a figure drawn from the run logs ``logs`` (each a log's rows): every
    machine their machine lines name, once, and how many runs name none."""
    names, unnamed = [], 0
    for rows in logs:
        named = [label(r["machine"]) for r in rows if r.get("type") == "machine"]
        unnamed += not named
        names += [n for n in dict.fromkeys(named) if n not in names]
    caption = "runs measured on " + "; ".join(names) if names else "runs measured on unrecorded machines"
    if names and unnamed:
        caption += f" ({unnamed} of {len(logs)} runs name no machine)"
    return caption
