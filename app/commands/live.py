"""``facelab live``: microphone (or a WAV played as one) → live synthesized face, printed as a
level / latency / phone line; ``--save DIR`` keeps the take (audio, .fap, .c3d, live.toml)."""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from pipeline.core.errors import FacelabError

#: pipeline.speech.phone_recognition.BIGRAM_FILE (not imported here: the CLI starts without numpy).
BIGRAM_NAME = "phone_bigram.json"


def default_model(model: Path | None) -> Path:
    """--model, or ``results/model/codebook`` of the study in the current folder."""
    if model is not None:
        return model
    from pipeline.study.layout import StudyLayout  # deferred: CLI start-up, facelab --help loads no stage

    guess = StudyLayout(Path()).codebook_model
    if guess.with_suffix(".json").is_file():
        return guess
    raise FacelabError("give --model (a model from `facelab train`, e.g. "
                       "STUDY/results/model/codebook)", field="--model")


def load_aligner(aligner: Path | None, model: Path):
    """The phone HMMs: --aligner, or ``aligner`` beside the model."""
    from pipeline.speech.hmm import load_hmm  # deferred: CLI start-up, facelab --help loads no stage

    path = aligner or Path(model).parent / "aligner"
    if not path.with_suffix(".json").is_file() and not path.is_file():
        raise FacelabError("no aligner (phone HMMs) to recognise phones with: give --aligner (the "
                           "demo saves one at STUDY/results/model/aligner)",
                           path=path.with_suffix(".json"))
    return load_hmm(path)


def load_or_train_bigram(bigram: Path | None, model: Path, hmm=None):
    """--bigram FILE.json, or --bigram CORPUS (counted from its train TextGrids and saved as
    ``phone_bigram.json`` beside the model), or that file when it exists; else None."""
    from pipeline.speech.phone_recognition import (
        bigram_beside,
        load_bigram,
        save_bigram,
        train_bigram,
    )  # deferred: CLI start-up, facelab --help loads no stage

    beside = Path(model).parent / BIGRAM_NAME
    if bigram is not None and bigram.is_dir():
        path = save_bigram(train_bigram(bigram, features=getattr(hmm, "features", None)), beside)
        print(f"phone bigram counted from {bigram}: written {path}", file=sys.stderr)
        return load_bigram(path)
    if bigram is not None:
        return load_bigram(bigram)
    return bigram_beside(model)


def _source(args, session):
    from pipeline.live.session import VirtualInput, open_input  # deferred: CLI start-up, facelab --help loads no stage

    if args.file is not None:
        return VirtualInput(args.file, realtime=not args.fast, block_s=args.block,
                            callback=session.callback, status_callback=session.status_callback)
    device = int(args.input) if args.input is not None and args.input.isdigit() else args.input
    return open_input(device, block_s=args.block, callback=session.callback,
                      status_callback=session.status_callback)


def status_line(frame) -> str:
    """``t 1.25 s | level -23.4 dB | latency 107 ms | phone a``."""
    return (f"t {frame.time_s:6.2f} s | level {frame.level_db:6.1f} dB | latency "
            f"{1000 * frame.latency_s:4.0f} ms | phone {frame.phone}")


def run(args: argparse.Namespace) -> int:
    from pipeline.codebook.model import load_model  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.live.session import (
        LiveSession,
        save_live_take,
    )  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.live.streaming import LiveSynthesizer  # deferred: CLI start-up, facelab --help loads no stage

    model_path = default_model(args.model)
    model = load_model(model_path)
    hmm = load_aligner(args.aligner, model_path)
    synth = LiveSynthesizer(model, hmm, bigram=load_or_train_bigram(args.bigram, model_path, hmm),
                            lookahead_s=args.lookahead)
    session = LiveSession(synth, max_seconds=args.seconds)
    source = _source(args, session)
    stop: list[str] = []
    previous = signal.signal(signal.SIGINT, lambda *_: stop.append("stopped with Ctrl-C"))
    tty, shown, last_print = sys.stdout.isatty(), 0, -1.0
    try:
        source.start()
        print(f"live: {getattr(source, 'name', 'input')} → {model_path} (look-ahead "
              f"{1000 * synth.lookahead_s:.0f} ms); Ctrl-C stops", file=sys.stderr)
        while not stop and not (session.ended and not session.pending):
            frames = session.process(timeout_s=0.05)
            for status in session.statuses[shown:]:
                print(f"live: {status.message}", file=sys.stderr)
            shown = len(session.statuses)
            if frames and frames[-1].time_s - last_print >= args.every:
                last_print = frames[-1].time_s
                print(status_line(frames[-1]), end="\r" if tty else "\n", flush=True)
    finally:
        source.stop()
        signal.signal(signal.SIGINT, previous)
    session.finish()
    if tty:
        print()
    for status in session.statuses[shown:]:
        if status.kind != "ended":
            print(f"live: {status.message}", file=sys.stderr)
    how = stop[0] if stop else ("input ended" if session.ended else "done")
    print(f"live: {how}; {session.duration_s:.2f} s captured, {len(session.frames)} frames")
    if args.save is not None:
        path = save_live_take(session, args.save, model, notes=tuple(stop))
        print(f"written take {path.parent} ({path.name}, live.wav, live.fap, live.c3d)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("live", help="animate the face from a microphone in real time",
                       description="Streaming synthesis without a transcript: phones recognised "
                                   "with a short look-ahead, the codebook weighting per frame, "
                                   "causal smoothing. Prints level, latency and phone; Ctrl-C "
                                   "stops and keeps what was captured (with --save).")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--input", metavar="DEVICE", default=None,
                        help="sounddevice input index or name (default: the default input)")
    source.add_argument("--file", type=Path, metavar="WAV", default=None,
                        help="play a recording through the live path instead of a microphone")
    p.add_argument("--model", type=Path, default=None, metavar="M",
                   help="model from `facelab train` (default results/model/codebook)")
    p.add_argument("--aligner", type=Path, default=None, metavar="A",
                   help="phone HMMs (default: 'aligner' beside the model)")
    p.add_argument("--bigram", type=Path, default=None, metavar="B",
                   help=f"phone bigram .json, or a corpus folder to count one from (saved as "
                        f"{BIGRAM_NAME} beside the model; default: that file if it exists)")
    p.add_argument("--save", type=Path, default=None, metavar="DIR", help="keep the take here")
    p.add_argument("--seconds", type=float, default=None, metavar="S", help="stop after S s")
    p.add_argument("--lookahead", type=float, default=0.01, metavar="S",
                   help="phone decision look-ahead, s (default 0.01, pipeline.live.streaming.LIVE_LOOKAHEAD_S)")
    p.add_argument("--block", type=float, default=0.01, metavar="S",
                   help="audio block length, s (default 0.01)")
    p.add_argument("--fast", action="store_true",
                   help="with --file: play as fast as possible instead of in real time")
    p.add_argument("--every", type=float, default=0.25, metavar="S",
                   help="print the status line every S s of input (default 0.25)")
    p.set_defaults(func=run)
