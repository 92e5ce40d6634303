"""snerl.memory_lease: runs on one machine hold their replays' memory; one that would take
the total past the budget waits until enough is released."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest

from snerl import memory_lease


@pytest.fixture(autouse=True)
def leases(tmp_path, monkeypatch):
    monkeypatch.setenv("SNERL_LEASE_DIR", str(tmp_path / "leases"))
    return tmp_path / "leases"


def test_leases_that_fit_together_are_held_together(leases):
    with memory_lease.lease(6, "a", budget=10, poll_seconds=0.01):
        with memory_lease.lease(4, "b", budget=10, poll_seconds=0.01):
            assert sorted(x["what"] for x in memory_lease.held(leases)) == ["a", "b"]
        assert [x["what"] for x in memory_lease.held(leases)] == ["a"]
    assert memory_lease.held(leases) == []


def test_a_lease_past_the_budget_waits_until_the_holder_releases(leases):
    events, said = [], []
    first_held = threading.Event()

    def first():
        with memory_lease.lease(6e9, "first run", budget=10e9, poll_seconds=0.01):
            first_held.set()
            time.sleep(0.3)
            events.append("first released")

    t = threading.Thread(target=first)
    t.start()
    first_held.wait()
    with memory_lease.lease(6e9, "second run", budget=10e9, poll_seconds=0.01, say=lambda m, **_: said.append(m)):
        events.append("second started")
    t.join()
    assert events == ["first released", "second started"]
    assert said[0] == ("[memory] second run needs 6.0 GB of this machine's 10.0 GB for its replay; waiting for "
                       "first run (6.0 GB)"), said
    assert said[-1].endswith("fit beside the other leases now; starting")


def test_a_lease_larger_than_the_budget_alone_is_granted(leases):
    """The agent's own check decides whether a replay fits the machine at all."""
    with memory_lease.lease(20, "big", budget=10, poll_seconds=0.01):
        assert [x["bytes"] for x in memory_lease.held(leases)] == [20]


def test_the_lease_of_a_process_that_is_gone_is_ignored_and_removed(leases):
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    leases.mkdir(parents=True)
    stale = leases / "stale.json"
    stale.write_text(json.dumps({"pid": int(gone.stdout), "bytes": 9, "what": "killed run", "since": 0}))
    with memory_lease.lease(6, "next", budget=10, poll_seconds=0.01, say=pytest.fail):
        assert [x["what"] for x in memory_lease.held(leases)] == ["next"]
    assert not stale.exists()


def test_a_holder_that_exited_unreaped_or_whose_pid_was_reused_holds_nothing(leases):
    """A zombie (exited, not yet waited for) is gone; so is a lease whose pid now names a
    process that started at another time."""
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    while memory_lease._started(zombie.pid) is not None:  # until it has exited
        time.sleep(0.01)
    leases.mkdir(parents=True)
    (leases / "zombie.json").write_text(json.dumps({"pid": zombie.pid, "started": "1", "bytes": 9,
                                                    "what": "exited run", "since": 0}))
    (leases / "reused.json").write_text(json.dumps({"pid": os.getpid(), "started": "0", "bytes": 9,
                                                    "what": "earlier process with this pid", "since": 0}))
    try:
        assert memory_lease.held(leases) == []
    finally:
        zombie.wait()


def test_nothing_is_held_for_a_run_without_a_replay_of_frames(leases):
    with memory_lease.lease(0, "state run", budget=10):
        assert not leases.exists() or memory_lease.held(leases) == []


def test_a_pixel_training_run_waits_for_the_memory_another_process_holds(leases, tmp_path, monkeypatch, capsys):
    """rl.train holds its replay's full size: with another live process holding the whole
    budget, the run waits until that process is gone, then trains."""
    pytest.importorskip("snerl._snerl")
    from snerl import rl

    # The holder lives until the run has waited once; then it exits.
    holder = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    pauses = []

    def pause(seconds):
        pauses.append(seconds)
        if not holder.stdin.closed:
            holder.stdin.close()
        time.sleep(0.05)

    monkeypatch.setattr(memory_lease, "_pause", pause)
    leases.mkdir(parents=True)
    (leases / "other.json").write_text(json.dumps({"pid": holder.pid, "started": memory_lease._started(holder.pid),
                                                   "bytes": memory_lease.default_budget(), "what": "another run",
                                                   "since": 0}))
    cfg = rl.RunConfig(task="window-open", encoder="pixels", agent="drqv2", cameras="hemi-14-2", image_size=24,
                       steps=20, eval_every=20, eval_episodes=1, log_every=10, checkpoint_every=20,
                       sac={"hidden": [16, 16], "batch_size": 4, "feature_dim": 8, "seed_steps": 10,
                            "exploration_steps": 10, "replay_capacity": 60, "action_repeat": 50})
    try:
        summary = rl.train(cfg, tmp_path / "run", quiet=True)
    finally:
        if not holder.stdin.closed:
            holder.stdin.close()
        holder.wait()
    out = capsys.readouterr().out
    assert summary["step"] == 20 and pauses and pauses[0] == memory_lease.POLL_SECONDS
    assert "needs" in out and "waiting for another run" in out, out
    assert "fit beside the other leases now; starting" in out, out
    assert memory_lease.held(leases) == []  # released at the end
