"""What every figure snerl writes shares: the caption naming the machine it was measured on,
and an atomic save (a figure is never seen half-written)."""

from __future__ import annotations

import os
import platform
import textwrap
from pathlib import Path

from snerl import machine as machines


def machine_label() -> str:
    """``measured on AMD EPYC (AVX2), 2 cores, 23.5 GB (host)``: the machine behind a figure's
    numbers (:mod:`snerl.machine`)."""
    return f"measured on {machines.label()} ({platform.node() or 'unknown host'})"


CAPTION_PT = 7
CAPTION_LINE_INCHES = 0.13  # a 7 pt line and its spacing
CAPTION_CHARS_PER_INCH = 17  # 7 pt text averages under 0.06 in a character


def caption_lines(caption: str, fig_width_inches: float) -> list[str]:
    """``caption`` broken into lines that fit a figure ``fig_width_inches`` wide (a run
    caption naming several machines is longer than a one-panel figure)."""
    width = max(20, int(fig_width_inches * CAPTION_CHARS_PER_INCH))
    return textwrap.wrap(caption, width, break_on_hyphens=False) or [caption]  # host names have hyphens


def save_figure(fig, path, dpi: int = 100, machine: bool | str = True) -> Path:
    """Captions ``fig`` with :func:`machine_label` (measured figures; ``machine=False`` for
    diagrams; a string for a figure whose numbers were measured elsewhere, such as runs
    logged on other machines), writes it to ``path`` atomically (a temporary file, then a
    rename) and closes it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    bottom = 0.0
    if machine:
        lines = caption_lines(machine if isinstance(machine, str) else machine_label(), fig.get_figwidth())
        fig.text(0.995, 0.005, "\n".join(lines), fontsize=CAPTION_PT, ha="right", va="bottom", color="0.4",
                 multialignment="right")
        bottom = len(lines) * CAPTION_LINE_INCHES / fig.get_figheight()
    fig.tight_layout(rect=(0, bottom, 1, 1))
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, path)
    return path
