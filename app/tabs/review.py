"""The Tracking review tab: inspect a take's tracks frame by frame and correct them.

Consumes the open study's ``results/tracking/NAME.tracks2d.*`` (and the recording they came
from); produces corrections in ``NAME.corrections.jsonl`` (as they happen, undoable through the
study's QUndoStack) and, on Export, the take's corrected C3D / quality files.

Keys: ←/→ frame, Home/End first/last frame, N / Shift+N next/previous suspect, Enter in the
suspect list jumps, M mark missing, I interpolate the gap, S swap the two selected markers from
this frame on, R re-track forward, Ctrl+Z / Ctrl+Shift+Z undo / redo, Ctrl+E export.
Corrections act in the active camera (the one last clicked; Tab toggles it).
Frames come from :class:`pipeline.core.video_frames.StereoFrames`: exact frame seeks, an LRU cache,
and the frames around the one shown decoded in the background once it is drawn.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from app.review_commands import CorrectionCommand, TakeEditor
from app.tabs.context import TabContext
from pipeline.core.errors import FacelabError
from pipeline.core.video_frames import StereoFrames
from pipeline.formats.calibration import read_calibration
from pipeline.formats.markers import read_markers
from pipeline.formats.recording import read_recording
from pipeline.study.layout import StudyLayout
from pipeline.tracking import corrections
from pipeline.tracking.suspects import find_suspects, review_metrics, update_metrics
from pipeline.tracking.track_store import SOURCES
from widgets.markers3d import Markers3DView
from widgets.stereo_view import StereoView
from widgets.timeline import Timeline

log = logging.getLogger(__name__)

SOURCE_COLORS = {"tracked": "#3ddc84", "manual": "#ffb300", "interpolated": "#40c4ff",
                 "missing": "#ff5252"}
METRICS = ("NCC score", "reprojection px", "rigid residual mm")
MAX_SUSPECTS = 500


def list_takes(study: StudyLayout | None) -> list[Path]:
    """Stems (``OUT/NAME``) of the tracked takes of a study (in its ``results/tracking``)."""
    if study is None:
        return []
    return sorted(p.with_name(p.name[:-len(".tracks2d.json")])
                  for p in study.tracking_dir.glob("*.tracks2d.json"))


class ReviewTab(QWidget):
    """Stereo view, 3-D view, heat-strip timeline, suspect list and correction actions."""

    title = "Tracking review"

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context = context
        self.model = context.model
        self.editor: TakeEditor | None = None
        self.frames: StereoFrames | None = None
        self.frame = 0
        self.camera = 0
        self.suspects: list = []
        self._build()
        self._shortcuts()
        self.model.studyOpened.connect(lambda _p: self.refresh_takes())
        self.model.studyChanged.connect(self.refresh_takes)
        self.model.studyClosed.connect(self.close_take)
        self.refresh_takes()

    # --- layout ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.take_box = QComboBox(self)
        self.take_box.setToolTip("Tracked take to review")
        self.take_box.currentIndexChanged.connect(self._on_take_chosen)
        self.frame_label = QLabel(self)
        self.status = QLabel(self)
        self.buttons = {}
        bar = QHBoxLayout()
        bar.addWidget(QLabel("Take:", self))
        bar.addWidget(self.take_box)
        bar.addWidget(self.frame_label)
        bar.addStretch(1)
        for key, text, slot in (("M", "Mark missing", self.mark_missing),
                                ("I", "Interpolate gap", self.interpolate_gap),
                                ("S", "Swap labels", self.swap_labels),
                                ("R", "Re-track forward", self.retrack),
                                ("Ctrl+E", "Export", self.export)):
            button = QPushButton(f"{text} ({key})", self)
            button.clicked.connect(slot)
            bar.addWidget(button)
            self.buttons[text] = button
        self.stereo = StereoView(self)
        self.stereo.pointMoved.connect(self._on_point_moved)
        self.stereo.pointClicked.connect(lambda cam, _i: self._set_camera(cam))
        self.stereo.pointDragged.connect(lambda cam, _i, _x, _y: self._set_camera(cam))
        self.stereo.selectionChanged.connect(self._on_selection)
        self.view3d = Markers3DView(self)
        self.view3d.setMinimumSize(220, 180)
        self.suspect_list = QListWidget(self)
        self.suspect_list.itemActivated.connect(self._on_suspect_activated)
        side = QSplitter(Qt.Orientation.Vertical, self)
        side.addWidget(self.view3d)
        side.addWidget(self.suspect_list)
        top = QSplitter(Qt.Orientation.Horizontal, self)
        top.addWidget(self.stereo)
        top.addWidget(side)
        top.setStretchFactor(0, 4)
        top.setStretchFactor(1, 1)
        self.timeline = Timeline(self)
        self.timeline.setMinimumHeight(200)
        self.timeline.frameSelected.connect(self.show_frame)
        body = QSplitter(Qt.Orientation.Vertical, self)
        body.addWidget(top)
        body.addWidget(self.timeline)
        body.setStretchFactor(0, 3)
        body.setStretchFactor(1, 1)
        layout = QVBoxLayout(self)
        layout.addLayout(bar)
        layout.addWidget(body, 1)
        layout.addWidget(self.status)

    def _shortcuts(self) -> None:
        keys = {"Left": lambda: self.show_frame(self.frame - 1),
                "Right": lambda: self.show_frame(self.frame + 1),
                "Home": lambda: self.show_frame(0),
                "End": lambda: self.show_frame(self.n_frames - 1),
                "N": lambda: self.next_suspect(1), "Shift+N": lambda: self.next_suspect(-1),
                "M": self.mark_missing, "I": self.interpolate_gap, "S": self.swap_labels,
                "R": self.retrack, "Ctrl+E": self.export, "Tab": lambda: self._set_camera(1 - self.camera)}
        # Ctrl+Z / Ctrl+Shift+Z are the window's Edit menu actions (one undo stack per study).
        self.shortcuts = {}
        for key, slot in keys.items():
            shortcut = QShortcut(QKeySequence(key), self)
            shortcut.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            shortcut.activated.connect(slot)
            self.shortcuts[key] = shortcut

    # --- takes ----------------------------------------------------------------------------
    def refresh_takes(self) -> None:
        stems = list_takes(self.model.layout)
        current = self.editor.stem if self.editor is not None else None
        self.take_box.blockSignals(True)
        self.take_box.clear()
        for stem in stems:
            self.take_box.addItem(stem.name, str(stem))
        self.take_box.blockSignals(False)
        if current in stems:
            self.take_box.setCurrentIndex(stems.index(current))
        elif stems:
            self._on_take_chosen(self.take_box.currentIndex())
        else:
            self.close_take()
            self.status.setText("No tracked takes in this study (run tracking first)."
                                if self.model.path else "No study is open.")

    def _on_take_chosen(self, index: int) -> None:
        if index >= 0:
            self.open_take(self.take_box.itemData(index))

    def open_take(self, stem: str | Path) -> None:
        """Open a take's tracks (replaying its corrections) and show its first frame."""
        self.close_take()
        try:
            editor = TakeEditor(stem, self)
            recording = read_recording(editor.base.recording)
            self.calibration = read_calibration(recording.calibration_path)
            self.layout_ = read_markers(recording.markers_path)
            self.frames = StereoFrames(recording.left_path, recording.right_path,
                                                   n_frames=editor.tracks.n_frames)
        except FacelabError as error:
            self.status.setText(str(error))
            self.context.model.undo_stack.clear()
            return
        self.neutral = int(recording.manifest.neutral_frame)
        self.out_dir = Path(stem).parent
        self.editor = editor
        editor.tracksEdited.connect(self._on_edited)
        self.metrics = review_metrics(editor.tracks, self.calibration, self.layout_,
                                      neutral_frame=self.neutral)
        self.view3d.reset_centre()
        self.timeline.set_metrics(self._metric_arrays(), editor.tracks.names)
        self._refresh_suspects()
        self.status.setText(f"{Path(stem).name}: {editor.log.n_entries} correction(s) replayed"
                            + (f"; a torn last entry ({editor.dropped_bytes} bytes) was dropped"
                               if editor.dropped_bytes else ""))
        self.frame = 0
        self.show_frame(0)

    def close_take(self) -> None:
        self.model.undo_stack.clear()
        if self.frames is not None:
            self.frames.close()
        self.editor, self.frames = None, None

    def shutdown(self) -> None:
        """Stop the frame prefetcher and release the videos (the window is closing)."""
        if self.frames is not None:
            self.frames.close()
            self.frames = None

    @property
    def n_frames(self) -> int:
        return self.editor.tracks.n_frames if self.editor is not None else 0

    @property
    def tracks(self):
        return self.editor.tracks

    # --- showing --------------------------------------------------------------------------
    def _metric_arrays(self) -> dict:
        return {"NCC score": (self.metrics.score, False),
                "reprojection px": (self.metrics.reproj_px, True),
                "rigid residual mm": (self.metrics.rigid_residual_mm, True)}

    def show_frame(self, frame: int) -> None:
        """Decode and draw frame ``frame`` (clamped to the take)."""
        if self.editor is None or self.frames is None:
            return
        self.frame = int(np.clip(frame, 0, self.n_frames - 1))
        try:
            left, right = self.frames.get(self.frame)
        except FacelabError as error:                 # a slot: say so, never raise
            left = right = None
            self.status.setText(str(error))
        self.stereo.set_images(left, right)
        self._draw_points()
        self.timeline.set_frame(self.frame)
        self.frame_label.setText(f"frame {self.frame} / {self.n_frames - 1}")
        QTimer.singleShot(0, self._prefetch)          # once this frame is drawn

    def _prefetch(self) -> None:
        if self.frames is not None:
            self.frames.prefetch(self.frame)

    def _draw_points(self) -> None:
        t, f = self.tracks, self.frame
        names = np.array(SOURCES)[t.source[:, f]]                      # (2, M)
        xy = t.px[:, f].copy()
        missing = ~np.isfinite(xy).all(axis=2)                          # (2, M)
        if missing.any():                                               # missing: last place
            seen = np.isfinite(t.px[:, :f + 1]).all(axis=3)             # (2, f + 1, M)
            last = f - np.argmax(seen[:, ::-1], axis=1)                 # (2, M) last seen frame
            ever = seen.any(axis=1) & missing
            cam, m = np.nonzero(ever)
            xy[cam, m] = t.px[cam, last[cam, m], m]
            names[missing] = "missing"
        selected = set(self.stereo.selected())
        labels = [n if i in selected else "" for i, n in enumerate(t.names)]
        for view, cam in zip(self.stereo.views, (0, 1)):
            view.set_points(xy[cam], colors=[SOURCE_COLORS[s] for s in names[cam]],
                            labels=labels, styles=list(names[cam]))
        self.stereo.set_titles(f"left{' (active)' if self.camera == 0 else ''}",
                               f"right{' (active)' if self.camera == 1 else ''}")
        source = np.array(SOURCES)[np.max(t.source[:, f], axis=0)]
        self.view3d.set_points(self.metrics.positions_mm[f],
                               colors=[SOURCE_COLORS[s] for s in source], selected=sorted(selected))

    def _refresh_suspects(self) -> None:
        colors = [m.color for m in self.layout_.markers]
        self.suspects = find_suspects(self.tracks, reproj_px=self.metrics.reproj_px,
                                      rigid_residual_mm=self.metrics.rigid_residual_mm,
                                      colors=colors, limit=MAX_SUSPECTS)
        self.suspect_list.clear()
        for s in self.suspects:
            item = QListWidgetItem(f"{s.badness:5.1f}  {s.describe(self.tracks.names)}")
            self.suspect_list.addItem(item)

    def _on_suspect_activated(self, item: QListWidgetItem) -> None:
        self.jump_to_suspect(self.suspect_list.row(item))

    def jump_to_suspect(self, row: int) -> None:
        if not 0 <= row < len(self.suspects):
            return
        s = self.suspects[row]
        self.suspect_list.setCurrentRow(row)
        if s.camera >= 0:
            self.camera = s.camera
        self.stereo.set_selected([s.marker] + ([s.other] if s.other >= 0 else []))
        self.show_frame(s.frame)

    def next_suspect(self, step: int) -> None:
        if self.suspects:
            row = self.suspect_list.currentRow()
            self.jump_to_suspect((row + step) % len(self.suspects) if row >= 0 else 0)

    def _set_camera(self, camera: int) -> None:
        if camera != self.camera:
            self.camera = camera
            if self.editor is not None:
                self._draw_points()

    def _on_selection(self) -> None:
        if self.editor is not None:
            self._draw_points()

    def _on_edited(self, frames) -> None:
        self.metrics = update_metrics(self.metrics, self.tracks, self.calibration, self.layout_,
                                      frames, neutral_frame=self.neutral)
        self.timeline.set_metrics(self._metric_arrays(), self.tracks.names)
        self._refresh_suspects()
        self.show_frame(self.frame)

    # --- corrections ----------------------------------------------------------------------
    def push(self, correction, text: str) -> bool:
        """Check ``correction`` against the current tracks, then do it as one undo step."""
        if self.editor is None:
            return False
        try:
            corrections.apply(self.tracks, correction)
        except FacelabError as error:
            self.status.setText(f"{text}: {error}")
            return False
        self.model.undo_stack.push(CorrectionCommand(self.editor, correction, text))
        self.status.setText(f"{text} — saved")
        return True

    def _selected_marker(self) -> int | None:
        chosen = self.stereo.selected()
        if not chosen:
            self.status.setText("Select a marker first (click it).")
            return None
        return chosen[0]

    def _on_point_moved(self, camera: int, marker: int, x: float, y: float) -> None:
        self.camera = camera
        self.push(corrections.MoveMarker(camera, self.frame, marker, x, y),
                  f"Move {self.tracks.names[marker]} in frame {self.frame}")

    def mark_missing(self) -> None:
        marker = self._selected_marker()
        if marker is not None:
            self.push(corrections.MarkMissing(self.camera, (self.frame,), marker),
                      f"Mark {self.tracks.names[marker]} missing in frame {self.frame}")

    def interpolate_gap(self) -> None:
        marker = self._selected_marker()
        if marker is None:
            return
        gap = corrections.find_gap(self.tracks, self.camera, marker, self.frame)
        if gap is None:
            self.status.setText("The selected marker is not missing in this frame.")
            return
        self.push(corrections.InterpolateGap(self.camera, marker, *gap),
                  f"Interpolate {self.tracks.names[marker]} in frames {gap[0]}–{gap[1]}")

    def swap_labels(self) -> None:
        chosen = self.stereo.selected()
        if len(chosen) < 2:
            self.status.setText("Select two markers to swap (click one, Ctrl+click the other).")
            return
        a, b = chosen[:2]
        frames = tuple(range(self.frame, self.n_frames))
        self.push(corrections.SwapLabels(self.camera, frames, a, b),
                  f"Swap {self.tracks.names[a]} and {self.tracks.names[b]} from frame {self.frame}")

    def retrack(self) -> None:
        """Re-track the selected markers (all when none) forward from this frame, as a job."""
        if self.editor is None or self.frame >= self.n_frames - 1:
            return
        markers = self.stereo.selected() or None
        frame = self.frame
        self.context.job(corrections.retrack, self.tracks, self.layout_, from_frame=frame,
                         markers=markers, title="Re-tracking",
                         on_success=lambda r: self.push(
                             r, f"Re-track from frame {frame} to {r.last_frame}"))

    def export(self) -> None:
        """Write the corrected C3D and quality files as a job."""
        if self.editor is None:
            return
        self.context.job(corrections.export, self.tracks, self.out_dir, title="Exporting C3D",
                         on_success=lambda r: self.status.setText(
                             f"Exported {r.paths['head'].name} and {r.paths['quality'].name}"))
