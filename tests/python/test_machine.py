"""snerl.machine: what a run log and a figure say about the machine behind their numbers."""

from __future__ import annotations

import os

from snerl import machine


def test_this_machine_is_described_by_its_cpu_vector_unit_cores_and_memory():
    m = machine.describe()
    assert m["cores"] == os.cpu_count() and m["memory_gb"] > 0 and m["cpu"]
    flags = open("/proc/cpuinfo").read().split()
    widest = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else m["vector"]
    assert m["vector"] == widest
    assert machine.label(m) == f"{m['cpu']} ({m['vector']}), {m['cores']} cores, {m['memory_gb']} GB"


def test_a_caption_names_each_machine_of_the_runs_once_and_counts_runs_that_name_none():
    a = {"cpu": "CPU A", "vector": "AVX-512", "cores": 2, "memory_gb": 24.0}
    b = {"cpu": "CPU B", "vector": "AVX2", "cores": 2, "memory_gb": 23.5}
    started_on_a = [{"type": "machine", "step": 0, "machine": a}, {"type": "eval", "step": 0}]
    resumed_on_b = started_on_a + [{"type": "machine", "step": 400, "machine": b}]
    unnamed = [{"type": "eval", "step": 0}]
    assert machine.runs_caption([started_on_a, resumed_on_b]) == (
        "runs measured on CPU A (AVX-512), 2 cores, 24.0 GB; CPU B (AVX2), 2 cores, 23.5 GB")
    assert machine.runs_caption([started_on_a, unnamed]) == (
        "runs measured on CPU A (AVX-512), 2 cores, 24.0 GB (1 of 2 runs name no machine)")
    assert machine.runs_caption([unnamed]) == "runs measured on unrecorded machines"
    entry = machine.log_entry(1200)
    assert entry == {"type": "machine", "step": 1200, "machine": machine.describe()}


def test_a_long_caption_is_wrapped_inside_a_narrow_figure(tmp_path):
    """A caption naming two machines on a one-panel figure (4.2 in wide) is broken into lines
    that all lie inside the saved figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from snerl.figures import save_figure

    caption = ("runs measured on AMD EPYC (AVX2), 2 cores, 23.5 GB; Intel Xeon (AVX-512), 2 cores, 24.0 GB "
               "(3 of 4 runs name no machine)")
    fig, ax = plt.subplots(figsize=(4.2, 3.6))
    ax.plot([0, 1], [0, 1])
    drawn = {}  # the caption's extent at the last draw: the saved one
    fig.canvas.mpl_connect("draw_event", lambda e: drawn.update(text=fig.texts[0].get_window_extent(e.renderer)))
    save_figure(fig, tmp_path / "f.png", machine=caption)
    text = drawn["text"]
    width, height = 4.2 * 100, 3.6 * 100  # pixels at the saved dpi
    assert text.x0 >= 0 and text.x1 <= width and text.y0 >= 0 and text.y1 <= height, text
    assert text.height > 2 * 7 * 100 / 72  # more than one line of 7 pt text
