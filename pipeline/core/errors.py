"""The one error type that facelab shows to users.

A :class:`FacelabError` names the file, the field and the problem, so the CLI can print it
and exit non-zero and the GUI can show it in a dialog, never as a traceback.
"""
from __future__ import annotations

from collections.abc import Callable
from os import PathLike

#: A long stage's progress callback: ``progress(fraction 0–1, message)``.
ProgressFn = Callable[[float, str], None]
#: A long stage's cancel callback: ``cancel() -> True`` asks it to stop (:func:`check_cancel`).
CancelFn = Callable[[], bool]


class FacelabError(Exception):
    """An error caused by input the user gave (a file, a parameter, a device).

    Parameters
    ----------
    message
        What is wrong, with the bad value (``"uses colour 'red', which is not defined under
        [colors]"``).
    path
        The file or folder concerned, if any.
    field
        The key, column, line or item within the file, if any (``"marker 'lip_upper_mid'"``).
    """

    def __init__(self, message: str, *, path: str | PathLike | None = None,
                 field: str | None = None) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.field = field
        super().__init__(str(self))

    def __str__(self) -> str:  # "markers.toml: marker 'x': uses colour 'red', ..."
        parts = [p for p in (self.path, self.field) if p]
        return ": ".join(parts + [self.message])


class CancelledError(Exception):
    """Raised inside a long stage when its ``cancel()`` callback returns True."""


def check_cancel(cancel) -> None:
    """Raise :class:`CancelledError` when ``cancel`` is given and returns True."""
    if cancel is not None and cancel():
        raise CancelledError("cancelled")


def no_progress(fraction: float, message: str = "") -> None:
    """A :data:`ProgressFn` that reports nothing (``progress or no_progress``)."""
