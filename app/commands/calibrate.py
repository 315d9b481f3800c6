"""``facelab calibrate IMAGES_DIR --out calibration.yaml``: stereo calibration from board views."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar


def format_result(result, *, max_rms_px: float) -> str:
    """The table the command prints: per-view RMS, overall RMS, baseline, focal lengths, spread."""
    cal, views, rep = result.calibration, result.views, result.repeatability
    lines = [f"{'view':>6} {'corners':>7} {'left px':>8} {'right px':>8} {'stereo px':>9}"]
    for name, (left, right, stereo), n in zip(views.names, views.rms_px, views.n_corners):
        lines.append(f"{name:>6} {int(n):>7d} {left:>8.3f} {right:>8.3f} {stereo:>9.3f}")
    for name, reason in result.skipped:
        lines.append(f"{name:>6} {'-':>7} {'':>8} {'':>8} {'':>9}  ({reason})")
    lines += [f"overall stereo RMS: {cal.rms_px:.3f} px (limit {max_rms_px:g} px), "
              f"{len(views.names)} views, board {cal.board}",
              f"baseline: {cal.baseline_mm:.2f} mm",
              f"focal lengths: left fx {cal.K1[0, 0]:.2f} fy {cal.K1[1, 1]:.2f} px, "
              f"right fx {cal.K2[0, 0]:.2f} fy {cal.K2[1, 1]:.2f} px"]
    if rep is None:
        lines.append("half-split spread: not checked (too few views)")
    else:
        baseline, focal = rep.relative_spreads()
        spread = " ".join(f"{k} {v:.2f}" for k, v in zip(("fx1", "fy1", "fx2", "fy2"),
                                                          rep.focal_spread_px))
        lines.append(f"half-split spread: baseline {rep.baseline_spread_mm:.3f} mm "
                     f"({100 * baseline:.2f} %), focal lengths {spread} px (up to {100 * focal:.2f} %)")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pipeline.capture.stereo_calibration import (  # deferred: CLI start-up, facelab --help loads no stage
        calibrate_stereo,
        write_report,
    )
    from pipeline.formats.calibration import write_calibration  # deferred: CLI start-up, facelab --help loads no stage

    with progress_bar("detecting board") as progress:
        result = calibrate_stereo(args.images_dir, board=args.board, max_rms_px=args.max_rms,
                                  min_views=args.min_views, drop=args.drop, progress=progress)
    write_calibration(result.calibration, args.out)
    if args.report is not None:
        write_report(result, args.report)
    print(format_result(result, max_rms_px=args.max_rms))
    print(f"wrote {args.out}" + (f" and {args.report}" if args.report is not None else ""))
    return 0


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate the stereo rig from calibration board views",
                       description="Stereo calibration from left_NNN.png / right_NNN.png pairs of a "
                                   "ChArUco or chessboard (described by board.toml in the folder). "
                                   "Refuses too few views or an RMS error above the limit, listing "
                                   "the worst views.")
    p.add_argument("images_dir", type=Path, metavar="IMAGES_DIR", help="folder of image pairs")
    p.add_argument("--out", type=Path, default=Path("calibration.yaml"),
                   help="calibration file to write (default calibration.yaml)")
    p.add_argument("--board", default=None,
                   help="board.toml or a description such as 'charuco 7x5 30mm 22mm DICT_5X5_100' "
                        "or 'chessboard 9x6 25mm' (default IMAGES_DIR/board.toml)")
    p.add_argument("--max-rms", type=float, default=0.5,
                   help="largest accepted stereo RMS reprojection error, px (default 0.5)")
    p.add_argument("--min-views", type=int, default=8,
                   help="fewest views seen by both cameras (default 8)")
    p.add_argument("--drop", nargs="+", default=[], metavar="VIEW", help="views to leave out")
    p.add_argument("--report", type=Path, default=None, help="also write a JSON report")
    p.set_defaults(func=run)
