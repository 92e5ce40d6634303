"""Why does z barely depend on the scene? Pretrains variants of the small SNeRL model on one
window-open dataset and follows, every few steps, how much z (and the vector before its
LayerNorm) moves across scenes, against the project's PyTorch peer model trained the
reference's way on the same data (the control).

For every variant and step it records, over a fixed set of probe scenes:
- ``z_ratio``: per-dimension std of z across scenes / std across the dimensions of one z;
- the pre-LayerNorm vector ``u = A mean_v(c_v) + P mean_v(p_v) + b`` (every layer between the
  convolutions ``c_v`` and the LayerNorm is affine: ``A = W2 W1c Wfc``, ``P = W2 W1p``), split
  into its across-scene std (``u_across``), the RMS of its scene mean (``u_offset``) and that
  mean's parts: from the convolutions (``u_mean_conv``), the poses (``u_pose``) and the biases
  (``u_bias``);
- ``fc_norm``: Frobenius norm of ``fc``'s weight (Adam's first steps on a 103,968-wide input).

Writes OUT/results.json (every measurement; reruns skip what is done), OUT/z_spread.png and
prints a table. Takes ~20 minutes on 2 cores with the defaults.

    .venv/bin/python recipes/z_spread_study.py --out runs/zspread [--steps 600] [--every 100]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from snerl import _snerl, pretrain  # noqa: E402
from snerl.collect import collect  # noqa: E402
from snerl.figures import save_figure  # noqa: E402
from snerl.store.io import atomic_write_bytes  # noqa: E402

SMALL_ENCODER = {"feature_dim": 32, "mid_dim": 32, "latent_dim": 32}

# name -> (model config changes, train config changes, what it isolates)
VARIANTS = {
    "snerl": ({}, {}, "the reference's training: RGB + semantic, no tanh, no self-predictive loss, lr 5e-4 for all"),
    "snerl+aux": ({"aux": [{"name": "self-predictive"}]}, {}, "+ the self-predictive loss"),
    "snerl+tanh": ({"encoder": {"tanh": True}}, {}, "+ tanh after the LayerNorm"),
    "snerl lr 1e-4": ({}, {"lr": 1e-4}, "a 5x smaller learning rate"),
    "nerf-rl": ({"heads": [{"name": "rgb"}]}, {}, "RGB only"),
    "snerl density 0": ({"field": {"density_bias": 0.0}}, {}, "the density layer's bias at PyTorch's init (~0), as the control"),
    "snerl encoder lr x0.2": ({}, {"encoder_lr_scale": 0.2}, "the encoder at 1e-4, the field at 5e-4 (snerl's default)"),
}



def encoder_arrays(named: dict) -> dict:
    """The encoder's affine layers as float64 numpy arrays from ``{name: array}``."""
    g = {k.removeprefix("encoder."): np.asarray(v, np.float64) for k, v in named.items() if k.startswith("encoder.")}
    return g


def spread_stats(conv_mean: np.ndarray, pose_mean: np.ndarray, z: np.ndarray, w: dict) -> dict:
    """The figures of the module docstring from the view means of the convolution features
    [S, F] and poses [S, 16], z [S, D] and the encoder's weights ``w``."""
    fd = w["fc.weight"].shape[0]
    w1c, w1p = w["mlp1.weight"][:, :fd], w["mlp1.weight"][:, fd:]
    a_conv = conv_mean @ w["fc.weight"].T @ w1c.T @ w["mlp2.weight"].T
    a_pose = pose_mean @ w1p.T @ w["mlp2.weight"].T
    bias = (w["fc.bias"] @ w1c.T + w["mlp1.bias"]) @ w["mlp2.weight"].T + w["mlp2.bias"]
    u = a_conv + a_pose + bias
    rms = lambda x: float(np.sqrt(np.mean(x ** 2)))  # noqa: E731
    within = float(np.mean(z.std(1)))
    return {
        "z_ratio": float(np.mean(z.std(0))) / within,
        "u_across": float(np.mean(u.std(0))),
        "u_offset": rms(u.mean(0)),
        "u_mean_conv": rms(a_conv.mean(0)),
        "u_pose": rms(a_pose.mean(0)),
        "u_bias": rms(bias),
        "u_ratio": float(np.mean(u.std(0)) / np.mean(u.std(1))),
        "fc_norm": float(np.linalg.norm(w["fc.weight"])),
    }


def probe_inputs(ds, scenes: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """uint8 images [S, V, H, W, 3], poses [S, V, 4, 4] of the probe scenes, and their view
    means of the poses [S, 16]."""
    views = list(range(ds.num_views))
    images = np.stack([(ds.images(s, views) * 255 + 0.5).astype(np.uint8) for s in scenes])
    poses = np.stack([np.stack([ds.cam_to_world(s, v) for v in views]) for s in scenes]).astype(np.float32)
    return images, poses, poses.reshape(len(scenes), len(views), 16).mean(1)


def conv_view_means(encoder, images: np.ndarray, batch: int = 8) -> np.ndarray:
    """View means of the flattened convolution features [S, F] under ``encoder`` (a
    PixelEncoder; the full maps: a pooling grid as large as the map)."""
    side = int(round((json.loads(encoder.config_json)["image_size"][0] - 3) // 2 + 1 - 6))
    out = []
    for i in range(0, len(images), batch):
        f = encoder.conv_features(images[i:i + batch], side)
        out.append(f.reshape(f.shape[0], images.shape[1], -1).mean(1))
    return np.concatenate(out)


def measure_checkpoint(path: Path, images, poses, pose_mean) -> dict:
    from safetensors.numpy import load_file

    enc = _snerl.PixelEncoder.load(str(path))
    z = enc.encode(images, poses)
    return spread_stats(conv_view_means(enc, images), pose_mean, z, encoder_arrays(load_file(str(path))))


def run_variant(name: str, dataset: Path, out: Path, steps: int, every: int, probe, results: dict, seed: int):
    model_changes, train_changes, _ = VARIANTS[name]
    model = pretrain.model_config(dataset, size="small", features=False)
    model["encoder"] = dict(SMALL_ENCODER)
    model = pretrain.merged(model, model_changes)
    # The reference's single rate unless a variant changes it; no centre crop: the control
    # has none, and the study is about the encoder.
    train = {"seed": seed, "rays": 512, "lr": 5e-4, "precrop_steps": 0, "encoder_lr_scale": 1.0, **train_changes}
    key = labelled(name, seed)
    rows = results.setdefault(key, [])
    run_dir = out / key.replace(" ", "_")
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt = run_dir / "checkpoint.safetensors"
    if rows and ckpt.exists():
        trainer = _snerl.Trainer.resume(str(ckpt), str(dataset))
    else:
        trainer, _ = pretrain.make_trainer(dataset, model, train)
        rows.clear()
        trainer.save(str(ckpt))
        rows.append({"step": 0, **measure_checkpoint(ckpt, *probe)})
    while trainer.step < steps:
        t0 = time.perf_counter()
        losses = trainer.train(min(every, steps - trainer.step), None, 0)
        trainer.save(str(ckpt))
        rows.append({"step": trainer.step, "rgb_loss": losses.get("rgb"), **measure_checkpoint(ckpt, *probe)})
        print(f"{key:14s} step {trainer.step:5d}: z_ratio {rows[-1]['z_ratio']:.2e}, "
              f"u across {rows[-1]['u_across']:.3g} / offset {rows[-1]['u_offset']:.3g}, "
              f"rgb {losses.get('rgb', float('nan')):.4f} ({time.perf_counter() - t0:.0f} s)", flush=True)
        yield


def run_torch_control(dataset: Path, steps: int, every: int, probe, results: dict, seed: int, skip: int = 2):
    """The peer model (torch_peer), same sizes as the small variants, trained the reference's
    way: Adam 5e-4 on everything, one scene a step, its views as the encoder input, 512 rays
    of one random view, RGB MSE + 0.004 CE; measured with the same statistics."""
    import torch
    import torch.nn.functional as F

    from snerl.torch_peer import Encoder, Field, render

    images, poses, pose_mean = probe
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    ds = _snerl.Dataset(str(dataset))
    classes = len(ds.classes)
    enc = Encoder(ds.image_size[0], **SMALL_ENCODER)
    # skip=2: concatenated after the third layer, read by the fourth (the small preset's skips [3]).
    field = Field(latent_dim=32, width=64, depth=6, skip=skip, classes=classes)
    opt = torch.optim.Adam(list(enc.parameters()) + list(field.parameters()), lr=5e-4)
    views = list(range(ds.num_views))
    h, w = ds.image_size

    def measure() -> dict:
        with torch.no_grad():
            x = torch.from_numpy(images).float().div(255).permute(0, 1, 4, 2, 3)
            conv = torch.stack([enc.conv(x[i]).mean(0) for i in range(len(x))]).double().numpy()
            z = torch.cat([enc(x[i], torch.from_numpy(poses[i])) for i in range(len(x))]).numpy()
        named = {f"encoder.{k}": v.detach().numpy() for k, v in enc.state_dict().items()}
        return spread_stats(conv, pose_mean, z, encoder_arrays(named))

    key = labelled("torch control" if skip == 2 else f"torch control (skip {skip})", seed)
    rows = results[key] = [{"step": 0, **measure()}]
    for step in range(1, steps + 1):
        s = int(rng.integers(ds.num_scenes))
        x = torch.from_numpy(ds.images(s, views)).permute(0, 3, 1, 2)
        pose = torch.from_numpy(np.stack([ds.cam_to_world(s, v) for v in views]).astype(np.float32))
        target_view = int(rng.integers(len(views)))
        o, d = ds.view_rays(s, target_view)
        pick = rng.choice(h * w, 512, replace=False)
        rgb_t = torch.from_numpy(ds.images(s, [target_view])[0].reshape(-1, 3)[pick])
        rgb, sem, _ = render(field, enc(x, pose), torch.from_numpy(o[pick]), torch.from_numpy(d[pick]),
                             ds.near, ds.far, 32)
        loss = F.mse_loss(rgb, rgb_t)
        if sem is not None and ds.has_semantic:
            sem_t = torch.from_numpy(ds.semantic(s, target_view).reshape(-1)[pick].astype(np.int64))
            loss = loss + 0.004 * F.cross_entropy(sem, sem_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % every == 0:
            rows.append({"step": step, "rgb_loss": float(F.mse_loss(rgb.detach(), rgb_t)), **measure()})
            print(f"{key:14s} step {step:5d}: z_ratio {rows[-1]['z_ratio']:.2e}, "
                  f"u across {rows[-1]['u_across']:.3g} / offset {rows[-1]['u_offset']:.3g}", flush=True)
    return rows


def labelled(name: str, seed: int) -> str:
    """A run's key in results.json: the variant, and its seed unless 0."""
    return name if seed == 0 else f"{name} seed {seed}"


def plot(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for name, rows in results.items():
        steps = [r["step"] for r in rows]
        a1.plot(steps, [r["z_ratio"] for r in rows], marker="o", label=name)
        a2.plot(steps, [r["u_across"] / max(r["u_offset"], 1e-12) for r in rows], marker="o", label=name)
    a1.set(yscale="log", xlabel="pretraining step", ylabel="z: across-scene std / within-z std",
           title="scene dependence of z")
    a2.set(yscale="log", xlabel="pretraining step", ylabel="u: across-scene std / RMS of its scene mean",
           title="before the LayerNorm")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    save_figure(fig, path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/zspread")
    p.add_argument("--dataset", help="window-open dataset (default: collect OUT/dataset)")
    p.add_argument("--episodes", type=int, default=12, help="episodes to collect (half expert, half random)")
    p.add_argument("--scenes-per-episode", type=int, default=50)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--every", type=int, default=100)
    p.add_argument("--probe-scenes", type=int, default=60)
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of " + ", ".join(VARIANTS))
    p.add_argument("--no-torch", action="store_true", help="skip the PyTorch control")
    p.add_argument("--control-skip", type=int, default=2,
                   help="the control's skip: concatenate after this layer (2 matches the small preset)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    out = Path(args.out)
    dataset = Path(args.dataset) if args.dataset else out / "dataset"
    if not args.dataset:
        collect("window-open", dataset, episodes=args.episodes, steps=args.scenes_per_episode, policy="mixed",
                seed=args.seed)
    ds = _snerl.Dataset(str(dataset))
    scenes = np.linspace(0, ds.num_scenes - 1, min(args.probe_scenes, ds.num_scenes)).astype(int).tolist()
    probe = probe_inputs(ds, scenes)
    results_path = out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}

    def save():
        atomic_write_bytes(results_path, json.dumps(results, indent=1).encode())
        plot(results, out / "z_spread.png")

    for name in filter(None, args.variants.split(",")):
        done = results.get(labelled(name.strip(), args.seed), [])
        if done and done[-1]["step"] >= args.steps:
            continue
        for _ in run_variant(name.strip(), dataset, out, args.steps, args.every, probe, results, args.seed):
            save()
    control = labelled("torch control" if args.control_skip == 2 else f"torch control (skip {args.control_skip})", args.seed)
    if not args.no_torch and results.get(control, [{}])[-1].get("step", -1) < args.steps:
        run_torch_control(dataset, args.steps, args.every, probe, results, args.seed, args.control_skip)
        save()
    print(f"\n{'variant':14s} {'step':>5s} {'z_ratio':>9s} {'u_across':>9s} {'u_offset':>9s} {'conv':>8s} "
          f"{'pose':>8s} {'bias':>8s} {'|fc|':>8s}")
    for name, rows in results.items():
        for r in (rows[0], rows[-1]):
            print(f"{name:14s} {r['step']:5d} {r['z_ratio']:9.2e} {r['u_across']:9.3g} {r['u_offset']:9.3g} "
                  f"{r['u_mean_conv']:8.3g} {r['u_pose']:8.3g} {r['u_bias']:8.3g} {r['fc_norm']:8.3g}")
    print(f"wrote {results_path} and {out / 'z_spread.png'}")


if __name__ == "__main__":
    main()
