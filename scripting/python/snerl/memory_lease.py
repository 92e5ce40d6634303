"""A machine's memory shared by the runs on it: a run whose replay buffer is large holds a
lease on its size for as long as it trains, and a run whose lease would take the leased total
past the machine's budget waits until enough is released.

The replay buffer is most of a pixel run's memory (a ``reference``-mode replay of 20,000
frames with cached convolution features takes 11.4 GB) and it grows as the run goes, so two
runs that each fit at start can together exhaust the memory hours later. The agent's own
check (a capacity that does not fit in the memory available now is refused) cannot see the
other runs' future growth; the leases can. Ray schedules CPUs, and two commands on one
directory schedule nothing, so the leases live on the machine itself, one file per holder in
:func:`lease_dir`; a lease whose process is gone (or a zombie) is ignored and removed.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
import uuid
from pathlib import Path

from snerl import machine
from snerl.errors import InputError

# What the agents keep free of their replay budgets (plugins/sac/src/replay_memory.rs): the
# networks, a checkpoint being written, the simulator and the interpreter live there.
RESERVE_BYTES = 4_000_000_000
POLL_SECONDS = 30.0  # how often a waiting run looks again


def lease_dir() -> Path:
    """Where this machine's leases are (``$SNERL_LEASE_DIR``, else a folder in /tmp)."""
    return Path(os.environ.get("SNERL_LEASE_DIR", "/tmp/snerl-memory-leases"))


def physical_memory() -> int:
    """Bytes of memory this machine gives this process: its physical memory, or the cgroup's
    limit (a container's ``memory.max``) when that is lower."""
    total = machine.memory_bytes()
    if total is None:
        raise InputError("os.sysconf: SC_PHYS_PAGES: not available; expected the machine's memory in pages")
    limit = Path("/sys/fs/cgroup/memory.max")
    text = limit.read_text().strip() if limit.exists() else "max"
    return min(total, int(text)) if text.isdigit() else total


def default_budget() -> int:
    """The bytes all leases together may hold: the machine's memory less the reserve."""
    return physical_memory() - RESERVE_BYTES


_pause = time.sleep  # between looks (a test sees the wait through it)


def _started(pid: int) -> str | None:
    """When process ``pid`` started (``/proc/PID/stat``'s start time, in clock ticks since
    boot), or None when it is gone or a zombie: with the pid it names one process, so a pid
    the system has given to another process since is not taken for the holder."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
    state, start = fields[0], fields[19]
    return None if state in ("Z", "X") else start


def held(directory: Path) -> list[dict]:
    """The leases held now by live processes (those of dead ones are removed)."""
    leases = []
    for f in sorted(directory.glob("*.json")):
        try:
            lease = json.loads(f.read_text())
        except (OSError, ValueError):
            continue  # being written or removed
        started = _started(int(lease["pid"]))
        if started is not None and started == lease.get("started"):
            leases.append(lease)
        else:
            f.unlink(missing_ok=True)
    return leases


@contextlib.contextmanager
def _locked(directory: Path):
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _try_take(directory: Path, name: str, nbytes: int, what: str, budget: int) -> list[dict] | None:
    """Writes the lease if it fits beside the others (or nothing else is held: a run bigger
    than the budget alone is the agent's check's to refuse); else returns the holders."""
    with _locked(directory):
        others = held(directory)
        if others and sum(o["bytes"] for o in others) + nbytes > budget:
            return others
        lease = {"pid": os.getpid(), "started": _started(os.getpid()), "bytes": nbytes, "what": what,
                 "since": time.time()}
        (directory / f"{name}.json").write_text(json.dumps(lease))
        return None


@contextlib.contextmanager
def lease(nbytes: int, what: str, budget: int | None = None, poll_seconds: float | None = None, say=print):
    """Holds ``nbytes`` of the machine's memory for the ``with`` block, for ``what`` (a run's
    name, shown to the runs that wait for it). While the leases of other live processes leave
    less than that of ``budget`` (default: :func:`default_budget`) it waits, looking again
    every ``poll_seconds`` and saying once for whom it waits."""
    if nbytes <= 0:  # nothing to hold (a run without a replay of frames)
        yield
        return
    poll_seconds = POLL_SECONDS if poll_seconds is None else poll_seconds
    directory = lease_dir()
    budget = default_budget() if budget is None else budget
    name = f"{os.getpid()}-{uuid.uuid4().hex}"
    try:
        waited = False
        while (others := _try_take(directory, name, nbytes, what, budget)) is not None:
            if not waited:
                holders = "; ".join(f"{o['what']} ({o['bytes'] / 1e9:.1f} GB)" for o in others)
                say(f"[memory] {what} needs {nbytes / 1e9:.1f} GB of this machine's {budget / 1e9:.1f} GB for its "
                    f"replay; waiting for {holders}", flush=True)
                waited = True
            _pause(poll_seconds)
        if waited:
            say(f"[memory] {what}: {nbytes / 1e9:.1f} GB fit beside the other leases now; starting", flush=True)
        yield
    finally:
        (directory / f"{name}.json").unlink(missing_ok=True)
