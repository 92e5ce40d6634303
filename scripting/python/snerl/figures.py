"""What every figure snerl writes shares: the caption naming the machine it was measured on,
and an atomic save (a figure is never seen half-written)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine_label() -> str:
    """``measured on x86_64, 2 CPU cores (host)``: the machine behind a figure's numbers."""
    return f"measured on {platform.machine()}, {os.cpu_count()} CPU cores ({platform.node() or 'unknown host'})"


def save_figure(fig, path, dpi: int = 100, machine: bool = True) -> Path:
    """Captions ``fig`` with :func:`machine_label` (measured figures; ``machine=False`` for
    diagrams), writes it to ``path`` atomically (a temporary file, then a rename) and closes
    it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if machine:
        fig.text(0.995, 0.005, machine_label(), fontsize=7, ha="right", va="bottom", color="0.4")
    fig.tight_layout(rect=(0, 0.035 if machine else 0, 1, 1))
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, path)
    return path
