"""The ``facelab`` subcommands: one module each, with ``register(subparsers)``.

A command module parses nothing itself: ``register`` adds its parser and sets ``func`` to a
function ``(args) -> exit status`` that calls pipeline functions with a progress bar.
"""
from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

#: Modules whose ``register(subparsers)`` adds a subcommand, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "app.commands.demo",
    "app.commands.gui",
    "app.commands.validate",
    "app.commands.calibrate",
    "app.commands.record",
    "app.commands.track",
    "app.commands.corpus",
    "app.commands.features",
    "app.commands.align",
    "app.commands.import_textgrid",
    "app.commands.train",
    "app.commands.synthesize",
    "app.commands.live",
    "app.commands.fap",
    "app.commands.export_video",
    "app.commands.say",
    "app.commands.evaluate",
    "app.commands.sweep",
)


def add_knots_option(parser) -> None:
    """``--knots M``: the smoothing B-spline's knot spacing (paper section 3.6; None = the default)."""
    parser.add_argument("--knots", type=int, default=None, metavar="M",
                        help="B-spline knot every M frames when smoothing (default: the model's "
                             "setting; a new model gets the paper's m = 3)")


@contextlib.contextmanager
def progress_bar(description: str) -> Iterator[Callable[[float, str], None]]:
    """A tqdm bar on stderr driven by a pipeline ``progress(fraction, message)`` callback."""
    from tqdm import tqdm  # deferred: CLI start-up, facelab --help loads no stage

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


