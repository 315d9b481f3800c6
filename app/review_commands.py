"""Undo commands for tracking corrections, and the editor of one take's tracks they act on.

Consumes correction values of :mod:`pipeline.tracking.corrections`; produces :class:`TakeEditor` (the
open take: automatic tracks with its corrections log replayed, the current tracks, a
``tracksEdited(frames)`` signal) and :class:`CorrectionCommand` (a ``QUndoCommand`` that
applies a correction on redo and its inverse on undo; every application is appended to the
take's log at once, so a crash loses nothing).
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoCommand

from pipeline.tracking import corrections
from pipeline.tracking.track_store import Tracks2D, read_tracks


def _frames_of(correction) -> tuple[int, ...]:
    """The frames a correction touches (for partial refreshes)."""
    if isinstance(correction, corrections.MoveMarker):
        return (correction.frame,)
    if isinstance(correction, (corrections.MarkMissing, corrections.SwapLabels,
                               corrections.SetSamples)):
        return tuple(correction.frames)
    if isinstance(correction, corrections.InterpolateGap):
        return tuple(range(correction.first, correction.last + 1))
    if isinstance(correction, corrections.Retrack):
        return tuple(correction.samples.frames)
    return ()


class TakeEditor(QObject):
    """The tracks of one take under correction.

    Parameters
    ----------
    stem
        ``OUT/NAME`` of the take's ``NAME.tracks2d.*`` files.
    """

    tracksEdited = Signal(object)     # tuple of frame indices that changed

    def __init__(self, stem: str | Path, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.stem = Path(stem)
        self.base = read_tracks(self.stem)
        self.log, self.tracks, self.dropped_bytes = corrections.open_log(self.stem, self.base)

    def apply(self, correction, *, action: str = "do"):
        """Apply ``correction``, log it, emit ``tracksEdited``; return its inverse."""
        self.tracks, inverse = corrections.apply(self.tracks, correction)
        self.log.append(correction, action=action)
        self.tracksEdited.emit(_frames_of(correction))
        return inverse

    @property
    def current(self) -> Tracks2D:
        return self.tracks


class CorrectionCommand(QUndoCommand):
    """One correction as one undo step (a whole drag is one :class:`MoveMarker`)."""

    def __init__(self, editor: TakeEditor, correction, text: str) -> None:
        super().__init__(text)
        self.editor = editor
        self.correction = correction
        self.inverse = None
        self._done_once = False

    def redo(self) -> None:
        action = "redo" if self._done_once else "do"
        self.inverse = self.editor.apply(self.correction, action=action)
        self._done_once = True

    def undo(self) -> None:
        self.editor.apply(self.inverse, action="undo")
