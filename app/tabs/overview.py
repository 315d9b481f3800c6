"""The study overview tab: recordings, speakers, what has been computed, and problems.

Consumes :class:`pipeline.study.summary.StudySummary` (computed by ``summarize_study`` as a job and
kept by the :class:`~app.study_model.StudyModel`); produces nothing but a view.
"""
from __future__ import annotations

import logging

from PySide6.QtCore import Qt
from PySide6.QtGui import QColor, QFont
from PySide6.QtWidgets import (
    QAbstractItemView,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSplitter,
    QStackedWidget,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

import pipeline.study.summary
from app.jobs import JobRunner
from app.tabs.context import TabContext
from pipeline.core.errors import CancelFn, ProgressFn
from pipeline.study.summary import StudySummary

log = logging.getLogger(__name__)

STAGES = ("calibration", "tracking", "corpus", "alignment", "model", "evaluation")
RECORDING_COLUMNS = ("Name", "Speaker", "Frames", "fps", "Duration (s)", "Utterances", "Complete")
SPEAKER_COLUMNS = ("Speaker", "Kind", "Utterances", "Duration (s)")
YES, NO = "✓", "—"


def summarize(path: str, *, progress: ProgressFn | None = None,
              cancel: CancelFn | None = None) -> StudySummary:
    """:func:`pipeline.study.summary.summarize_study`, looked up at each call (tests replace it)."""
    return pipeline.study.summary.summarize_study(path, progress=progress, cancel=cancel)


def format_duration(seconds: float) -> str:
    """``75.2`` → ``"1 min 15 s"``; ``9.5`` → ``"9.5 s"``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest} s" if minutes < 60 else f"{minutes // 60} h {minutes % 60} min"


class _NumberItem(QTableWidgetItem):
    """A table cell that shows formatted text and sorts by its number."""

    def __init__(self, value: float, text: str) -> None:
        super().__init__(text)
        self.value = value
        self.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)

    def __lt__(self, other: QTableWidgetItem) -> bool:
        if isinstance(other, _NumberItem):
            return self.value < other.value
        return super().__lt__(other)


def _item(value, fmt: str = "") -> QTableWidgetItem:
    item = _NumberItem(value, format(value, fmt)) if fmt else QTableWidgetItem(str(value))
    item.setFlags(Qt.ItemFlag.ItemIsSelectable | Qt.ItemFlag.ItemIsEnabled)
    return item


def _table(columns: tuple[str, ...]) -> QTableWidget:
    table = QTableWidget(0, len(columns))
    table.setHorizontalHeaderLabels(columns)
    table.verticalHeader().setVisible(False)
    table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
    table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
    table.setAlternatingRowColors(True)
    header = table.horizontalHeader()
    header.setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
    header.setStretchLastSection(True)
    header.setSortIndicator(0, Qt.SortOrder.AscendingOrder)
    rows = table.verticalHeader()
    rows.setDefaultSectionSize(table.fontMetrics().height() + 8)
    return table


class OverviewTab(QWidget):
    """What is in the open study; refreshed when a study opens or changes, or on request."""

    title = "Overview"

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context = context
        self.model = context.model
        self._runner: JobRunner | None = None
        self._pending = False
        self.stack = QStackedWidget(self)
        self.empty = QLabel("No study is open.\n\nUse File ▸ Open study… to open a study folder, "
                            "or File ▸ Build demo lab… to make one.", self)
        self.empty.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.empty.setWordWrap(True)
        self.stack.addWidget(self.empty)
        self.stack.addWidget(self._build_study_page())
        layout = QVBoxLayout(self)
        layout.addWidget(self.stack)
        self.model.studyOpened.connect(lambda _path: self.refresh())
        self.model.studyChanged.connect(self.refresh)
        self.model.summaryChanged.connect(self.show_summary)
        self.model.studyClosed.connect(self._on_closed)
        if self.model.path is not None:
            self.refresh()

    # --- layout ---------------------------------------------------------------------------
    def _build_study_page(self) -> QWidget:
        page = QWidget(self)
        self.heading = QLabel(page)
        font = QFont(self.heading.font())
        font.setPointSizeF(font.pointSizeF() * 1.4)
        font.setBold(True)
        self.heading.setFont(font)
        self.path_label = QLabel(page)
        self.path_label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.totals = QLabel(page)
        self.status = QLabel(page)
        self.refresh_button = QPushButton("Refresh", page)
        self.refresh_button.setToolTip("Read the study folder again (F5)")
        self.refresh_button.setShortcut("F5")
        self.refresh_button.clicked.connect(self.refresh)
        top = QHBoxLayout()
        names = QVBoxLayout()
        names.addWidget(self.heading)
        names.addWidget(self.path_label)
        names.addWidget(self.totals)
        top.addLayout(names, 1)
        top.addWidget(self.status)
        top.addWidget(self.refresh_button, 0, Qt.AlignmentFlag.AlignTop)

        self.recordings = _table(RECORDING_COLUMNS)
        self.speakers = _table(SPEAKER_COLUMNS)
        self.computed_box = QGroupBox("Computed", page)
        self.computed_grid = QGridLayout(self.computed_box)
        self.computed_labels: dict[str, QLabel] = {}
        self.problems = QListWidget(page)
        self.problems.setWordWrap(True)
        self.problems.setAlternatingRowColors(True)
        self.problems.setSpacing(1)
        self.problems_box = QGroupBox("Problems", page)
        QVBoxLayout(self.problems_box).addWidget(self.problems)

        tables = QSplitter(Qt.Orientation.Vertical, page)
        tables.addWidget(_boxed("Recordings", self.recordings))
        tables.addWidget(_boxed("Speakers", self.speakers))
        tables.setStretchFactor(0, 3)
        tables.setStretchFactor(1, 2)
        side = QWidget(page)
        side_layout = QVBoxLayout(side)
        side_layout.setContentsMargins(0, 0, 0, 0)
        side_layout.addWidget(self.computed_box)
        side_layout.addWidget(self.problems_box, 1)
        body = QSplitter(Qt.Orientation.Horizontal, page)
        body.addWidget(tables)
        body.addWidget(side)
        body.setStretchFactor(0, 3)
        body.setStretchFactor(1, 2)
        layout = QVBoxLayout(page)
        layout.addLayout(top)
        layout.addWidget(body, 1)
        return page

    # --- behaviour ------------------------------------------------------------------------
    def refresh(self) -> None:
        """Compute the summary of the open study again, as a job."""
        path = self.model.path
        if path is None:
            self._show_empty()
            return
        self.stack.setCurrentIndex(1)
        if self.model.summary is None:
            self.heading.setText(path.name)
            self.path_label.setText(str(path))
        if self._runner is not None and self._runner.is_running():
            self._pending = True
            return
        self._pending = False
        self.status.setText("Reading the study…")
        self.refresh_button.setEnabled(False)
        self._runner = self.context.job(summarize, str(path), title="Reading study",
                                        on_success=self.model.set_summary)
        if self._runner.is_running():
            self._runner.finished.connect(self._on_finished)
        else:
            self._on_finished()

    def _on_finished(self) -> None:
        self.status.setText("")
        self.refresh_button.setEnabled(True)
        if self._pending:
            self.refresh()

    def show_summary(self) -> None:
        summary = self.model.summary
        if summary is None:
            return
        self.stack.setCurrentIndex(1)
        self.heading.setText(summary.name or summary.path.name)
        self.path_label.setText(str(summary.path))
        truth = " · demo ground truth present" if summary.has_truth else ""
        self.totals.setText(f"{len(summary.recordings)} recording(s) · "
                            f"{len(summary.speakers)} speaker(s) · "
                            f"{summary.n_utterances} utterance(s) · "
                            f"{format_duration(summary.total_audio_s)} of audio{truth}")
        self._fill_recordings(summary)
        self._fill_speakers(summary)
        self._fill_computed(summary.computed)
        self._fill_problems(summary.problems)

    def _fill_recordings(self, summary: StudySummary) -> None:
        table = self.recordings
        table.setSortingEnabled(False)
        table.setRowCount(len(summary.recordings))
        for row, rec in enumerate(summary.recordings):
            cells = (_item(rec.name), _item(rec.speaker), _item(rec.n_frames, "d"),
                     _item(rec.fps, "g"), _item(rec.duration_s, ".2f"), _item(rec.n_utterances, "d"),
                     _item(YES if rec.complete else "no — stopped early"))
            if not rec.complete:
                cells[-1].setForeground(QColor("#b00020"))
            for column, cell in enumerate(cells):
                table.setItem(row, column, cell)
        table.setSortingEnabled(True)

    def _fill_speakers(self, summary: StudySummary) -> None:
        table = self.speakers
        table.setSortingEnabled(False)
        table.setRowCount(len(summary.speakers))
        for row, spk in enumerate(summary.speakers):
            cells = (_item(spk.speaker), _item(spk.kind), _item(spk.n_utterances, "d"),
                     _item(spk.duration_s, ".1f"))
            for column, cell in enumerate(cells):
                table.setItem(row, column, cell)
        table.setSortingEnabled(True)

    def _fill_computed(self, computed: dict[str, bool]) -> None:
        while self.computed_grid.count():
            widget = self.computed_grid.takeAt(0).widget()
            if widget is not None:
                widget.deleteLater()
        self.computed_labels = {}
        names = list(STAGES) + [k for k in computed if k not in STAGES]
        for row, name in enumerate(names):
            done = bool(computed.get(name, False))
            mark = QLabel(YES if done else NO)
            mark.setStyleSheet("color: #1b7a1b; font-weight: bold" if done else "color: #777")
            self.computed_grid.addWidget(QLabel(name.capitalize()), row, 0)
            self.computed_grid.addWidget(mark, row, 1)
            self.computed_labels[name] = mark
        self.computed_grid.setColumnStretch(0, 1)

    def _fill_problems(self, problems: tuple[str, ...]) -> None:
        self.problems.clear()
        self.problems_box.setTitle(f"Problems ({len(problems)})" if problems else "Problems")
        if not problems:
            item = QListWidgetItem("No problems found.")
            item.setForeground(QColor("#777"))
            self.problems.addItem(item)
            return
        self.problems.addItems(list(problems))

    def _on_closed(self) -> None:
        self._pending = False
        if self._runner is not None:
            self._runner.cancel()
        self._show_empty()

    def _show_empty(self) -> None:
        self.stack.setCurrentIndex(0)

    def problem_texts(self) -> list[str]:
        """The problems shown (for tests and scripts)."""
        summary = self.model.summary
        return list(summary.problems) if summary is not None else []


def _boxed(title: str, widget: QWidget) -> QGroupBox:
    box = QGroupBox(title)
    QVBoxLayout(box).addWidget(widget)
    return box
