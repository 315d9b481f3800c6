"""The ``facelab`` command line: the same pipeline functions the GUI calls.

Each subcommand is a module of :mod:`app.commands`. A :class:`pipeline.core.errors.FacelabError`
becomes a one-line message and exit status 2; nothing here prints a traceback for bad input.
Qt is imported only by ``facelab gui``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from app.commands import COMMAND_MODULES
from pipeline import __version__
from pipeline.core.errors import CancelledError, FacelabError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="facelab",
        description="Speech-driven 3-D MPEG-4 facial animation workbench (Turkish first).")
    parser.add_argument("--version", action="version", version=f"facelab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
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
