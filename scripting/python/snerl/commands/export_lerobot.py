"""``snerl export-lerobot DIR --out PATH``: write a snerl dataset as a LeRobot dataset (v3.0)."""

from __future__ import annotations

NAME = "export-lerobot"
HELP = ("write a snerl dataset as a LeRobot dataset (v3.0) that LeRobotDataset loads "
        "(needs the extra snerl[lerobot])")


def add_arguments(parser) -> None:
    parser.add_argument("dir", help="snerl dataset directory")
    parser.add_argument("--out", required=True, help="new LeRobot dataset directory")
    parser.add_argument("--repo-id", default=None, help="repo id recorded by LeRobot "
                                                        "(default snerl/<out name>)")
    parser.add_argument("--fps", type=int, default=None,
                        help="frames per second (default 80 / action repeat: Meta-World v3)")
    parser.add_argument("--videos", action="store_true",
                        help="encode the cameras as videos (lossy) instead of PNG images (exact)")
    parser.add_argument("--vcodec", default="libsvtav1", help="video codec with --videos "
                                                              "(libsvtav1, h264, hevc)")
    parser.add_argument("--no-semantic", action="store_true", help="leave out semantic masks")
    parser.add_argument("--no-camera-features", action="store_true",
                        help="leave out the per-frame snerl.cam_to_world.* / snerl.intrinsics.* "
                             "features (snerl_calibration.json is still written)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from snerl.lerobot_io import CALIBRATION_FILE, export_lerobot

    summary = export_lerobot(args.dir, args.out, repo_id=args.repo_id, fps=args.fps,
                             use_videos=args.videos, vcodec=args.vcodec,
                             semantic=not args.no_semantic,
                             camera_features=not args.no_camera_features,
                             progress=not args.quiet)
    print(f"{summary['out']}: LeRobot dataset {summary['repo_id']} with {summary['episodes']} "
          f"episodes, {summary['frames']} frames at {summary['fps']} fps, "
          f"{'videos' if summary['videos'] else 'PNG images'}; calibration in "
          f"{summary['out']}/{CALIBRATION_FILE}")
    return 0
