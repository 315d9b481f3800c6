"""``facelab gui``: open the workbench window (the only command that imports Qt)."""
from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    from app.main_window import run_gui  # deferred: CLI start-up, facelab --help loads no stage

    return run_gui(args.study)


def register(sub) -> None:
    p = sub.add_parser("gui", help="open the workbench window",
                       description="Open the facelab window, optionally on a study folder.")
    p.add_argument("study", nargs="?", default=None, help="study folder to open")
    p.set_defaults(func=run)
