"""``facelab export-video``: Mike speaking a take, a result or an audio file → H.264 MP4 with audio."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar


def run(args: argparse.Namespace) -> int:
    from pipeline.codebook.model import load_model  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.core.errors import FacelabError  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.mpeg4.video_export import (
        animation_from_audio,
        animation_from_result,
        animation_from_take,
        export_video,
    )  # deferred: CLI start-up, facelab --help loads no stage

    source = Path(args.source)
    model = load_model(args.model) if args.model else None
    suffix = source.suffix.lower()
    if suffix == ".wav":
        if model is None:
            raise FacelabError("synthesizing from audio needs --model", path=source)
        animation = animation_from_audio(source, model, fps=args.fps)
    elif suffix == ".c3d" and (source.parent / "neutral.c3d").is_file():
        animation = animation_from_take(source, model=model, fps=args.fps)
    else:
        animation = animation_from_result(source, model=model, audio_path=args.audio, fps=args.fps)
    with progress_bar("export-video") as progress:
        out = export_video(animation, args.out, view=args.view, exaggeration=args.exaggeration,
                           size=(args.size, args.size), progress=progress)
    print(f"written {out}: {', '.join(animation.tracks)}, {animation.duration_s:.2f} s, "
          f"view {args.view}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("export-video", help="render Mike speaking to an MP4 with the audio",
                       description="A measured take (uNNN.c3d beside neutral.c3d; with --model "
                                   "the synthesized track beside it), a result (.fap, or a "
                                   ".c3d of `facelab synthesize` with --model) or an audio file "
                                   "(.wav with its .TextGrid, with --model), decoded on the face "
                                   "Mike and written as H.264 MP4 with AAC audio.")
    p.add_argument("source", type=Path, metavar="TAKE|RESULT|AUDIO")
    p.add_argument("--model", type=Path, default=None, metavar="M",
                   help="trained model (STUDY/results/model/codebook)")
    p.add_argument("--audio", type=Path, default=None, help="audio of a result (default: .wav "
                                                            "of the same stem)")
    p.add_argument("--out", type=Path, required=True, metavar="X.mp4")
    p.add_argument("--view", choices=("front", "profile", "side-by-side"), default="front")
    p.add_argument("--exaggeration", type=float, default=1.0,
                   help="scales the displacements (default 1)")
    p.add_argument("--fps", type=float, default=25.0, help="frame rate, Hz (default 25)")
    p.add_argument("--size", type=int, default=480, help="tile size, pixels (even; default 480)")
    p.set_defaults(func=run)
