"""``facelab say``: Turkish text → the built-in voice (its own phone timings) → Mike → X.mp4|X.fap|X.wav."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar


def run(args: argparse.Namespace) -> int:
    from pipeline.core.errors import FacelabError  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.mpeg4.text_to_face import (
        say_outputs,
        write_say,
    )  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.speech.tts import make_voice, speak  # deferred: CLI start-up, facelab --help loads no stage

    say_outputs(args.out)                               # check everything before working
    spec = make_voice(args.voice, rate_wpm=args.rate, pitch=args.pitch)
    wav_only = args.out.suffix.lower() == ".wav"
    if args.model is None and not wav_only:
        raise FacelabError("is needed for a .mp4 or .fap (a trained model: "
                           "STUDY/results/model/codebook); a .wav needs none", field="--model")
    model = None
    if not wav_only:
        from pipeline.codebook.model import load_model  # deferred: CLI start-up, facelab --help loads no stage
        model = load_model(args.model)
    with progress_bar("say") as progress:
        progress(0.02, f"voice {spec.name}")
        speech = speak(args.text, voice=spec.name, rate_wpm=spec.rate_wpm, pitch=spec.pitch)
        progress(0.2, f"{speech.duration_s:.2f} s of speech")
        if wav_only:
            from pipeline.mpeg4.video_export import (
                FaceAnimation,
            )  # deferred: CLI start-up, facelab --help loads no stage
            animation = FaceAnimation({}, speech.audio, speech.sample_rate, args.out.stem)
        else:
            from pipeline.mpeg4.text_to_face import (
                animation_from_speech,
            )  # deferred: CLI start-up, facelab --help loads no stage
            animation = animation_from_speech(speech, model, fps=args.fps)
        progress(0.35, "synthesized")
        written = write_say(animation, args.out, speech=speech, view=args.view,
                            exaggeration=args.exaggeration, size=(args.size, args.size),
                            progress=lambda f, m="": progress(0.35 + 0.65 * f, m))
    phones = sum(p.label not in ("sil", "sp") for p in speech.phones)
    print(f"said {' '.join(w.text for w in speech.words)!r} with voice {spec.name} "
          f"({spec.rate_wpm} wpm, pitch {spec.pitch}): {speech.duration_s:.2f} s, {phones} phones")
    print("written " + ", ".join(str(p) for p in written))
    return 0


def register(sub) -> None:
    p = sub.add_parser("say", help="Mike says Turkish text with the built-in voice",
                       description="Turkish text is spoken by the built-in Turkish voice "
                                   "(libespeak-ng), whose phone timings serve as the alignment, "
                                   "and synthesized with the model's codebook. --out X.mp4 "
                                   "writes an H.264 video with the audio, X.fap the MPEG-4 FAPs "
                                   "(with X.wav beside it), X.wav only the speech (with its "
                                   "phones in X.TextGrid beside it; needs no model).")
    p.add_argument("text", metavar="TEXT", help="Turkish text (quote it)")
    p.add_argument("--model", type=Path, default=None, metavar="M",
                   help="trained model (STUDY/results/model/codebook)")
    p.add_argument("--voice", default="m1", metavar="V",
                   help="voice: m1..m8 (male), f1..f5 (female) or another espeak variant "
                        "(default m1)")
    p.add_argument("--rate", type=float, default=160, metavar="WPM",
                   help="speaking rate, words per minute, 80-450 (default 160)")
    p.add_argument("--pitch", type=float, default=50, metavar="P",
                   help="pitch 0-100 (default 50, the voice's own)")
    p.add_argument("--out", type=Path, required=True, metavar="X.mp4|X.fap|X.wav")
    p.add_argument("--view", choices=("front", "profile", "side-by-side"), default="front",
                   help="camera of the video (default front)")
    p.add_argument("--exaggeration", type=float, default=1.0,
                   help="scales the displacements in the video (default 1)")
    p.add_argument("--fps", type=float, default=25.0, help="FAP frame rate, Hz (default 25)")
    p.add_argument("--size", type=int, default=480, help="video tile size, pixels (even; "
                                                         "default 480)")
    p.set_defaults(func=run)
