"""``snerl bench pretrain``: one full SNeRL pretraining step at the paper's size.

One scene: 3 views 128x128 -> encoder -> z (63); 1024 rays x 64 samples through the trunk
(8x256, skip) with density and all three heads (RGB, semantic 256 -> 256 -> 5, DINO feature
256 -> 256 -> 384), compositing, RGB MSE + 0.004 semantic cross-entropy + 0.04 feature L1,
backward, Adam. Ours (``snerl._snerl.Trainer`` on a small collected dataset whose teacher
features come from a randomly initialised DINO ViT-S/8: the step's cost does not depend on
the weights) and the same step written in PyTorch from the paper (eager) each run in a fresh
subprocess with the same thread count; prints ms/step, rays/s and ``speedup vs torch: X.XX``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile

from snerl.benchmarks._peer import alternate, finish, run_worker, time_steps

NAME = "pretrain"
HELP = "time one full SNeRL pretraining step (ours vs PyTorch eager)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=2, help="worker runs per side, alternating ours and torch")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--dataset", help="dataset to use (default: collect 1 episode of window-open)")
    parser.add_argument("--no-torch", action="store_true")
    parser.add_argument("--no-features", action="store_true", help="RGB + semantic heads only")
    parser.add_argument("--device", choices=["cpu", "wgpu"], default="cpu",
                        help="where ours runs; with wgpu the peer runs on CUDA when torch has it, else on the CPU")
    parser.add_argument("--json", metavar="PATH")


def _ours(dataset, rays, samples, repeats, features, device="cpu"):
    """Our step's times, and after each step the engine's GEMM rate on the trunk's dominant
    product (65,536 x 256 by 256 x 256), measured in the same moment so that the matmul-only
    time of each step is read at the machine's speed of that moment."""
    from snerl import _snerl, pretrain

    model = pretrain.model_config(dataset, features=features, aux=False)
    model["samples"] = samples
    t = _snerl.Trainer(str(dataset), json.dumps(model), json.dumps({"rays": rays}), device=device)
    probe = _snerl.GemmProbe(rays * samples, 256, 256, device=device)
    rates = []

    def step():
        t.train(1, None, 0)
        rates.append(probe.flops_per_s(1))

    copied = _snerl.plugin_copy_bytes()
    times = time_steps(step, repeats)
    steps = t.step
    return {"times_ms": times, "gemm_rates": rates[1:],
            "plugin_copy_mb_per_step": (_snerl.plugin_copy_bytes() - copied) / 1e6 / max(steps, 1)}


def peer_device(device: str) -> str:
    """Where the PyTorch peer runs for our ``device``: CUDA beside wgpu when torch has it."""
    import torch

    return "cuda" if device == "wgpu" and torch.cuda.is_available() else "cpu"


def _torch(rays, samples, repeats, threads, features, classes=5, size=128, views=3, dim=384, device="cpu"):
    import torch
    import torch.nn.functional as F

    from snerl.torch_peer import Encoder, Field, render

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    dev = torch.device(peer_device(device))
    enc, nerf = Encoder(size).to(dev), Field(classes=classes, feature_dim=dim if features else None).to(dev)
    opt = torch.optim.Adam(list(enc.parameters()) + list(nerf.parameters()), lr=5e-4)
    imgs, poses = torch.rand(views, 3, size, size, device=dev), torch.randn(views, 4, 4, device=dev)
    o = torch.zeros(rays, 3, device=dev)
    dirs = F.normalize(torch.randn(rays, 3, device=dev), dim=-1)
    target = torch.rand(rays, 3, device=dev)
    sem_t, fea_t = torch.randint(0, classes, (rays,), device=dev), torch.randn(rays, dim, device=dev)

    def step():
        rgb_map, sem_map, fea_map = render(nerf, enc(imgs, poses), o, dirs, 0.5, 3.0, samples)
        loss = F.mse_loss(rgb_map, target) + 0.004 * F.cross_entropy(sem_map, sem_t)
        if features:
            loss = loss + 0.04 * F.l1_loss(fea_map, fea_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()  # ours reads its losses back each step: both end there

    return time_steps(step, repeats)


def matmul_flops(rays: int, samples: int, features: bool, classes: int = 5, dim: int = 384,
                 width: int = 256, depth: int = 8, pe: int = 63, dirs: int = 27, views: int = 3) -> float:
    """FLOPs of our step's matrix products (forward 2 x MACs; backward the weight and input
    gradients, 4 x MACs, less the first layers' input gradients, which nothing needs):
    the trunk per sample (the latent's share is once per scene), the density and RGB heads per
    sample (the RGB head's feature layer folded into the layer after it: one weight product a
    step), the semantic and feature heads per ray (affine, they run after compositing:
    FieldHead::tail_is_input), the encoder's convolutions (as im2col GEMMs) and fc per view."""
    n = rays * samples
    trunk = pe * width + (depth - 1) * width * width + pe * width  # skip re-injects PE(x)
    # density, RGB (feature_linear is folded into views_linear: see RgbHead::fused_views_weights)
    heads = width * 1 + (width + dirs) * (width // 2) + (width // 2) * 3
    # The semantic and feature heads are affine in the trunk feature (FieldHead::tail_is_input):
    # both their layers run per ray on the composited feature.
    tails = width * width + width * classes + ((width * width + width * dim) if features else 0)
    first_inputs = pe * width  # layer 0's input gradient is not needed
    per_sample = 6 * (trunk + heads) - 2 * first_inputs
    per_ray = 6 * tails
    folding = 6 * (width // 2) * width * width  # the fold's weight product, once a step
    convs, hw = [], 128
    for i, (c_in, stride) in enumerate([(3, 2), (32, 1), (32, 1), (32, 1)]):
        hw = (hw - 3) // stride + 1
        convs.append((c_in * 9, hw * hw, i > 0))
    conv = sum(2 * 32 * k * p * (3 if needs_dx else 2) for k, p, needs_dx in convs) * views
    fc = 6 * 32 * hw * hw * 63 * views
    return float(per_sample) * n + float(per_ray) * rays + folding + conv + fc


def _worker(args):
    features = not args.no_features
    result = _ours(args.dataset, args.rays, args.samples, args.repeats, features, args.device) \
        if args.worker == "ours" else \
        {"times_ms": _torch(args.rays, args.samples, args.repeats, args.threads, features, device=args.device)}
    print(json.dumps(result))


def _spawn(which, args, dataset):
    argv = ["--rays", str(args.rays), "--samples", str(args.samples), "--repeats", str(args.repeats),
            "--threads", str(args.threads), "--dataset", str(dataset), "--device", args.device] + \
        (["--no-features"] if args.no_features else [])
    return run_worker("snerl.benchmarks.pretrain", which, argv, args.threads)


def run(args) -> int:
    dataset = args.dataset
    tmp = None
    if dataset is None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        from snerl.collect import collect

        tmp = tempfile.TemporaryDirectory()
        dataset = os.path.join(tmp.name, "ds")
        collect("window-open", dataset, episodes=1, steps=2, policy="random", seed=0, progress=False)
        if not args.no_features:
            from snerl.teacher import make_teacher
            from snerl.teacher import run as teacher_run

            teacher_run(dataset, make_teacher("dino_vits8", stride=4, random_seed=0), progress=False)
    heads = "RGB + semantic heads" if args.no_features else "RGB + semantic + feature heads"
    print(f"SNeRL pretraining step: 3 views 128x128 -> z 63, {args.rays} rays x {args.samples} samples, "
          f"trunk 8x256, {heads}; {args.threads} threads, median of {args.rounds} x {args.repeats} (alternating rounds)")
    from snerl import _snerl

    info = _snerl.device_info(args.device)
    figures = {"rays": args.rays, "samples": args.samples, "threads": args.threads, "device": args.device,
               "adapter": info["adapter"]}
    if not args.no_torch:
        figures["peer_device"] = peer_device(args.device)
    print(f"ours on {args.device} ({info['adapter']})"
          + ("" if args.no_torch else f", PyTorch eager on {figures['peer_device']}"))
    if info["software"] == "true":
        print(f"note: {info['adapter']} is a software adapter (lavapipe): these figures measure "
              "correctness, not speed")
    sides = ["ours"] if args.no_torch else ["ours", "torch"]
    results = alternate(lambda side: _spawn(side, args, dataset), sides, args.rounds)
    for which in sides:
        r = results[which]
        if r is None:
            return 1 if which == "ours" else 0
        med = statistics.median(r["times_ms"])
        figures[f"{which}_ms"] = med
        print(f"{which:>6}: {med:8.1f} ms/step (min {min(r['times_ms']):.1f}), {args.rays / med * 1e3:8.0f} rays/s")
    # The matmul-only time: the step's matmul FLOPs at the engine's GEMM rate on the
    # trunk's dominant product, measured right after each step (so a slow moment of this
    # shared machine slows both); the ratio is the median over steps.
    r = results["ours"]
    flops = matmul_flops(args.rays, args.samples, not args.no_features)
    ratios = [ms / (flops / rate * 1e3) for ms, rate in zip(r["times_ms"], r["gemm_rates"])]
    rate = statistics.median(r["gemm_rates"])
    matmul_ms = flops / rate * 1e3
    figures.update(matmul_gflop=round(flops / 1e9, 1), gemm_gflops=round(rate / 1e9, 1), matmul_ms=round(matmul_ms, 1),
                   step_over_matmul=round(statistics.median(ratios), 2))
    print(f"matmuls: {flops / 1e9:.1f} GFLOP a step; at the engine's GEMM rate on {args.device} (median {rate / 1e9:.0f} GFLOP/s, "
          f"measured after each step) {matmul_ms:.0f} ms; ours / matmul time: {figures['step_over_matmul']:.2f} "
          f"(median over steps; goal <= 1.5)")
    if args.device != "cpu":
        # The plugin heads (semantic, feature) compute on the host: their operands, results
        # and gradients cross each step.
        figures["plugin_copy_mb_per_step"] = round(r["plugin_copy_mb_per_step"], 1)
        print(f"plugin ops copied {figures['plugin_copy_mb_per_step']:.1f} MB a step between the host and "
              f"{args.device} (their C ABI passes host memory)")
    return finish(figures, args.json)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    p.add_argument("--worker", choices=["ours", "torch"])
    a = p.parse_args()
    _worker(a)
