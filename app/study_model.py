"""The open study, as one Qt object that views ask for data and listen to.

Consumes a study folder (its paths: :class:`pipeline.study.layout.StudyLayout`, kept as
``StudyModel.layout``; its summary: :mod:`pipeline.study.summary`) and the user's preferences;
produces the signals ``studyOpened(path)``, ``studyChanged()``, ``studyClosed()``, ``summaryChanged()``
and ``recentChanged()``. It owns the :class:`QUndoStack` that later tabs push their edits on.
"""
from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoStack

import pipeline.study.summary
from app import preferences as prefs
from pipeline.core.errors import FacelabError
from pipeline.study.layout import StudyLayout, create_study

log = logging.getLogger(__name__)


class StudyModel(QObject):
    """What is open: the study folder, its summary, the undo stack and the recent-study list.

    Parameters
    ----------
    parent
        Qt parent.
    preferences_file
        Where preferences are kept; default :func:`app.preferences.preferences_path`.
    """

    studyOpened = Signal(str)
    studyChanged = Signal()
    studyClosed = Signal()
    summaryChanged = Signal()
    recentChanged = Signal()

    def __init__(self, parent: QObject | None = None, *,
                 preferences_file: str | os.PathLike | None = None) -> None:
        super().__init__(parent)
        self._preferences_file = (Path(preferences_file) if preferences_file is not None
                                  else prefs.preferences_path())
        self._preferences = prefs.load_preferences(self._preferences_file)
        self._path: Path | None = None
        self._layout: StudyLayout | None = None
        self._summary: pipeline.study.summary.StudySummary | None = None
        self.undo_stack = QUndoStack(self)

    # --- what views ask -------------------------------------------------------------------
    @property
    def path(self) -> Path | None:
        """The open study folder, or None."""
        return self._path

    @property
    def layout(self) -> StudyLayout | None:
        """Every path of the open study (:class:`~pipeline.study.layout.StudyLayout`), or None."""
        return self._layout

    @property
    def summary(self) -> pipeline.study.summary.StudySummary | None:
        """The latest summary of the open study, or None before one was computed."""
        return self._summary

    @property
    def preferences(self) -> prefs.Preferences:
        return self._preferences

    @property
    def preferences_file(self) -> Path:
        return self._preferences_file

    def recent_studies(self) -> tuple[str, ...]:
        return self._preferences.recent_studies

    def name(self) -> str:
        """The study's name (from its summary once known, else the folder name), or ""."""
        if self._summary is not None and self._summary.name:
            return self._summary.name
        return self._path.name if self._path is not None else ""

    # --- what views do --------------------------------------------------------------------
    def open_study(self, path: str | os.PathLike) -> Path:
        """Open the study folder ``path`` (closing the current one) and remember it.

        Raises
        ------
        FacelabError
            When ``path`` is not a folder or holds no ``study.toml``.
        """
        path = Path(path).expanduser().resolve()
        if not path.is_dir():
            raise FacelabError("is not a folder", path=path)
        layout = StudyLayout(path)
        if not layout.study_file.is_file():      # what is wrong inside it, the summary reports
            raise FacelabError(f"is not a study folder (it has no {layout.study_file.name})", path=path)
        self.close_study()
        self._path, self._layout = path, layout
        self._update_preferences(prefs.with_recent_study(self._preferences, path))
        log.info("Opened study %s", path)
        self.studyOpened.emit(str(path))
        return path

    def create_study(self, path: str | os.PathLike, *, name: str | None = None) -> Path:
        """Create a new study in ``path`` (through ``pipeline.study.layout.create_study``) and open it."""
        path = Path(path).expanduser().resolve()
        create_study(path, name or path.name)
        return self.open_study(path)

    def close_study(self) -> None:
        """Close the open study, if any."""
        if self._path is None:
            return
        log.info("Closed study %s", self._path)
        self._path, self._layout, self._summary = None, None, None
        self.undo_stack.clear()
        self.studyClosed.emit()

    def notify_changed(self) -> None:
        """Say that files in the study changed (a job wrote results): views refresh."""
        if self._path is not None:
            self.studyChanged.emit()

    def set_summary(self, summary: pipeline.study.summary.StudySummary) -> None:
        """Store a freshly computed summary of the open study (ignored for another folder)."""
        if self._path is None or Path(summary.path).resolve() != self._path:
            log.info("Ignoring a summary of %s: it is not the open study", summary.path)
            return
        self._summary = summary
        self.summaryChanged.emit()

    def forget_recent(self, path: str | os.PathLike) -> None:
        """Drop ``path`` from the recent-study list (it was moved or deleted)."""
        self._update_preferences(prefs.without_recent_study(self._preferences, path))

    def remember_folder(self, purpose: str, folder: str | os.PathLike) -> None:
        """Remember the last folder used for ``purpose`` (a file dialog's starting point)."""
        self._update_preferences(prefs.with_last_folder(self._preferences, purpose, folder))

    def last_folder(self, purpose: str) -> str:
        return self._preferences.last_folders.get(purpose, str(Path.home()))

    def set_window_layout(self, geometry: str, state: str) -> None:
        self._update_preferences(dataclasses.replace(
            self._preferences, window_geometry=geometry, window_state=state))

    def _update_preferences(self, new: prefs.Preferences) -> None:
        old, self._preferences = self._preferences, new
        prefs.save_preferences(new, self._preferences_file)
        if new.recent_studies != old.recent_studies:
            self.recentChanged.emit()
