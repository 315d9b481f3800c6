"""``facelab track``: stereo takes → labeled, tracked, triangulated, head-stabilised C3D files."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar


def run(args: argparse.Namespace) -> int:
    from pipeline.tracking.take_tracking import track_takes  # deferred: CLI start-up, facelab --help loads no stage

    with progress_bar("tracking") as progress:
        results = track_takes(args.recordings, args.out, progress=progress,
                              head_smoothing_frames=args.smooth_head)
    print(f"{'take':<10} {'frames':>7} {'missing %':>10} {'reproj px':>10} {'rigid fit mm':>13}")
    for r in results:
        print(f"{r.name:<10} {r.n_frames:>7} {100 * r.missing_fraction:>10.2f} "
              f"{r.median_reproj_px:>10.3f} {r.median_rigid_residual_mm:>13.3f}")
    print(f"written to {Path(args.out).resolve()}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("track", help="track the markers of stereo takes into 3-D trajectories",
                       description="Detect and label the markers in the first frame, track them by "
                                   "normalised cross-correlation, triangulate, remove head motion "
                                   "(Arun's rigid fit) and write NAME.raw.c3d, NAME.c3d, "
                                   "NAME.quality.csv, NAME.head_pose.csv and NAME.wav per take.")
    p.add_argument("recordings", nargs="+", type=Path, metavar="REC_DIR", help="recording folders")
    p.add_argument("--out", type=Path, required=True, metavar="OUT_DIR", help="output folder")
    p.add_argument("--smooth-head", type=int, default=9, metavar="FRAMES",
                   help="Savitzky-Golay window for the head pose (odd, >= 5; default 9 = 0.3 s "
                        "at 30 fps); 0 fits each frame on its own as the paper does")
    p.set_defaults(func=run)
