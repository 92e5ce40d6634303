"""A run's ``log.jsonl``: one JSON object a line, each with its ``step``.

A killed run may leave lines past its last checkpoint (and, killed mid-write, a torn last
line); a resumed run writes those steps again. :func:`truncate_after` removes them when a
run resumes, so the log holds each step once.
"""

from __future__ import annotations

import json
from pathlib import Path

from snerl.store.io import atomic_write_bytes


def read(path) -> list[dict]:
    """Every complete line of the log at ``path`` (none when it does not exist); a torn last
    line (a write cut by a kill) is left out."""
    p = Path(path)
    return _parse(p.read_text().splitlines()) if p.exists() else []


def evaluations(rows: list[dict]) -> list[dict]:
    """The evaluation lines (``"type": "eval"``) of a log's rows, in order."""
    return [e for e in rows if e.get("type") == "eval"]


def _parse(lines: list[str]) -> list[dict]:
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break  # torn by a kill
            raise
    return rows


def truncate_after(path, step: int) -> int:
    """Keeps the lines of the log at ``path`` whose ``step`` is at most ``step`` (the step a
    run resumes from), atomically; returns how many lines were dropped."""
    p = Path(path)
    if not p.exists():
        return 0
    lines = p.read_text().splitlines()
    kept = [r for r in _parse(lines) if r.get("step", 0) <= step]
    dropped = len(lines) - len(kept)
    if dropped:
        atomic_write_bytes(p, "".join(json.dumps(r) + "\n" for r in kept).encode())
    return dropped
