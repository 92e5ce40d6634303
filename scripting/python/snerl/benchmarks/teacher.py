"""``snerl bench teacher``: the DINO teacher's forward, ViT-S/8 at stride 4 on 128x128 images
(31x31 + 1 = 962 tokens, key facet of block 11), random weights of the real size; and the
storage its features take per scene. With torch and timm importable, the same forward (timm's
modules, run the DINO extractor's way) is timed in the same run, with the same threads, and
the ratio printed as ``speedup vs torch: X.XX``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time

NAME = "teacher"
HELP = "time the DINO ViT-S/8 teacher (ours vs PyTorch+timm) and report feature storage"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arch", default="dino_vits8", help="dino_vits8 (default) or dino_vits16")
    parser.add_argument("--size", type=int, default=128, help="image side")
    parser.add_argument("--stride", type=int, default=4)
    parser.add_argument("--batch", type=int, default=1, help="images per forward pass")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes (the median is reported)")
    parser.add_argument("--views", type=int, default=3, help="views per scene, for storage figures")
    parser.add_argument("--pca", type=int, default=64, help="PCA channels, for storage figures")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (ours: RAYON_NUM_THREADS)")
    parser.add_argument("--no-torch", action="store_true", help="skip the PyTorch peer")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")


def _median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _ours(args, images):
    from snerl.teacher import make_teacher

    t = make_teacher(args.arch, stride=args.stride, random_seed=0)
    return t, _median_seconds(lambda: t.features(images), args.repeats)


def _torch_forward(args, images):
    """timm's ViT with the extractor's changes: patch stride, resampled position embeddings,
    blocks up to the last, then the last block's keys."""
    import timm
    import torch
    import torch.nn.functional as F

    torch.set_num_threads(args.threads)
    name = {"dino_vits8": "vit_small_patch8_224", "dino_vits16": "vit_small_patch16_224"}[args.arch]
    m = timm.create_model(name, pretrained=False, num_classes=0).eval()
    x = torch.from_numpy(images)
    side = int(math.sqrt(m.pos_embed.shape[1] - 1))

    def forward():
        with torch.no_grad():
            proj = m.patch_embed.proj
            p = F.conv2d(x, proj.weight, proj.bias, stride=args.stride)
            b, _, gh, gw = p.shape
            grid = m.pos_embed[:, 1:].reshape(1, side, side, -1).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, scale_factor=((gh + 0.1) / side, (gw + 0.1) / side), mode="bicubic",
                                 align_corners=False, recompute_scale_factor=False)
            pos = torch.cat([m.pos_embed[:, :1], grid.permute(0, 2, 3, 1).reshape(1, gh * gw, -1)], 1)
            t = torch.cat([m.cls_token.expand(b, -1, -1), p.flatten(2).transpose(1, 2)], 1) + pos
            for blk in m.blocks[:-1]:
                t = blk(t)
            last = m.blocks[-1]
            return last.attn.qkv(last.norm1(t))[..., t.shape[-1]:2 * t.shape[-1]]

    return _median_seconds(forward, args.repeats), torch.__version__, timm.__version__


def run(args) -> int:
    import numpy as np

    from snerl.teacher import storage_bytes

    images = np.random.default_rng(0).random((args.batch, 3, args.size, args.size), dtype=np.float32)
    teacher, ours_s = _ours(args, images)
    grid = teacher.grid(args.size, args.size)
    ours_rate = args.batch / ours_s
    full = storage_bytes(1, args.views, grid, teacher.feature_dim)
    reduced = storage_bytes(1, args.views, grid, args.pca)
    figures = {"arch": args.arch, "size": args.size, "stride": args.stride, "batch": args.batch,
               "grid": list(grid), "tokens": grid[0] * grid[1] + 1, "ours_images_per_s": ours_rate,
               "storage_bytes_per_scene_full": full, "storage_bytes_per_scene_pca": reduced,
               "views": args.views, "pca": args.pca}
    print(f"teacher {teacher.name}: {args.size}x{args.size} images, grid {grid[0]}x{grid[1]} "
          f"({figures['tokens']} tokens), batch {args.batch}")
    print(f"ours:  {ours_rate:.3f} images/s ({ours_s * 1e3 / args.batch:.0f} ms/image)")
    if not args.no_torch:
        try:
            torch_s, tv, timmv = _torch_forward(args, images)
        except ImportError as e:
            print(f"torch: skipped ({e}; pip install torch timm)")
        else:
            figures.update(torch_images_per_s=args.batch / torch_s, torch=tv, timm=timmv,
                           speedup_vs_torch=torch_s / ours_s)
            print(f"torch: {args.batch / torch_s:.3f} images/s ({torch_s * 1e3 / args.batch:.0f} ms/image; "
                  f"torch {tv}, timm {timmv}, {args.threads} threads)")
            print(f"speedup vs torch: {torch_s / ours_s:.2f}")
    print(f"storage per scene ({args.views} views, f16): full {teacher.feature_dim} ch {full} bytes "
          f"({full / 2**20:.2f} MiB); PCA {args.pca} ch {reduced} bytes ({reduced / 2**20:.2f} MiB)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    return 0
