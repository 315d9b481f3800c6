"""``facelab corpus``: cut tracked takes into utterances and write a training corpus."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar


def default_tracks_dir(recording_dir: Path) -> Path:
    """Where ``facelab track`` output for a take is looked for: the study's results/tracking
    when the take sits in a study's recordings/ folder, else the recording folder itself."""
    from pipeline.study.layout import StudyLayout  # deferred: CLI start-up, facelab --help loads no stage

    study = StudyLayout.of_recording(recording_dir)
    return study.tracking_dir if study is not None else Path(recording_dir).resolve()


def run(args: argparse.Namespace) -> int:
    from pipeline.formats.corpus import read_corpus  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.tracking.corpus_builder import build_corpus  # deferred: CLI start-up, facelab --help loads no stage

    tracks = args.tracks if args.tracks is not None else [default_tracks_dir(r) for r in args.recordings]
    with progress_bar("corpus") as progress:
        out = build_corpus(args.recordings, args.out, tracks_dir=tracks,
                           audio_only=args.audio_only or (), overwrite=args.force,
                           progress=progress)
    corpus = read_corpus(out)
    for speaker, ids in sorted(corpus.speakers.items()):
        kind = "audio-visual" if speaker == corpus.av_speaker else "audio-only"
        print(f"{speaker:<8} {kind:<13} {len(ids):>4} utterances")
    print(f"train {len(corpus.train_ids)}, test {len(corpus.test_ids)}; written to {out}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("corpus", help="cut tracked takes into a training corpus",
                       description="Cut each take into its utterances (utterances.csv): audio, "
                                   "transcript and head-frame trajectories per utterance, the "
                                   "neutral face, audio-only speakers, and train/test splits.")
    p.add_argument("recordings", nargs="+", type=Path, metavar="REC_DIR")
    p.add_argument("--out", type=Path, required=True, metavar="CORPUS")
    p.add_argument("--tracks", type=Path, default=None, metavar="TRACK_DIR",
                   help="where `facelab track` wrote NAME.c3d (default: the study's "
                        "results/tracking, or the recording folder)")
    p.add_argument("--audio-only", type=Path, nargs="*", metavar="DIR",
                   help="audio-only speaker folders, or a folder of them (e.g. STUDY/audio_only)")
    p.add_argument("--force", action="store_true", help="replace an existing corpus folder")
    p.set_defaults(func=run)
