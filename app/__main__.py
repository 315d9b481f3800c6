"""``python -m app [STUDY]``: open facelab's window, optionally on a study folder."""
from __future__ import annotations

import argparse
import sys

from app.main_window import run_gui


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app", description="Open facelab's window.")
    parser.add_argument("study", nargs="?", help="a study folder to open")
    args, qt_args = parser.parse_known_args(argv)
    return run_gui(args.study, argv=[sys.argv[0], *qt_args])


if __name__ == "__main__":
    sys.exit(main())
