"""``snerl pretrain``: SNeRL (NeRF-RL with ``--nerf-rl``, CNN-AE with ``--cnn-ae``)
pretraining on a dataset."""

from __future__ import annotations

import json

NAME = "pretrain"
HELP = "pretrain the SNeRL encoder and field on a dataset (resumable; --nerf-rl: RGB only)"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", help="dataset directory (snerl collect), or lerobot:ROOT: a local LeRobot "
                                        "dataset read through LeRobot's loader, without conversion")
    lerobot = parser.add_argument_group("a lerobot:ROOT dataset (as for snerl import-lerobot)")
    lerobot.add_argument("--cameras", help="comma-separated camera names (default: every image stream)")
    lerobot.add_argument("--calibration", help="calibration file (default: the cameras snerl's export embeds)")
    lerobot.add_argument("--image-size", type=int, help="square image size (default: the first camera's)")
    parser.add_argument("--out", required=True, help="run directory (checkpoint, log, renders, plots)")
    parser.add_argument("--steps", type=int, default=100_000, help="total steps (a resumed run continues to this)")
    parser.add_argument("--nerf-rl", action="store_true", help="RGB head only (the NeRF-RL baseline)")
    parser.add_argument("--cnn-ae", action="store_true",
                        help="no field heads, a convolutional decoder reconstructing the views (the CNN-AE baseline)")
    parser.add_argument("--no-semantic", action="store_true")
    parser.add_argument("--no-features", action="store_true")
    parser.add_argument("--aux", action="store_true",
                        help="add the multi-view self-predictive loss (the paper's +aux ablation; off in its main results)")
    parser.add_argument("--size", choices=["paper", "small", "tiny"], default="paper", help="model size")
    parser.add_argument("--model-config", help="JSON file or string overriding the model config")
    parser.add_argument("--rays", type=int, default=1024)
    parser.add_argument("--samples", type=int, help="samples per ray (default: the size's)")
    parser.add_argument("--fine-samples", type=int, default=0, help="hierarchical samples with a fine network (reference: 128)")
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--input-views", type=int, default=None)
    parser.add_argument("--precrop-steps", type=int, default=500,
                        help="first steps drawing rays from the target view's centre crop (reference: 500)")
    parser.add_argument("--precrop-fraction", type=float, default=0.5, help="side of that crop (reference: 0.5)")
    parser.add_argument("--encoder-lr-scale", type=float, default=0.2,
                        help="the encoder's learning rate as a multiple of --lr (reference: 1; docs/fidelity.md)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--render-every", type=int, default=1000)
    parser.add_argument("--checkpoint-every", type=int, default=1000)
    parser.add_argument("--render-scene", type=int, default=0)
    parser.add_argument("--render-view", type=int, default=0)
    parser.add_argument("--progress-every", type=int, default=10)
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.safetensors")
    parser.add_argument("--device", choices=["cpu", "wgpu"], default="cpu",
                        help="where to train: wgpu is the GPU (Vulkan; lavapipe without one), see docs/backends.md")


def _load_json(text: str) -> dict:
    from pathlib import Path

    p = Path(text)
    return json.loads(p.read_text() if p.exists() else text)


def build_configs(args) -> tuple[dict, dict]:
    from snerl import pretrain

    if args.nerf_rl and args.cnn_ae:
        from snerl.errors import InputError

        raise InputError("--nerf-rl and --cnn-ae: expected at most one baseline")
    if args.nerf_rl:
        model = pretrain.nerf_rl_config(args.dataset, size=args.size)
    elif args.cnn_ae:
        model = pretrain.cnn_ae_config(args.dataset, size=args.size)
    else:
        model = pretrain.model_config(args.dataset, semantic=not args.no_semantic, features=not args.no_features,
                                      aux=args.aux, size=args.size)
    if args.samples:
        model["samples"] = args.samples
    if args.fine_samples:
        model["fine_samples"] = args.fine_samples
    if args.model_config:
        model.update(_load_json(args.model_config))
    train = {"seed": args.seed, "rays": args.rays, "lr": args.lr, "input_views": args.input_views,
             "precrop_steps": args.precrop_steps, "precrop_fraction": args.precrop_fraction,
             "encoder_lr_scale": args.encoder_lr_scale}
    return model, train


def scenes(args):
    """The dataset argument: a path, or the scenes of a ``lerobot:ROOT`` dataset."""
    from snerl.scene_sources import LEROBOT_PREFIX, open_scenes

    if args.dataset.startswith(LEROBOT_PREFIX):
        return open_scenes(args.dataset, cameras=args.cameras, calibration=args.calibration,
                           image_size=args.image_size)
    given = [f"--{k.replace('_', '-')}" for k in ("cameras", "calibration", "image_size") if getattr(args, k)]
    if given:
        from snerl.errors import InputError

        raise InputError(f"{', '.join(given)}: only for a lerobot:ROOT dataset; {args.dataset} is a snerl "
                         "dataset, whose cameras are in its meta.json")
    return args.dataset


def run(args) -> int:
    from snerl import pretrain

    args.dataset = scenes(args)
    model, train = build_configs(args)
    summary = pretrain.run(args.dataset, args.out, model=model, train=train, steps=args.steps,
                           render_every=args.render_every, checkpoint_every=args.checkpoint_every,
                           scene=args.render_scene, view=args.render_view, resume=args.resume,
                           progress_every=args.progress_every, device=args.device)
    print(f"done: {summary['steps']} steps, {summary['rays_per_s']:.0f} rays/s; "
          f"checkpoint {summary['checkpoint']}, plot {summary['loss_plot']}")
    return 0
