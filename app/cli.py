"""The ``facelab`` command line: the same pipeline functions the GUI calls.

Each subcommand lives in a small ``_cmd_*`` function that parses nothing itself: argparse hands
it the options, it calls one pipeline function with a progress bar, and prints a summary.
A :class:`pipeline.errors.FacelabError` becomes a one-line message and exit status 2; nothing
here prints a traceback for bad input. Qt is imported only by ``facelab gui``.
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import Callable, Iterator, Sequence

from pipeline import __version__
from pipeline.errors import CancelledError, FacelabError


@contextlib.contextmanager
def progress_bar(description: str) -> Iterator[Callable[[float, str], None]]:
    """A tqdm bar on stderr driven by a pipeline ``progress(fraction, message)`` callback."""
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=description, unit="‰", leave=True, file=sys.stderr,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} {postfix}",
               disable=None)

    def update(fraction: float, message: str = "") -> None:
        target = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        if target > bar.n:
            bar.update(target - bar.n)
        if message:
            bar.set_postfix_str(message[:40], refresh=False)

    try:
        yield update
    finally:
        bar.close()


def _cmd_demo(args: argparse.Namespace) -> int:
    from pipeline.demo.build import build_demo, describe_demo

    with progress_bar("demo lab") as progress:
        study = build_demo(args.out, utterances=args.utterances, voices=args.voices,
                           seed=args.seed, progress=progress, overwrite=args.force)
    print(describe_demo(study))
    return 0


def _cmd_gui(args: argparse.Namespace) -> int:
    from app.main_window import run_gui  # Qt is imported only here

    return run_gui(args.study)


def _cmd_validate(args: argparse.Namespace) -> int:
    from pipeline.validate import validate_path

    problems = validate_path(args.path)
    if not problems:
        print(f"{args.path}: no problems found")
        return 0
    for problem in problems:
        print(problem, file=sys.stderr)
    print(f"{args.path}: {len(problems)} problem(s)", file=sys.stderr)
    return 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="facelab",
        description="Speech-driven 3-D MPEG-4 facial animation workbench (Turkish first).")
    parser.add_argument("--version", action="version", version=f"facelab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="build the demo lab: recordings with known ground truth",
                       description="Build a demo study (stereo video, audio, calibration board "
                                   "views, audio-only voices and ground truth) from a seed.")
    p.add_argument("--out", type=Path, default=Path("demo-study"), help="study folder to write")
    p.add_argument("--utterances", type=int, default=40, help="sentences read (default 40)")
    p.add_argument("--voices", type=int, default=4, help="audio-only voices (default 4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--force", action="store_true", help="replace an existing demo study")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("gui", help="open the workbench window",
                       description="Open the facelab window, optionally on a study folder.")
    p.add_argument("study", nargs="?", default=None, help="study folder to open")
    p.set_defaults(func=_cmd_gui)

    p = sub.add_parser("validate", help="check any facelab file or folder against FORMATS.md",
                       description="Check a file or folder (calibration, markers, recording, C3D, "
                                   "quality CSV, TextGrid, corpus, evaluation JSON, study) and "
                                   "report every problem. Exit status 1 when there are problems.")
    p.add_argument("path", type=Path)
    p.set_defaults(func=_cmd_validate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except FacelabError as error:
        print(f"facelab {args.command}: error: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, CancelledError):
        print(f"facelab {args.command}: cancelled", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
