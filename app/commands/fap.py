"""``facelab fap`` (head-frame C3D → ``.fap``) and ``facelab fap-info`` (what a ``.fap`` holds)."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar

#: How far up from a C3D file to look for the corpus.toml it belongs to.
_CORPUS_DEPTH = 3


def corpus_layout_path(c3d: Path) -> Path:
    """The ``markers.toml`` of the corpus that ``c3d`` sits in (FORMATS.md §6)."""
    from pipeline.core.errors import FacelabError  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.formats.common import get_field, load_toml  # deferred: CLI start-up, facelab --help loads no stage

    folder = Path(c3d).resolve().parent
    for _ in range(_CORPUS_DEPTH):
        manifest = folder / "corpus.toml"
        if manifest.is_file():
            data = load_toml(manifest, kind="corpus")
            return (folder / get_field(data, "markers", str, path=manifest)).resolve()
        folder = folder.parent
    raise FacelabError("is not inside a corpus (no corpus.toml above it): give --markers",
                       path=c3d)


def run_fap(args: argparse.Namespace) -> int:
    from pipeline.formats.fap import write_fap  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.formats.markers import read_markers  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.formats.trajectories import read_c3d  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.mpeg4.fap_encoder import (
        encode_faps,
        neutral_positions,
    )  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.mpeg4.fapu import compute_fapu  # deferred: CLI start-up, facelab --help loads no stage

    layout = read_markers(args.markers or corpus_layout_path(args.trajectories))
    trajectories = read_c3d(args.trajectories)
    neutral = read_c3d(args.neutral)
    measured = {f"{k}_mm": getattr(args, k) for k in ("es0", "ens0", "mns0", "mw0", "irisd0")
                if getattr(args, k) is not None}
    fapu = compute_fapu(neutral_positions(neutral, trajectories.labels), layout,
                        labels=trajectories.labels, **measured)
    with progress_bar("fap") as progress:
        seq = encode_faps(trajectories, neutral, layout, fps=args.fps,
                          inner_lips=args.inner_lips, fapu=fapu, progress=progress)
    out = write_fap(seq, args.out, name=args.name)
    est = f" (estimated: {', '.join(fapu.estimated)})" if fapu.estimated else ""
    print(f"FAPU0: ES0 {fapu.es0_mm:.1f} ENS0 {fapu.ens0_mm:.1f} MNS0 {fapu.mns0_mm:.1f} "
          f"MW0 {fapu.mw0_mm:.1f} IRISD0 {fapu.irisd0_mm:.1f} mm{est}")
    print(f"written {out}: {seq.n_frames} frames at {args.fps:g} fps, FAPs "
          f"{_ranges(seq.fap_numbers)}")
    return 0


def _ranges(numbers) -> str:
    """``3, 14, 16-17, 39-42``."""
    parts, start, prev = [], None, None
    for n in list(numbers) + [None]:
        if start is not None and (n is None or n != prev + 1):
            parts.append(str(start) if start == prev else f"{start}-{prev}")
            start = None
        if n is not None and start is None:
            start = n
        prev = n
    return ", ".join(parts) or "none"


def run_info(args: argparse.Namespace) -> int:
    from pipeline.formats.fap import read_fap  # deferred: CLI start-up, facelab --help loads no stage

    seq, info = read_fap(args.fap)
    print(f"version: {info.version}")
    print(f"name: {info.name}")
    print(f"fps: {info.fps:g}")
    print(f"frames: {info.n_frames}" + (f" (numbered from {info.first_frame})"
                                        if info.first_frame else ""))
    print(f"masked FAPs: {_ranges(seq.fap_numbers)} ({len(seq.fap_numbers)})")
    print(f"variant: {info.variant}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("fap", help="MPEG-4 FAPs (.fap) from head-frame marker trajectories",
                       description="The 20 FAPs the paper's 15 MPEG-4 markers determine (3, 14, "
                                   "16, 17, 39-42, 51-60, 61, 62), in FAPU of the neutral face, "
                                   "written as a .fap file that Xface, Greta, visage and VREng "
                                   "read.")
    p.add_argument("trajectories", type=Path, metavar="TRAJ.c3d",
                   help="head-frame trajectories (measured or synthesized)")
    p.add_argument("--neutral", type=Path, required=True, metavar="NEUTRAL.c3d",
                   help="the neutral face (median of its frames)")
    p.add_argument("--markers", type=Path, default=None, metavar="markers.toml",
                   help="marker layout (default: the layout of the corpus the C3D sits in)")
    p.add_argument("--out", type=Path, required=True, metavar="X.fap")
    p.add_argument("--fps", type=int, default=25, help="output frame rate, Hz (default 25)")
    p.add_argument("--name", default=None, help="name in the header (default: the file stem)")
    p.add_argument("--inner-lips", action="store_true",
                   help="also write the inner-lip FAPs 4-13 (copied from 51-60)")
    for key, what in (("es0", "eye separation"), ("ens0", "eye-nose separation"),
                      ("mns0", "mouth-nose separation"), ("mw0", "mouth width"),
                      ("irisd0", "iris diameter")):
        p.add_argument(f"--{key}", type=float, default=None, metavar="MM",
                       help=f"{key.upper()}: {what} measured by hand, mm")
    p.set_defaults(func=run_fap)

    q = sub.add_parser("fap-info", help="what a .fap file holds",
                       description="Prints version, name, fps, frames, the masked FAPs and the "
                                   "variant of a .fap file (facelab, Xface, Greta, visage, VREng).")
    q.add_argument("fap", type=Path, metavar="X.fap")
    q.set_defaults(func=run_info)
