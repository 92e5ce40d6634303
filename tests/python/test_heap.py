"""snerl.heap: what a finished job freed goes back to the system, though the engine's
allocator policy (imported with the extension) never trims by itself."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("snerl._snerl")  # sets the allocator policy: freed memory is kept
from snerl import heap  # noqa: E402


def _resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_memory_a_job_freed_is_handed_back_to_the_system():
    blocks = [np.ones(1 << 18, np.float32) for _ in range(400)]  # 400 MB in 1 MB blocks
    grown = _resident_bytes()
    del blocks
    kept = _resident_bytes()
    assert grown - kept < 100e6  # the policy keeps it in the process
    assert heap.release_freed_memory()
    assert kept - _resident_bytes() > 300e6
