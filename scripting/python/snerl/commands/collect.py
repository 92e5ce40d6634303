"""``snerl collect``: collect (or resume) a multi-view Meta-World dataset."""

from __future__ import annotations

NAME = "collect"
HELP = "collect a multi-view Meta-World dataset (resumes an interrupted one)"


def add_arguments(parser) -> None:
    from snerl.collect import POLICIES

    parser.add_argument("--task", required=True, help="Meta-World task, e.g. window-open")
    parser.add_argument("--out", required=True, help="dataset directory")
    parser.add_argument("--episodes", type=int, default=120)
    parser.add_argument("--steps", type=int, default=120, help="scenes per episode")
    parser.add_argument("--policy", choices=POLICIES, default="mixed")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--expert-noise", type=float, default=0.0,
                        help="std of Gaussian noise on expert actions (fixed-init tasks: otherwise every expert episode is the same)")
    parser.add_argument("--cameras", default=None,
                        help="comma-separated: hemi-I-J cells and/or model cameras "
                             "(corner, corner2, topview, ...); default: the reference "
                             "hemisphere cells hemi-1-1,hemi-7-4,hemi-14-2")
    parser.add_argument("--image-size", type=int, nargs="+", default=[128],
                        help="H [W] in pixels (default 128)")
    parser.add_argument("--action-repeat", type=int, default=1)
    parser.add_argument("--no-white-background", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from snerl.collect import collect

    size = args.image_size[0] if len(args.image_size) == 1 else tuple(args.image_size[:2])
    summary = collect(args.task, args.out, episodes=args.episodes, steps=args.steps,
                      policy=args.policy, seed=args.seed, cameras=args.cameras,
                      image_size=size, action_repeat=args.action_repeat,
                      white_background=not args.no_white_background,
                      progress=not args.quiet, expert_noise=args.expert_noise)
    print(f"{summary['out']}: {summary['episodes_total']} episodes complete, wrote "
          f"{summary['episodes_written']} now ({summary['scenes']} scenes in "
          f"{summary['seconds']:.1f} s, {summary['scenes_per_second']:.1f} scenes/s)")
    return 0
