"""The calibration wizard: collect board views, compute the stereo calibration, save it.

Consumes board views — image pairs captured from the chosen cameras, or a folder of
``left_NNN.png`` / ``right_NNN.png`` pairs with its ``board.toml`` (a study's ``rig/board``,
:attr:`~pipeline.study.layout.StudyLayout.board_dir`); produces the calibration file it is
given (a study's ``rig/calibration.yaml``; FORMATS.md §1, written atomically by
:func:`pipeline.formats.calibration.write_calibration`). The calibration
(:func:`pipeline.capture.stereo_calibration.calibrate_stereo_images`) runs as a job with progress and cancel;
the table shows each view's RMS error (left, right, stereo) and corner count, the summary the
overall RMS and the baseline, and a refused calibration shows the reason from the
:class:`~pipeline.core.errors.FacelabError`. Unticking a view drops it from the next computation.
Keys: Space capture a view, Ctrl+O load a folder, Ctrl+Return compute, Delete drop the
selected views, Ctrl+S save, Escape cancel the job or close.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

import cv2
import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QAbstractItemView,
    QApplication,
    QDialog,
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QProgressBar,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.jobs import JobRunner
from pipeline.capture.live_sources import LiveSources
from pipeline.capture.stereo_calibration import (
    CalibrationBoard,
    calibrate_stereo_images,
    find_image_pairs,
    read_board,
)
from pipeline.core.errors import FacelabError
from pipeline.formats.calibration import write_calibration
from pipeline.study.layout import StudyLayout

log = logging.getLogger(__name__)

COLUMNS = ("View", "Use", "Left RMS (px)", "Right RMS (px)", "Stereo RMS (px)", "Corners", "Note")
GOOD, BAD = "color: #1b7a1b; font-weight: bold", "color: #b00020; font-weight: bold"


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) BGR image of ``path``; a FacelabError when it is not an image."""
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise FacelabError("cannot be read as an image", path=path)
    return image


def _cell(text: str, *, number: bool = False) -> QTableWidgetItem:
    item = QTableWidgetItem(text)
    item.setFlags(Qt.ItemFlag.ItemIsSelectable | Qt.ItemFlag.ItemIsEnabled)
    if number:
        item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
    return item


class CalibrationWizard(QDialog):
    """Board views → calibration.yaml (see the module docstring).

    Parameters
    ----------
    calibration_path
        Where the calibration is saved (a study's ``StudyLayout.calibration``).
    board_dir
        A folder of board views loaded at the start when it exists (a study's
        ``StudyLayout.board_dir``); None: views come from the cameras or a chosen folder.
    choice
        The Record tab's :class:`~pipeline.capture.live_sources.CaptureChoice`, for capturing views from
        cameras; None or a virtual take: views come from a folder only.
    synchronous
        Run the calibration job on the calling thread (tests).
    max_rms_px, min_views
        The quality gate of :func:`~pipeline.capture.stereo_calibration.calibrate_stereo_images`.
    """

    def __init__(self, calibration_path: str | Path, *, board_dir: str | Path | None = None,
                 choice=None, run_job=None, synchronous: bool = False, max_rms_px: float = 0.5,
                 min_views: int = 8, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Calibrate the stereo rig")
        self.calibration_path = Path(calibration_path)
        self.choice = choice
        self.max_rms_px, self.min_views = max_rms_px, min_views
        self.board: CalibrationBoard = CalibrationBoard()
        self.names: list[str] = []
        self.pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self.result = None
        self.refusal = ""
        self._live = None
        self.runner = JobRunner(self, synchronous=synchronous)
        self.runner.progressed.connect(self._on_progress)
        self.runner.succeeded.connect(self._on_result)
        self.runner.failed.connect(self._on_refused)
        self.runner.finished.connect(self._on_finished)
        self._build()
        if board_dir is not None and Path(board_dir).is_dir():
            self.load_folder(Path(board_dir))

    # --- layout ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.source = QLabel(self)
        self.capture_button = QPushButton("Capture view (Space)", self)
        self.capture_button.clicked.connect(self.capture_view)
        cameras = self.choice is not None and self.choice.mode != "virtual"
        self.capture_button.setEnabled(cameras)
        if not cameras:
            self.capture_button.setToolTip("Choose real cameras in the Record tab to capture "
                                           "views; a virtual take shows a face, not a board")
        load = QPushButton("Load folder… (Ctrl+O)", self)
        load.clicked.connect(self.ask_folder)
        self.table = QTableWidget(0, len(COLUMNS), self)
        self.table.setHorizontalHeaderLabels(COLUMNS)
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.summary = QLabel("Not computed yet.", self)
        self.summary.setWordWrap(True)
        self.reason = QLabel(self)
        self.reason.setWordWrap(True)
        self.reason.setStyleSheet(BAD)
        self.progress = QProgressBar(self)
        self.progress.setRange(0, 1000)
        self.compute_button = QPushButton("Compute (Ctrl+Return)", self)
        self.compute_button.clicked.connect(self.compute)
        self.cancel_button = QPushButton("Cancel job", self)
        self.cancel_button.clicked.connect(self.runner.cancel)
        self.cancel_button.setEnabled(False)
        self.save_button = QPushButton("Save calibration.yaml (Ctrl+S)", self)
        self.save_button.clicked.connect(self.save)
        self.save_button.setEnabled(False)
        close = QPushButton("Close", self)
        close.clicked.connect(self.reject)
        top = QHBoxLayout()
        top.addWidget(self.source, 1)
        top.addWidget(self.capture_button)
        top.addWidget(load)
        buttons = QHBoxLayout()
        buttons.addWidget(self.progress, 1)
        for button in (self.compute_button, self.cancel_button, self.save_button, close):
            buttons.addWidget(button)
        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addWidget(self.table, 1)
        layout.addWidget(self.summary)
        layout.addWidget(self.reason)
        layout.addLayout(buttons)
        for keys, slot in (("Space", self.capture_view), ("Ctrl+O", self.ask_folder),
                           ("Ctrl+Return", self.compute), ("Delete", self.drop_selected),
                           ("Ctrl+S", self.save)):
            QShortcut(QKeySequence(keys), self, activated=slot)
        self.resize(900, 560)

    # --- views ----------------------------------------------------------------------------
    def ask_folder(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Folder of board image pairs",
                                                  str(self.calibration_path.parent))
        if folder:
            self.load_folder(folder)

    def load_folder(self, folder: str | Path) -> None:
        """Use the image pairs of ``folder`` (and its ``board.toml``) as the views."""
        folder = Path(folder)
        try:
            items = find_image_pairs(folder)
            board = read_board(folder / "board.toml") if (folder / "board.toml").is_file() else self.board
            pairs = [(read_image(lp), read_image(rp)) for _, lp, rp in items]
        except FacelabError as error:
            self._on_refused(str(error))
            return
        self.board, self.names, self.pairs = board, [n for n, _, _ in items], pairs
        self.source.setText(f"{len(pairs)} views from {folder} · board {board.description()}")
        self._invalidate()
        self._fill_table()

    def capture_view(self) -> None:
        """Grab a frame pair from the chosen cameras and add it as a view."""
        if not self.capture_button.isEnabled():
            return

        try:
            if self._live is None:
                self._live = LiveSources(self.choice)
                self._live.open()
            pair = None
            for _ in range(30):
                pair = self._live.read_pair()
                if pair is not None:
                    break
            if pair is None:
                raise FacelabError("the cameras delivered no frame pair", field="cameras")
        except FacelabError as error:
            self._on_refused(str(error))
            return
        name = f"{len(self.names):03d}"
        while name in self.names:
            name = f"{int(name) + 1:03d}"
        self.names.append(name)
        self.pairs.append((pair[0].copy(), pair[1].copy()))
        self.source.setText(f"{len(self.pairs)} views captured from the cameras")
        self._invalidate()
        self._fill_table()

    def used(self) -> list[bool]:
        return [self.table.item(row, 1).checkState() == Qt.CheckState.Checked
                for row in range(self.table.rowCount())]

    def set_used(self, name: str, used: bool) -> None:
        row = self.names.index(name)
        self.table.item(row, 1).setCheckState(Qt.CheckState.Checked if used else Qt.CheckState.Unchecked)

    def drop_selected(self) -> None:
        for index in self.table.selectionModel().selectedRows():
            self.set_used(self.names[index.row()], False)

    def _fill_table(self) -> None:
        used = self.used() if self.table.rowCount() == len(self.names) else [True] * len(self.names)
        result = self.result
        errors = {}
        if result is not None:
            errors = {n: (e, c) for n, e, c in zip(result.views.names, result.views.rms_px,
                                                    result.views.n_corners)}
            skipped = dict(result.skipped)
        else:
            skipped = {}
        self.table.setRowCount(len(self.names))
        for row, name in enumerate(self.names):
            use = _cell("")
            use.setFlags(use.flags() | Qt.ItemFlag.ItemIsUserCheckable)
            use.setCheckState(Qt.CheckState.Checked if used[row] else Qt.CheckState.Unchecked)
            cells = [_cell(name), use]
            if name in errors:
                (left, right, stereo), corners = errors[name]
                cells += [_cell(f"{left:.3f}", number=True), _cell(f"{right:.3f}", number=True),
                          _cell(f"{stereo:.3f}", number=True), _cell(str(int(corners)), number=True)]
            else:
                cells += [_cell("") for _ in range(4)]
            cells.append(_cell(skipped.get(name, "")))
            for column, cell in enumerate(cells):
                self.table.setItem(row, column, cell)

    def _invalidate(self) -> None:
        self.result, self.refusal = None, ""
        self.save_button.setEnabled(False)
        self.reason.setText("")
        self.summary.setText("Not computed yet." if self.pairs else "No views yet.")

    # --- compute and save -----------------------------------------------------------------
    def compute(self):
        """Calibrate from the ticked views, as a job; returns the job runner."""
        if self.runner.is_running():
            return self.runner
        if self._live is not None:
            self._live.close()
            self._live = None
        drop = [n for n, use in zip(self.names, self.used()) if not use]
        self.reason.setText("")
        self.summary.setText("Computing…")
        self.save_button.setEnabled(False)
        self.compute_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.runner.start(calibrate_stereo_images, list(self.pairs), self.board, names=list(self.names),
                          drop=drop, max_rms_px=self.max_rms_px,
                          min_views=self.min_views,
                          title="Calibrating the rig")
        return self.runner

    def _on_progress(self, fraction: float, message: str) -> None:
        self.progress.setValue(int(1000 * fraction))
        self.progress.setFormat(f"{message} %p %")

    def _on_result(self, result) -> None:
        self.result, self.refusal = result, ""
        cal = result.calibration
        notes = "; ".join(result.warnings)
        self.summary.setText(f"Overall stereo RMS {cal.rms_px:.3f} px over {len(result.views.names)} "
                             f"views · baseline {cal.baseline_mm:.2f} mm · focal "
                             f"{cal.K1[0, 0]:.1f} / {cal.K2[0, 0]:.1f} px"
                             + (f"\n{notes}" if notes else ""))
        self.summary.setStyleSheet(GOOD)
        self.save_button.setEnabled(True)
        self._fill_table()

    def _on_refused(self, message: str) -> None:
        self.result, self.refusal = None, message
        self.summary.setText("Refused: the calibration is not good enough to save.")
        self.summary.setStyleSheet("")
        self.reason.setText(message)
        self.save_button.setEnabled(False)
        self._fill_table()

    def _on_finished(self) -> None:
        self.compute_button.setEnabled(True)
        self.cancel_button.setEnabled(False)
        if self.runner.cancel_requested() or (self.result is None and not self.refusal):
            self.summary.setText("Cancelled.")

    def save(self) -> Path | None:
        """Write the calibration file; returns its path (None when there is nothing good)."""

        if self.result is None:
            return None
        path = self.calibration_path
        write_calibration(self.result.calibration, path)
        self.summary.setText(self.summary.text().split("\n")[0] + f"\nSaved {path}")
        log.info("Saved %s", path)
        return path

    def reject(self) -> None:
        if self.runner.is_running():
            self.runner.cancel()
            return
        if self._live is not None:
            self._live.close()
            self._live = None
        super().reject()


def _demo() -> None:  # python -m app.calibration_wizard STUDY_DIR


    app = QApplication.instance() or QApplication(sys.argv)
    study = StudyLayout(Path(sys.argv[1] if len(sys.argv) > 1 else "."))
    wizard = CalibrationWizard(study.calibration, board_dir=study.board_dir)
    wizard.show()
    app.exec()


if __name__ == "__main__":
    _demo()
