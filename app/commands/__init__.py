"""The ``facelab`` subcommands: one module each, with ``register(subparsers)``.

A command module parses nothing itself: ``register`` adds its parser and sets ``func`` to a
function ``(args) -> exit status`` that calls pipeline functions with a progress bar.
"""
from __future__ import annotations

import contextlib
import sys
import time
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

    if not sys.stderr.isatty():                  # a log or a pipe: a line per step, no bar
        yield _progress_lines(description)
        return
    bar = tqdm(total=1000, desc=description, unit="‰", leave=True, file=sys.stderr,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} {postfix}")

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


def _progress_lines(description: str) -> Callable[[float, str], None]:
    """Progress as plain lines on stderr, where a bar cannot redraw (CI logs, ``make demo | tee``):
    a line when the step's message changes or another 10 % is done, at most one every 2 s (the
    first after 2 s: a command that fails at once prints only its error)."""
    started = time.monotonic()
    state = {"tenth": -1, "message": "", "at": started}

    def update(fraction: float, message: str = "") -> None:
        now = time.monotonic()
        tenth = int(10 * min(max(fraction, 0.0), 1.0))
        changed = bool(message) and message != state["message"]
        if (tenth > state["tenth"] or changed) and (now - state["at"] >= 2.0 or tenth >= 10):
            state.update(tenth=tenth, message=message or state["message"], at=now)
            print(f"{description}: {100 * fraction:3.0f}% {state['message']} "
                  f"({now - started:.0f} s)", file=sys.stderr, flush=True)
    return update
