"""The process's heap between jobs. The engine keeps what a training step frees for the next
step (docs/decisions.md, "Allocator policy": glibc never trims), so a process that runs one
large job after another (``snerl experiment --sequential``) must hand back what a finished
job freed: else the next job's replay check sees that memory as taken and refuses."""

from __future__ import annotations

import ctypes


def release_freed_memory() -> bool:
    """Returns the heap's free pages to the system (glibc's ``malloc_trim(0)``); whether any
    were (False where the C library has no such call)."""
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return False
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return bool(trim(0))
