"""``facelab features``: audio → a CSV of per-frame LSF or MFCC features.

The CSV has a header line ``t_s,lsf1,...,lsf18`` (or ``t_s,mfcc1,...``) and one row per
frame: the frame centre time in seconds on the audio clock, then the feature values
(LSFs in radians).
"""
from __future__ import annotations

import argparse
import inspect
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError

KINDS = ("lsf", "mfcc")


def extract(audio_path: Path, *, kind: str = "lsf", fps: float | None = None):
    """Load ``audio_path`` and compute its features (``pipeline.speech.lsf`` or ``pipeline.speech.mfcc``)."""
    from pipeline.core.audio import load_audio  # deferred: CLI start-up, facelab --help loads no stage

    if kind not in KINDS:
        raise FacelabError(f"unknown feature kind {kind!r}; choose one of {', '.join(KINDS)}")
    if kind == "mfcc":
        from pipeline.speech.mfcc import (  # deferred: CLI start-up, facelab --help loads no stage
            mfcc_features as extractor,
        )
    else:
        from pipeline.speech.lsf import (
            lsf_features as extractor,
        )  # deferred: CLI start-up, facelab --help loads no stage
    audio = load_audio(audio_path)
    if fps is None:
        return extractor(audio)
    if not fps > 0:
        raise FacelabError(f"--fps must be positive, got {fps!r}")
    if "frame_times_s" not in inspect.signature(extractor).parameters:
        raise FacelabError(f"--fps is not available for --kind {kind} (frames every 10 ms only)")
    times = np.arange(int(np.floor(audio.duration_s * fps)) + 1) / fps
    return extractor(audio, frame_times_s=times)


def write_features_csv(path: Path, features) -> None:
    """Write ``features`` as ``t_s,<kind>1,...`` rows (atomically)."""
    from pipeline.core.atomic import atomic_write  # deferred: CLI start-up, facelab --help loads no stage

    table = np.column_stack([features.times_s, features.values])
    with atomic_write(path, newline="") as handle:
        handle.write(",".join(("t_s",) + features.column_names) + "\n")
        np.savetxt(handle, table, fmt="%.10g", delimiter=",")


def run(args: argparse.Namespace) -> int:
    features = extract(args.audio, kind=args.kind, fps=args.fps)
    write_features_csv(args.out, features)
    print(f"{features.values.shape[0]} frames × {features.values.shape[1]} {args.kind} "
          f"values written to {Path(args.out).resolve()}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("features", help="compute LSF or MFCC features of an audio file",
                       description="Resample AUDIO to 16 kHz and write one CSV row per analysis "
                                   "frame (25 ms, every 10 ms, or centred on the video frame "
                                   "times k/FPS with --fps): the frame centre time in seconds, "
                                   "then the features (LSFs of order 18 in radians, or MFCCs).")
    p.add_argument("audio", type=Path, metavar="AUDIO.wav", help="mono audio file")
    p.add_argument("--out", type=Path, required=True, metavar="F.csv", help="output CSV")
    p.add_argument("--kind", choices=KINDS, default="lsf", help="feature kind (default: lsf)")
    p.add_argument("--fps", type=float, default=None,
                   help="centre the frames on k/FPS s (video frame times) instead of a 10 ms hop")
    p.set_defaults(func=run)
