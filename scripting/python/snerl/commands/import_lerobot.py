"""``snerl import-lerobot``: turn a local LeRobot dataset (v3.0) into a snerl dataset (v1)."""

from __future__ import annotations

NAME = "import-lerobot"
HELP = ("import a local LeRobot dataset (v3.0) as a snerl dataset; camera calibration from "
        "--calibration (needs the extra snerl[lerobot])")


def add_arguments(parser) -> None:
    parser.add_argument("--root", required=True, help="the LeRobot dataset's local directory "
                                                      "(holding meta/info.json)")
    parser.add_argument("--out", required=True, help="new snerl dataset directory")
    parser.add_argument("--cameras", default=None,
                        help="comma-separated camera names (observation.images.<name>); "
                             "default: every image stream")
    parser.add_argument("--calibration", default=None,
                        help="calibration JSON (schema: docs/datasets.md, 'LeRobot "
                             "import/export'); required unless the dataset was written by "
                             "snerl export-lerobot (embedded camera features)")
    parser.add_argument("--image-size", type=int, nargs="+", default=None,
                        help="H [W] of the snerl dataset (default: the first camera's size); "
                             "other sizes are resized and their intrinsics scaled")
    parser.add_argument("--no-semantic", action="store_true",
                        help="ignore snerl.semantic.* masks (has_semantic: false)")
    parser.add_argument("--repo-id", default=None, help="repo id given to LeRobot (any name; "
                                                        "nothing is downloaded)")
    parser.add_argument("--video-backend", default="pyav",
                        help="LeRobot video decoder for video streams (default pyav; "
                             "torchcodec needs a system FFmpeg)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from snerl.lerobot_io import import_lerobot

    size = None
    if args.image_size:
        size = tuple(args.image_size[:2]) if len(args.image_size) > 1 else args.image_size[0]
    summary = import_lerobot(args.root, args.out, cameras=args.cameras,
                             calibration=args.calibration, repo_id=args.repo_id,
                             image_size=size, semantic=not args.no_semantic,
                             video_backend=args.video_backend, progress=not args.quiet)
    h, w = summary["image_size"]
    print(f"{summary['out']}: {summary['episodes']} episodes, {summary['scenes']} scenes, "
          f"{len(summary['cameras'])} views ({', '.join(summary['cameras'])}) at {h}x{w}, "
          f"semantic {'yes' if summary['has_semantic'] else 'no'}, calibration "
          f"{summary['calibration']}")
    return 0
