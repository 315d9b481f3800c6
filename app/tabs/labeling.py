"""The Labeling tab: check and correct the marker labels of any frame of a take, then track it.

Consumes a recording of the open study, its calibration and marker layout; shows any frame's
left and right image with the marker candidates (:func:`pipeline.tracking.detection.detect_candidates`)
and the automatic labels with their confidence (:func:`pipeline.tracking.auto_labeling.label_markers`).
Produces ``results/tracking/NAME.labels.json`` (:mod:`pipeline.tracking.labels_store`), saved after every
edit, and — on Track — the take's tracking results (:func:`pipeline.tracking.take_tracking.track_take`
with the corrected labels), run as a job.

One frame of the take is the labeled frame (saved in the labels file; tracking runs forward
and backward from it, ``track_take(..., start_frame=frame)``). Any other frame shows its own
candidates and automatic labels; the first edit there (or Ctrl+L) makes it the labeled frame,
starting from its automatic labels — one undo step, which undo takes back.
Edits are :class:`pipeline.tracking.labels_store.LabelEdit` / ``ReplaceLabels`` values pushed on the
study's undo stack. Keys: Return / A assign the selected candidate to the chosen marker, S swap
the two selected markers, Delete mark the selected marker absent, Ctrl+L label this frame
automatically, Ctrl+T track from the labeled frame, Ctrl+Z / Ctrl+Shift+Z undo / redo (the
Edit menu), Alt+Left / Alt+Right previous / next frame, PgUp / PgDown 10 frames back / on,
Home frame 0, Ctrl+G go to the labeled frame.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QColor, QKeySequence, QUndoCommand
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSlider,
    QSpinBox,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.tabs.context import TabContext
from app.tabs.record import marker_colors
from pipeline.core.errors import FacelabError
from pipeline.core.video_frames import VideoFrames
from pipeline.formats.calibration import read_calibration
from pipeline.formats.markers import read_markers
from pipeline.formats.recording import read_recording
from pipeline.study.layout import StudyLayout
from pipeline.tracking import labels_store as store
from pipeline.tracking.auto_labeling import label_markers
from pipeline.tracking.detection import detect_candidates
from pipeline.tracking.take_tracking import track_take
from widgets.frame_view import FrameView

log = logging.getLogger(__name__)

COLUMNS = ("Marker", "Colour", "Left", "Right", "Confidence", "Set by")
GOOD, BAD = "color: #1b7a1b", "color: #b00020"


@dataclass(frozen=True)
class FrameDetections:
    """One frame pair: the images, candidates per camera and the automatic labels."""
    frame: int
    images: tuple[np.ndarray, np.ndarray]
    candidates: tuple
    labels: store.FrameLabels


def read_frame_pair(recording, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) BGR images of frame ``frame`` of a recording (exact frame, any order)."""

    images = []
    for path in (recording.left_path, recording.right_path):
        video = VideoFrames(path)
        try:
            images.append(video.read(int(frame)))
        finally:
            video.close()
    return images[0], images[1]


def detect_frame(recording_dir: str, frame: int, *, progress=None, cancel=None) -> FrameDetections:
    """Read frame ``frame`` of a take, detect its candidates and label them automatically."""

    recording = read_recording(recording_dir)
    layout = read_markers(recording.markers_path)
    images = read_frame_pair(recording, frame)
    if progress is not None:
        progress(0.2, f"frame {frame}: detection")
    candidates = tuple(detect_candidates(image, layout) for image in images)
    labeling = label_markers(*candidates, read_calibration(recording.calibration_path), layout)
    labels = store.from_labeling(labeling, layout.names, frame=frame,
                                 recording=str(Path(recording.folder).resolve()))
    return FrameDetections(frame, images, candidates, labels)


class LabelCommand(QUndoCommand):
    """One label edit of one take on the undo stack (redo applies it, undo its inverse)."""

    def __init__(self, tab: LabelingTab, take: str, edit: store.LabelEdit) -> None:
        super().__init__(edit.text)
        self.tab, self.take, self.edit = tab, take, edit

    def redo(self) -> None:
        self.edit = self.tab.apply_edit(self.take, self.edit)

    def undo(self) -> None:
        self.edit = self.tab.apply_edit(self.take, self.edit)


class LabelingTab(QWidget):
    """Labels of any frame of a take: view, correct, save, track (see the module docstring)."""

    title = "Labeling"

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context, self.model = context, context.model
        self.labels: store.FrameLabels | None = None     # the labeled frame's (saved) labels
        self.shown: FrameDetections | None = None        # the frame on screen
        self.layout_markers = None
        self.selected_candidate: tuple[int, int] | None = None   # (camera, candidate index)
        self.last_tracking = None
        self._build()
        self.model.studyOpened.connect(lambda _path: self.load_study())
        self.model.studyChanged.connect(self._refresh_takes)
        self.model.studyClosed.connect(self.load_study)
        self.load_study()

    # --- layout ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.take = QComboBox(self)
        self.take.currentIndexChanged.connect(lambda _i: self.open_take())
        self.frame = QSpinBox(self)
        self.frame.setPrefix("frame ")
        self.frame.setToolTip("Frame shown (Alt+Left / Alt+Right, PgUp / PgDown)")
        self.frame.editingFinished.connect(lambda: self.show_frame(self.frame.value()))
        self.slider = QSlider(Qt.Orientation.Horizontal, self)
        self.slider.setToolTip("Frame shown: drag and release, or use the arrow keys")
        self.slider.setTracking(False)             # one frame on release, not one per pixel
        self.slider.setPageStep(10)
        self.slider.valueChanged.connect(self.show_frame)
        self.labeled_note = QLabel(self)
        self.labeled_note.setToolTip("The frame the labels belong to; tracking starts there")
        self.marker = QComboBox(self)
        self.status = QLabel(self)
        self.status.setWordWrap(True)
        top = QHBoxLayout()
        for widget in (QLabel("Take", self), self.take, self.frame):
            top.addWidget(widget)
        top.addWidget(self.slider, 1)
        top.addWidget(self.labeled_note)
        marker_row = QHBoxLayout()
        marker_row.addWidget(QLabel("Marker", self))
        marker_row.addWidget(self.marker)
        marker_row.addWidget(self.status, 1)
        self.views = (FrameView(self), FrameView(self))
        for side, view in enumerate(self.views):
            view.set_title(("left", "right")[side])
            view.pointClicked.connect(lambda index, side=side: self.point_clicked(side, index))
            view.setMinimumSize(320, 240)
        images = QWidget(self)
        grid = QGridLayout(images)
        grid.setContentsMargins(0, 0, 0, 0)
        grid.addWidget(self.views[0], 0, 0)
        grid.addWidget(self.views[1], 0, 1)
        self.table = QTableWidget(0, len(COLUMNS), self)
        self.table.setHorizontalHeaderLabels(COLUMNS)
        self.table.verticalHeader().setVisible(False)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.table.itemSelectionChanged.connect(self._row_selected)
        buttons = QHBoxLayout()
        self.buttons = {}
        for key, text, slot in (("assign", "Assign (Return)", self.assign_selected),
                                ("swap", "Swap (S)", self.swap_selected),
                                ("absent", "Absent (Del)", self.mark_absent),
                                ("auto", "Auto-label (Ctrl+L)", self.auto_label),
                                ("track", "Track (Ctrl+T)", self.track)):
            button = QPushButton(text, self)
            button.clicked.connect(slot)
            buttons.addWidget(button)
            self.buttons[key] = button
        self.buttons["auto"].setToolTip("Label the shown frame automatically; it becomes the "
                                        "labeled frame, where tracking starts")
        side = QWidget(self)
        side_layout = QVBoxLayout(side)
        side_layout.setContentsMargins(0, 0, 0, 0)
        side_layout.addWidget(self.table, 1)
        side_layout.addLayout(buttons)
        body = QSplitter(Qt.Orientation.Horizontal, self)
        body.addWidget(images)
        body.addWidget(side)
        body.setStretchFactor(0, 3)
        body.setStretchFactor(1, 2)
        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addLayout(marker_row)
        layout.addWidget(body, 1)
        self._keys = {QKeySequence(keys).toString(): slot for keys, slot in (
            ("Return", self.assign_selected), ("Enter", self.assign_selected),
            ("A", self.assign_selected), ("S", self.swap_selected), ("Delete", self.mark_absent),
            ("Ctrl+L", self.auto_label), ("Ctrl+T", self.track),
            ("Alt+Left", lambda: self.show_frame(self.frame.value() - 1)),
            ("Alt+Right", lambda: self.show_frame(self.frame.value() + 1)),
            ("PgUp", lambda: self.show_frame(self.frame.value() - 10)),
            ("PgDown", lambda: self.show_frame(self.frame.value() + 10)),
            ("Ctrl+G", lambda: self.show_frame(self.labels.frame if self.labels else 0)),
            ("Home", lambda: self.show_frame(0)))}
        for widget in (self, self.table, *self.views):
            widget.installEventFilter(self)

    def eventFilter(self, watched, event) -> bool:  # noqa: N802 - Qt override: the tab's keys
        if event.type() == QEvent.Type.KeyPress:
            modifiers = event.modifiers() & ~Qt.KeyboardModifier.KeypadModifier
            slot = self._keys.get(QKeySequence(event.keyCombination().key().value
                                               | modifiers.value).toString())
            if slot is not None:
                slot()
                return True
        return super().eventFilter(watched, event)

    # --- study and take -------------------------------------------------------------------
    def load_study(self) -> None:
        self._refresh_takes()

    def _refresh_takes(self) -> None:
        study = self.model.layout
        takes = [p.name for p in study.recordings()] if study is not None else []
        current = self.take.currentText()
        self.take.blockSignals(True)
        self.take.clear()
        self.take.addItems(takes)
        self.take.blockSignals(False)
        if takes:
            self.take.setCurrentIndex(takes.index(current) if current in takes else 0)
            if current not in takes:
                self.open_take()
        else:
            self.labels, self.shown = None, None
            self.status.setText("Open a study with recordings to label them." if study is None
                                else "The study has no recordings.")

    def _study(self) -> StudyLayout:
        if self.model.layout is None:
            raise FacelabError("no study is open")
        return self.model.layout

    def recording_dir(self, take: str | None = None) -> Path:
        return self._study().recording(take or self.take.currentText())

    def out_dir(self) -> Path:
        """Where the take's labels and tracking go: the study's ``results/tracking``."""
        return self._study().tracking_dir

    def labels_file(self, take: str | None = None) -> Path:
        return store.labels_path(self.out_dir(), take or self.take.currentText())

    def open_take(self) -> None:
        """Show the chosen take's frame 0 with its saved labels (or automatic ones)."""

        if self.model.path is None or not self.take.currentText():
            return
        try:
            recording = read_recording(self.recording_dir())
            self.layout_markers = read_markers(recording.markers_path)
        except FacelabError as error:       # a broken take: say so here, never raise from a slot
            self.labels, self.shown = None, None
            self.status.setText(f"This take cannot be labeled: {error}")
            return
        self._colors = marker_colors(self.layout_markers)
        last = max(recording.n_frames - 1, 0)
        self.frame.setRange(0, last)
        self.frame.setSuffix(f" / {last}")
        self.slider.blockSignals(True)
        self.slider.setRange(0, last)
        self.slider.blockSignals(False)
        self.marker.clear()
        self.marker.addItems(list(self.layout_markers.names))
        path = self.labels_file()
        self.labels = store.read_labels(path, names=self.layout_markers.names) if path.is_file() else None
        if self.labels is not None and not 0 <= self.labels.frame <= last:
            self.status.setText(f"{path.name} labels frame {self.labels.frame}, which this take "
                                f"(frames 0…{last}) does not have; showing frame 0")
            self.labels = None
        self.shown = None
        self.show_frame(self.labels.frame if self.labels is not None else 0)

    def show_frame(self, frame: int) -> None:
        """Detect and label frame ``frame`` as a job, then show it."""
        if self.model.path is None or not self.take.currentText():
            return
        frame = min(max(int(frame), 0), self.frame.maximum())
        for widget in (self.frame, self.slider):
            widget.blockSignals(True)
            widget.setValue(frame)
            widget.blockSignals(False)
        self.status.setText(f"Reading frame {frame}…")
        self.context.job(detect_frame, str(self.recording_dir()), frame,
                         title=f"Labeling frame {frame}", on_success=self._detected)

    def _detected(self, shown: FrameDetections) -> None:
        if shown.frame != self.frame.value():               # a frame asked for before the last
            return
        self.shown = shown
        self.selected_candidate = None
        if self.labels is None:                             # first visit: keep the automatic labels
            self.labels = shown.labels
            self._save()
        self._draw()

    # --- drawing --------------------------------------------------------------------------
    def on_labeled_frame(self) -> bool:
        """The frame shown is the labeled frame (its labels are the saved ones)."""
        return self.shown is not None and self.labels is not None and self.shown.frame == self.labels.frame

    def editable(self) -> bool:
        """Edits can be made (on any frame: elsewhere the first one relabels that frame)."""
        return self.shown is not None and self.labels is not None

    def current_labels(self) -> store.FrameLabels | None:
        if self.shown is None:
            return None
        return self.labels if self.on_labeled_frame() else self.shown.labels

    def _draw(self) -> None:
        labels, shown = self.current_labels(), self.shown
        if labels is None:
            return
        colors = [self._colors[m.color] for m in self.layout_markers.markers]
        selected = self.selected_markers()       # named on the images (all names would overlap)
        for side, view in enumerate(self.views):
            cands = shown.candidates[side]
            xy = np.vstack([cands.xy_px.reshape(-1, 2), labels.px[side]])
            point_colors = [self._colors[c] for c in cands.color] + colors
            texts = [""] * len(cands) + [f"{n} {labels.confidence[m]:.2f}" if m in selected else ""
                                         for m, n in enumerate(labels.names)]
            styles = ["candidate"] * len(cands) + ["manual" if labels.manual[side, m] else "tracked"
                                                   for m in range(len(labels.names))]
            view.set_image(shown.images[side])
            view.set_points(xy, colors=point_colors, labels=texts, styles=styles, draggable=False)
            view.blockSignals(True)
            view.set_selected([len(cands) + m for m in selected])
            view.blockSignals(False)
        self._fill_table(labels)
        seen = labels.labeled
        note = "" if self.on_labeled_frame() else (
            f" automatically — the labels are on frame {self.labels.frame}; an edit here (or "
            "Ctrl+L) labels this frame instead")
        self.status.setText(f"Frame {shown.frame}: {int(seen[0].sum())} left / {int(seen[1].sum())} "
                            f"right of {len(labels.names)} markers labeled{note}")
        self._show_labeled_frame()
        for key in ("assign", "swap", "absent", "auto"):
            self.buttons[key].setEnabled(self.editable())

    def _show_labeled_frame(self) -> None:
        frame = self.labels.frame if self.labels is not None else None
        self.labeled_note.setText("" if frame is None else f"labeled frame {frame}: tracking starts there")
        self.buttons["track"].setToolTip("" if frame is None else
                                         f"Track the take forward and backward from frame {frame}")
        self.buttons["track"].setEnabled(frame is not None)

    def _fill_table(self, labels: store.FrameLabels) -> None:
        selected = self.selected_markers()
        self.table.blockSignals(True)
        self.table.setRowCount(len(labels.names))
        for m, name in enumerate(labels.names):
            color = self.layout_markers.markers[m].color
            cells = [name, color] + [("✓" if labels.labeled[c, m] else "absent") for c in (0, 1)]
            cells += [f"{labels.confidence[m]:.2f}", "person" if labels.manual[:, m].any() else "auto"]
            for column, text in enumerate(cells):
                item = QTableWidgetItem(text)
                if column == 1:
                    item.setForeground(QColor(self._colors[color]).darker(130))
                if column in (2, 3) and text == "absent":
                    item.setForeground(QColor("#b00020"))
                self.table.setItem(m, column, item)
        self.table.clearSelection()
        mode = self.table.selectionMode()
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.MultiSelection)
        for m in selected:
            self.table.selectRow(m)
        self.table.setSelectionMode(mode)
        self.table.blockSignals(False)

    # --- selection ------------------------------------------------------------------------
    def point_clicked(self, camera: int, index: int) -> None:
        """A click on a point: a candidate becomes the one to assign; a marker is chosen."""
        if self.shown is None:
            return
        k = len(self.shown.candidates[camera])
        if index < k:
            self.selected_candidate = (camera, index)
            self.status.setText(f"{('Left', 'Right')[camera]} candidate {index} selected: press "
                                f"Return to label it as {self.marker.currentText()}")
        else:
            self.select_markers([index - k])

    def select_candidate(self, camera: int, index: int) -> None:
        self.point_clicked(camera, index)

    def select_markers(self, markers) -> None:
        self.table.blockSignals(True)
        self.table.clearSelection()
        mode = self.table.selectionMode()
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.MultiSelection)
        for m in markers:
            self.table.selectRow(int(m))
        self.table.setSelectionMode(mode)
        self.table.blockSignals(False)
        self._row_selected()

    def selected_markers(self) -> list[int]:
        return sorted({index.row() for index in self.table.selectionModel().selectedRows()})

    def _row_selected(self) -> None:
        rows = self.selected_markers()
        if len(rows) == 1:
            self.marker.setCurrentIndex(rows[0])
        if self.shown is not None:
            self._draw()

    # --- edits ----------------------------------------------------------------------------
    def push(self, edit) -> None:
        """Apply ``edit`` (a ``LabelEdit`` or ``ReplaceLabels``) to the current take's labels as
        one undoable step. Shown on another frame than the labeled one, a point edit first
        makes the shown frame the labeled frame (its automatic labels), in the same step."""
        take, stack = self.take.currentText(), self.model.undo_stack
        if isinstance(edit, store.LabelEdit) and self.shown is not None and not self.on_labeled_frame():
            stack.beginMacro(f"{edit.text} (labeling frame {self.shown.frame})")
            stack.push(LabelCommand(self, take, self._relabel_edit()))
            stack.push(LabelCommand(self, take, edit))
            stack.endMacro()
            return
        stack.push(LabelCommand(self, take, edit))

    def _relabel_edit(self) -> store.ReplaceLabels:
        """Make the shown frame the labeled frame, with its automatic labels."""
        return store.ReplaceLabels(self.shown.labels, f"label frame {self.shown.frame}")

    def apply_edit(self, take: str, edit) -> store.LabelEdit | store.ReplaceLabels:
        """Apply ``edit`` to the labels of ``take``, save them, redraw; return the inverse."""
        if take == self.take.currentText() and self.labels is not None:
            self.labels, inverse = store.apply_edit(self.labels, edit)
            self._save()
            if self.shown is not None:
                self._draw()
            return inverse
        path = self.labels_file(take)
        labels, inverse = store.apply_edit(store.read_labels(path), edit)
        store.write_labels(labels, path)
        return inverse

    def _save(self) -> None:
        store.write_labels(self.labels, self.labels_file())

    def assign_selected(self) -> None:
        if not self.editable() or self.selected_candidate is None:
            self.status.setText("Click a candidate first, choose its marker, then press Return.")
            return
        camera, index = self.selected_candidate
        xy = self.shown.candidates[camera].xy_px[index]
        self.push(store.assign_edit(self.current_labels(), camera, self.marker.currentIndex(), xy))
        self.selected_candidate = None

    def swap_selected(self) -> None:
        rows = self.selected_markers()
        if not self.editable() or len(rows) != 2:
            self.status.setText("Select two markers in the list (Ctrl+click) to swap them.")
            return
        self.push(store.swap_edit(self.current_labels(), rows[0], rows[1]))

    def mark_absent(self) -> None:
        rows = self.selected_markers() or [self.marker.currentIndex()]
        if not self.editable():
            return
        for m in rows:
            self.push(store.absent_edit(self.current_labels(), m))

    def auto_label(self) -> None:
        """Make the shown frame the labeled frame with its automatic labels (one undoable step)."""
        if self.shown is None or self.labels is None:
            return
        self.push(store.ReplaceLabels(self.shown.labels, f"automatic labels of frame {self.shown.frame}"))

    # --- tracking -------------------------------------------------------------------------
    def track(self):
        """Track the take forward and backward from the labeled frame, as a job; returns its
        runner."""

        if self.labels is None:
            self.status.setText("Nothing to track: no labels yet.")
            return None
        labeling = store.to_labeling(self.labels)
        take, frame = self.take.currentText(), int(self.labels.frame)
        self.status.setText(f"Tracking {take} from frame {frame}…")
        return self.context.job(track_take, str(self.recording_dir()), str(self.out_dir()),
                                labeling=labeling, start_frame=frame,
                                title=f"Tracking {take} from frame {frame}",
                                on_success=self._tracked)

    def _tracked(self, result) -> None:
        self.last_tracking = result
        self.status.setText(f"Tracked {result.name}: {result.n_frames} frames, "
                            f"{100 * result.missing_fraction:.1f} % missing; wrote {result.paths['head']}")
        self.model.notify_changed()
