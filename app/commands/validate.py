"""``facelab validate``: check any file or folder of FORMATS.md and report every problem."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def run(args: argparse.Namespace) -> int:
    from pipeline.study.validate import validate_path  # deferred: CLI start-up, facelab --help loads no stage

    problems = validate_path(args.path)
    if not problems:
        print(f"{args.path}: no problems found")
        return 0
    for problem in problems:
        print(problem, file=sys.stderr)
    print(f"{args.path}: {len(problems)} problem(s)", file=sys.stderr)
    return 1


def register(sub) -> None:
    p = sub.add_parser("validate", help="check any facelab file or folder against FORMATS.md",
                       description="Check a file or folder (calibration, markers, recording, C3D, "
                                   "quality CSV, TextGrid, corpus, evaluation JSON, study) and "
                                   "report every problem. Exit status 1 when there are problems.")
    p.add_argument("path", type=Path)
    p.set_defaults(func=run)
