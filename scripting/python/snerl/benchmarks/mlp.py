"""``snerl bench mlp``: one training step of the NeRF trunk at the paper's size.

65,536 points (1024 rays x 64 samples), input 126 (PE 63 + latent 63), 8 layers of 256 with
ReLU and the skip at layer 4, output 4; forward + MSE + backward + Adam. Ours and PyTorch
eager (when importable) each run in a fresh subprocess with the same thread count, so their
peak memory is measured separately; the ratio is printed as ``speedup vs torch: X.XX``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics

from snerl.benchmarks._peer import alternate, finish, run_worker, time_steps, torch_available

NAME = "mlp"
HELP = "time one NeRF-trunk training step (ours vs PyTorch eager)"

PE_DIM, LATENT_DIM, WIDTH, DEPTH, SKIP, OUT = 63, 63, 256, 8, 4, 4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", type=int, default=65536, help="points per step (rays x samples)")
    parser.add_argument("--repeats", type=int, default=7, help="timed steps per round (the median over all rounds is reported)")
    parser.add_argument("--rounds", type=int, default=2, help="worker runs per side, alternating ours and torch")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="threads for both sides")
    parser.add_argument("--no-torch", action="store_true", help="skip the PyTorch peer")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")


def dense_flops(points: int) -> float:
    d_in = PE_DIM + LATENT_DIM
    macs = sum((d_in if i == 0 else d_in + WIDTH if i == SKIP else WIDTH) * WIDTH for i in range(DEPTH))
    return 6.0 * (macs + WIDTH * OUT) * points


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _run_ours(points: int, repeats: int) -> list[float]:
    from snerl import _snerl

    bench = _snerl.TrunkStep(points, PE_DIM, LATENT_DIM, WIDTH, DEPTH, [SKIP], OUT, 0)
    return time_steps(bench.step, repeats)


def _run_torch(points: int, repeats: int, threads: int) -> list[float]:
    import torch

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    d_in = PE_DIM + LATENT_DIM
    layers = torch.nn.ModuleList(
        torch.nn.Linear(d_in if i == 0 else d_in + WIDTH if i == SKIP else WIDTH, WIDTH) for i in range(DEPTH)
    )
    head = torch.nn.Linear(WIDTH, OUT)
    params = list(layers.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=5e-4)
    pe = torch.rand(points, PE_DIM) * 2 - 1
    z = (torch.rand(LATENT_DIM) * 2 - 1).requires_grad_()
    target = torch.rand(points, OUT)

    def step():
        x = torch.cat([pe, z.expand(points, LATENT_DIM)], dim=-1)
        h = x
        for i, layer in enumerate(layers):
            if i == SKIP:
                h = torch.cat([x, h], dim=-1)
            h = torch.relu(layer(h))
        loss = torch.nn.functional.mse_loss(head(h), target)
        opt.zero_grad(set_to_none=True)
        z.grad = None
        loss.backward()
        opt.step()

    return time_steps(step, repeats)


def _worker(which: str, points: int, repeats: int, threads: int) -> None:
    base = _peak_rss_mb()
    times = _run_ours(points, repeats) if which == "ours" else _run_torch(points, repeats, threads)
    print(json.dumps({"times_ms": times, "peak_rss_mb": _peak_rss_mb(), "rss_before_mb": base}))


def _spawn(which: str, args) -> dict | None:
    argv = ["--points", str(args.points), "--repeats", str(args.repeats), "--threads", str(args.threads)]
    return run_worker("snerl.benchmarks.mlp", which, argv, args.threads)


def _report(label: str, r: dict, flops: float, points: int) -> float:
    med = statistics.median(r["times_ms"])
    print(f"{label:>6}: {med:8.1f} ms/step (min {min(r['times_ms']):.1f}), "
          f"{flops / med / 1e6:6.1f} GFLOP/s, {points / med * 1e3 / 64:8.0f} rays/s, "
          f"peak RSS {r['peak_rss_mb']:.0f} MB (+{r['peak_rss_mb'] - r['rss_before_mb']:.0f} MB over start)")
    return med


def run(args) -> int:
    flops = dense_flops(args.points)
    print(f"NeRF trunk training step: {args.points} points, input {PE_DIM}+{LATENT_DIM}, {DEPTH}x{WIDTH}, "
          f"skip at {SKIP}, output {OUT}; {args.threads} threads, median of {args.rounds} x {args.repeats} "
          f"(alternating rounds); "
          f"{flops / 1e9:.1f} GFLOP per step (dense count)")
    figures = {"points": args.points, "threads": args.threads, "dense_gflop": flops / 1e9}
    with_torch = not args.no_torch and torch_available()
    results = alternate(lambda side: _spawn(side, args), ["ours", "torch"] if with_torch else ["ours"], args.rounds)
    ours = results["ours"]
    if ours is None:
        return 1
    figures["ours_ms"] = _report("ours", ours, flops, args.points)
    figures["ours_peak_rss_mb"] = ours["peak_rss_mb"]
    if with_torch:
        peer = results["torch"]
        if peer is not None:
            figures["torch_ms"] = _report("torch", peer, flops, args.points)
            figures["torch_peak_rss_mb"] = peer["peak_rss_mb"]
    else:
        print("torch: not importable (pip install 'snerl[torch]' to compare)")
    return finish(figures, args.json)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    p.add_argument("--worker", choices=["ours", "torch"], required=True)
    a = p.parse_args()
    _worker(a.worker, a.points, a.repeats, a.threads)
