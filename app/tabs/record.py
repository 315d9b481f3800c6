"""The Record tab: choose cameras and microphone, preview with markers, record prompted takes.

Consumes the devices OpenCV and sounddevice find (:func:`pipeline.capture.sources.list_devices`)
or a recorded take played as a virtual camera pair and microphone
(:class:`~pipeline.capture.sources.VirtualTake`), the study's marker layout and sentence list;
produces one recording folder per take, ``STUDY/recordings/sNNN`` named after its sentence
(FORMATS.md §3), written by :class:`~pipeline.capture.recorder.Recorder` run as a job.

The preview runs on its own thread (:class:`PreviewThread`) at a modest rate: it reads a frame
pair (from its own sources while idle, from taps on the recorder's cameras while recording),
detects marker candidates (:func:`pipeline.tracking.detection.detect_candidates`) and hands the latest
result to the GUI, never queueing more than one. Keys: F9 start/stop, Page Down / Page Up next /
previous sentence, F5 search devices again, Ctrl+Shift+C calibration wizard.
"""
from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PySide6.QtCore import QThread, QTimer, Signal
from PySide6.QtGui import QColor, QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QApplication,
    QComboBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from app.calibration_wizard import CalibrationWizard
from app.tabs.context import TabContext
from pipeline.capture.live_sources import (
    PAIR,
    SIDE_BY_SIDE,
    VIRTUAL,
    CaptureChoice,
    LiveSources,
    TapCamera,
    split_pair,
)
from pipeline.capture.recorder import Recorder
from pipeline.capture.sources import DeviceList, list_devices
from pipeline.core.errors import FacelabError
from pipeline.formats.markers import read_markers
from pipeline.speech.sentences import load_sentences
from pipeline.study.layout import StudyLayout
from pipeline.tracking.detection import detect_candidates
from resources import resource_path
from widgets.frame_view import FrameView
from widgets.level_meter import LevelMeter
from widgets.sentence_prompt import SentencePrompt

log = logging.getLogger(__name__)

PREVIEW_HZ = 6.0
GOOD, BAD = "color: #1b7a1b; font-weight: bold", "color: #b00020"


def marker_colors(layout) -> dict[str, str]:
    """Display colour (``#rrggbb``) of each colour class: its hue range's middle, saturated."""
    out = {}
    for name, cls in layout.colors.items():
        lo, hi = cls.hue_deg
        mid = ((lo + hi) / 2 if lo <= hi else (lo + hi + 360) / 2) % 360
        out[name] = QColor.fromHsvF(mid / 360.0, 0.85, 1.0).name()
    return out


def markers_seen(candidates, layout) -> int:
    """How many of the layout's markers the candidates can account for, colour by colour."""
    return sum(min(int(np.count_nonzero(candidates.color == c)),
                   sum(m.color == c for m in layout.markers)) for c in layout.colors)


@dataclass(frozen=True)
class PreviewFrame:
    left: np.ndarray
    right: np.ndarray
    candidates: tuple            # (left, right) pipeline.tracking.detection.Candidates


class PreviewThread(QThread):
    """Reads a frame pair from ``read_pair()`` at most ``rate_hz`` times a second, detects
    markers and emits ``frameReady(PreviewFrame)``; waits until the GUI took the last one."""

    frameReady = Signal(object)
    failed = Signal(str)

    def __init__(self, read_pair: Callable, layout, *, rate_hz: float = PREVIEW_HZ,
                 on_start: Callable | None = None, on_stop: Callable | None = None) -> None:
        super().__init__()
        self._read_pair, self._layout, self._period = read_pair, layout, 1.0 / rate_hz
        self._on_start, self._on_stop = on_start, on_stop
        self._stop = threading.Event()
        self._taken = threading.Event()
        self._taken.set()

    def taken(self) -> None:
        """The GUI drew the last frame: the next may come."""
        self._taken.set()

    def stop(self) -> None:
        self._stop.set()
        self.wait()

    def run(self) -> None:  # preview thread

        try:
            if self._on_start is not None:
                self._on_start()
            while not self._stop.is_set():
                start = time.monotonic()
                pair = self._read_pair() if self._taken.is_set() else None
                if pair is not None and self._layout is not None:
                    cands = tuple(detect_candidates(image, self._layout) for image in pair)
                    self._taken.clear()
                    self.frameReady.emit(PreviewFrame(pair[0], pair[1], cands))
                self._stop.wait(max(self._period - (time.monotonic() - start), 0.01))
        except FacelabError as error:
            self.failed.emit(str(error))
        finally:
            if self._on_stop is not None:
                self._on_stop()


# ------------------------------------------------------------------------------ the tab
class RecordTab(QWidget):
    """Live capture with a prompt panel (see the module docstring)."""

    title = "Record"

    def __init__(self, context: TabContext, parent: QWidget | None = None, *,
                 preview: bool = True) -> None:
        super().__init__(parent)
        self.context, self.model = context, context.model
        self.preview_enabled = preview
        self.devices = DeviceList((), ())
        self.layout_markers = None
        self.recorder = None
        self.last_result = None
        self._preview: PreviewThread | None = None
        self._live: LiveSources | None = None
        self._taps: tuple[TapCamera, ...] = ()
        self._build()
        self._status_timer = QTimer(self)
        self._status_timer.setInterval(100)
        self._status_timer.timeout.connect(self._show_status)
        self._status_timer.start()
        self.model.studyOpened.connect(lambda _path: self._load_study())
        self.model.studyClosed.connect(self._load_study)
        self._devices_searched = False   # cameras are searched when the tab is first shown
        self._load_study()
        if QApplication.instance() is not None:
            QApplication.instance().aboutToQuit.connect(self.shutdown)

    # --- layout ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.mode = QComboBox(self)
        self.mode.addItem("Virtual take (camera pair and microphone played from a take)", VIRTUAL)
        self.mode.addItem("Two cameras (left, right)", PAIR)
        self.mode.addItem("One side-by-side stereo camera", SIDE_BY_SIDE)
        self.left_camera, self.right_camera, self.microphone = QComboBox(self), QComboBox(self), QComboBox(self)
        self.take_edit = QLineEdit(self)
        self.take_edit.setPlaceholderText("a recording folder to play")
        browse = QPushButton("Browse…", self)
        browse.clicked.connect(self._browse_take)
        take_row = QHBoxLayout()
        take_row.addWidget(self.take_edit, 1)
        take_row.addWidget(browse)
        self.device_state = QLabel(self)
        self.device_state.setWordWrap(True)
        self.find_button = QPushButton("Search devices (F5)", self)
        self.find_button.setShortcut("F5")
        self.find_button.clicked.connect(self.find_devices)
        form = QFormLayout()
        form.addRow("Source", self.mode)
        form.addRow("Left camera", self.left_camera)
        form.addRow("Right camera", self.right_camera)
        form.addRow("Microphone", self.microphone)
        form.addRow("Virtual take", take_row)
        devices_box = QGroupBox("Devices", self)
        box_layout = QVBoxLayout(devices_box)
        box_layout.addLayout(form)
        box_layout.addWidget(self.device_state)
        box_layout.addWidget(self.find_button)
        for widget in (self.mode, self.left_camera, self.right_camera, self.microphone):
            widget.currentIndexChanged.connect(self._choice_changed)
        self.take_edit.editingFinished.connect(self._choice_changed)

        self.prompt = SentencePrompt(self)
        prompt_box = QGroupBox("Prompt (Page Down: next, Page Up: previous)", self)
        QVBoxLayout(prompt_box).addWidget(self.prompt)
        top = QHBoxLayout()
        top.addWidget(devices_box, 2)
        top.addWidget(prompt_box, 3)

        self.views = (FrameView(self), FrameView(self))
        self.counts = (QLabel(self), QLabel(self))
        previews = QGridLayout()
        for side in (0, 1):
            previews.addWidget(self.views[side], 0, side)
            previews.addWidget(self.counts[side], 1, side)
            self.views[side].set_title(("left", "right")[side])
            self.views[side].setMinimumHeight(240)

        self.meter = LevelMeter(self)
        self.start_button = QPushButton("Start recording (F9)", self)
        self.start_button.clicked.connect(self.toggle_recording)
        self.elapsed = QLabel("0.0 s", self)
        self.dropped = QLabel("0 dropped", self)
        self.calibrate_button = QPushButton("Calibrate rig… (Ctrl+Shift+C)", self)
        self.calibrate_button.clicked.connect(self.open_calibration_wizard)
        bottom = QHBoxLayout()
        bottom.addWidget(QLabel("Audio", self))
        bottom.addWidget(self.meter, 1)
        bottom.addWidget(self.start_button)
        bottom.addWidget(self.elapsed)
        bottom.addWidget(self.dropped)
        bottom.addWidget(self.calibrate_button)
        self.message = QLabel(self)
        self.message.setWordWrap(True)
        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addLayout(previews, 1)
        layout.addLayout(bottom)
        layout.addWidget(self.message)
        for keys, slot in (("F9", self.toggle_recording), ("PgDown", self.prompt.next),
                           ("PgUp", self.prompt.previous),
                           ("Ctrl+Shift+C", self.open_calibration_wizard)):
            QShortcut(QKeySequence(keys), self, activated=slot)

    # --- devices --------------------------------------------------------------------------
    def find_devices(self) -> None:
        """Search cameras and audio inputs, as a job."""
        self.device_state.setText("Searching devices…")
        self.context.job(list_devices, title="Searching devices", on_success=self.set_devices)

    def set_devices(self, devices: DeviceList) -> None:
        self.devices = devices
        for combo, items in ((self.left_camera, devices.cameras), (self.right_camera, devices.cameras)):
            combo.blockSignals(True)
            combo.clear()
            for index, w, h in items:
                combo.addItem(f"camera {index} ({w}×{h})", index)
            combo.blockSignals(False)
        if len(devices.cameras) > 1:
            self.right_camera.setCurrentIndex(1)
        self.microphone.blockSignals(True)
        self.microphone.clear()
        for index, name, _channels, rate in devices.audio_inputs:
            self.microphone.addItem(f"{index}: {name} ({rate:g} Hz)", index)
        self.microphone.blockSignals(False)
        self._choice_changed()

    def device_problems(self) -> list[str]:
        """Why the chosen source cannot record now (empty when it can)."""
        mode = self.mode.currentData()
        if mode == VIRTUAL:
            take = self.take_edit.text().strip()
            if not take:
                return ["No take is chosen to play as the virtual camera and microphone."]
            if not (Path(take) / "frames.csv").is_file():
                return [f"{take} is not a recording folder (it has no frames.csv)."]
            return []
        problems = []
        need = 1 if mode == SIDE_BY_SIDE else 2
        if len(self.devices.cameras) < need:
            problems.append(f"{'No' if not self.devices.cameras else 'Only one'} camera found by "
                            f"OpenCV (indices 0–9); this source needs {need}.")
        elif mode == PAIR and self.left_camera.currentData() == self.right_camera.currentData():
            problems.append("Left and right are the same camera.")
        if not self.devices.audio_inputs:
            reason = f" ({self.devices.audio_problem})" if self.devices.audio_problem else ""
            problems.append(f"No audio input found by sounddevice{reason}.")
        return problems

    def choice(self) -> CaptureChoice:
        return CaptureChoice(mode=self.mode.currentData(), left=self.left_camera.currentData() or 0,
                             right=self.right_camera.currentData() or 0,
                             audio=self.microphone.currentData(), take=self.take_edit.text().strip())

    def _choice_changed(self, *_args) -> None:
        mode = self.mode.currentData()
        for widget, on in ((self.left_camera, mode != VIRTUAL), (self.right_camera, mode == PAIR),
                           (self.microphone, mode != VIRTUAL), (self.take_edit, mode == VIRTUAL)):
            widget.setEnabled(on)
        problems = self.device_problems()
        found = (f"Found {len(self.devices.cameras)} camera(s) and "
                 f"{len(self.devices.audio_inputs)} audio input(s).")
        if problems:
            hint = "" if mode == VIRTUAL else " Choose “Virtual take” to try recording without hardware."
            self.device_state.setText(f"{found} " + " ".join(problems) + hint)
            self.device_state.setStyleSheet(BAD)
        else:
            self.device_state.setText(f"{found} Ready to record.")
            self.device_state.setStyleSheet(GOOD)
        if self.recorder is None:
            self.start_button.setEnabled(not problems and self.model.path is not None)
            self.restart_preview()

    def _browse_take(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Take to play as a virtual camera",
                                                  self.take_edit.text() or self.model.last_folder("take"))
        if folder:
            self.take_edit.setText(folder)
            self._choice_changed()

    # --- study ----------------------------------------------------------------------------
    def _load_study(self) -> None:

        study = self.model.layout
        markers = study.markers if study is not None and study.markers.is_file() else \
            resource_path("markers.toml")
        self.layout_markers = read_markers(markers)
        self._colors = marker_colors(self.layout_markers)
        sentences = study.sentences if study is not None and study.sentences.is_file() else None
        done = sorted(p.name for p in study.recordings_dir.glob("*")) if study is not None else []
        self.prompt.set_sentences(load_sentences(sentences), done=done)
        if study is not None and not self.take_edit.text():
            takes = sorted(p for p in study.recordings_dir.glob("*") if (p / "frames.csv").is_file())
            if takes:
                self.take_edit.setText(str(takes[0]))
        self.message.setText("" if study else "Open a study to record into it.")
        self._choice_changed()

    def _study(self) -> StudyLayout:
        """The open study's layout; a FacelabError when none is open."""
        if self.model.layout is None:
            raise FacelabError("open a study to record into it")
        return self.model.layout

    @staticmethod
    def _manifest_paths(study: StudyLayout, folder: Path) -> dict[str, str]:
        """The manifest's calibration and markers: the study's, relative to the take ``folder``."""
        out = {}
        for key, path in (("calibration", study.calibration), ("markers", study.markers)):
            out[key] = Path(os.path.relpath(path, folder)).as_posix()
        return out

    # --- preview --------------------------------------------------------------------------
    def restart_preview(self) -> None:
        """(Re)start the idle preview on the chosen source (nothing when it cannot record)."""
        self.stop_preview()
        if (not self.preview_enabled or not self.isVisible() or self.layout_markers is None
                or self.device_problems() or self.recorder is not None):
            return
        live = LiveSources(self.choice())
        self._live = live
        self._start_preview(live.read_pair, on_start=live.open, on_stop=live.close)

    def _start_preview(self, read_pair, *, on_start=None, on_stop=None) -> None:
        if not self.preview_enabled:
            return
        thread = PreviewThread(read_pair, self.layout_markers, on_start=on_start, on_stop=on_stop)
        thread.frameReady.connect(self.show_preview)
        thread.failed.connect(lambda text: self.message.setText(f"Preview stopped: {text}"))
        self._preview = thread
        thread.start()

    def stop_preview(self) -> None:
        if self._preview is not None:
            self._preview.stop()
            self._preview.deleteLater()
            self._preview = None
        self._live = None

    def show_preview(self, frame: PreviewFrame) -> None:
        """Draw a preview frame pair with its candidates and the count of markers seen."""
        layout, total = self.layout_markers, len(self.layout_markers.markers)
        for side, image in enumerate((frame.left, frame.right)):
            cands = frame.candidates[side]
            self.views[side].set_image(image)
            self.views[side].set_points(cands.xy_px, colors=[self._colors[c] for c in cands.color],
                                        styles=["candidate"] * len(cands), draggable=False)
            seen = markers_seen(cands, layout)
            good = seen == total
            self.counts[side].setText(f"{('Left', 'Right')[side]}: {seen} of {total} markers seen"
                                      + (" ✓ whole layout" if good else ""))
            self.counts[side].setStyleSheet(GOOD if good else BAD)
        if self._preview is not None:
            self._preview.taken()

    # --- recording ------------------------------------------------------------------------
    def toggle_recording(self) -> None:
        if self.recorder is not None:
            self.stop_recording()
        elif self.start_button.isEnabled():
            self.start_recording()

    def start_recording(self, *, realtime: bool = True, duration_s: float | None = None):
        """Record the current sentence's take as a job; returns the job runner."""

        study = self._study()
        problems = self.device_problems()
        if problems:
            raise FacelabError(" ".join(problems), field="devices")
        self.stop_preview()
        cameras, microphone = self.choice().make_sources(realtime=realtime)
        self._taps = tuple(TapCamera(c) for c in cameras)
        folder = study.recording(self.prompt.current_take())
        self.recorder = Recorder(folder, cameras=self._taps, microphone=microphone,
                                 text=self.prompt.current_text(), duration_s=duration_s,
                                 **self._manifest_paths(study, folder))
        self._recording_index = self.prompt.current()
        self.start_button.setText("Stop (F9)")
        self.message.setText(f"Recording {folder.name}: “{self.prompt.current_text()}”")
        self._start_preview(self._tapped_pair)
        runner = self.context.job(self.recorder.run, title=f"Recording {folder.name}",
                                  on_success=self._recorded)
        if runner.is_running():
            runner.finished.connect(self._recording_ended)
        else:
            self._recording_ended()
        return runner

    def _tapped_pair(self):
        frames = [tap.latest() for tap in self._taps]
        return None if any(f is None for f in frames) else split_pair(frames)

    def stop_recording(self) -> None:
        if self.recorder is not None:
            self.recorder.stop()

    def _recorded(self, result) -> None:
        self.last_result = result
        state = "complete" if result.complete else f"stopped early: {result.note}"
        self.message.setText(f"Saved {result.folder.name}: {result.n_frames} frames, "
                             f"{result.audio_duration_s:.1f} s of audio, {result.frames_dropped} "
                             f"dropped ({state}).")
        self.prompt.mark_done(self._recording_index)
        if self._recording_index == self.prompt.current():
            self.prompt.next()
        self.model.notify_changed()

    def _recording_ended(self) -> None:
        self._show_status()
        self.stop_preview()
        self.recorder, self._taps = None, ()
        self.start_button.setText("Start recording (F9)")
        self._choice_changed()

    def _show_status(self) -> None:
        if self.recorder is not None:
            status = self.recorder.status()
            self.elapsed.setText(f"{status.elapsed_s:.1f} s")
            self.dropped.setText(f"{status.frames_written} frames, {status.frames_dropped} dropped")
            self.dropped.setStyleSheet(BAD if status.frames_dropped else "")
            self.meter.set_level_dbfs(status.audio_level_dbfs)
        elif self._live is not None:
            self.meter.set_level_dbfs(self._live.level_dbfs)

    def open_calibration_wizard(self) -> None:

        study = self.model.layout
        if study is None:
            self.message.setText("Open a study to calibrate its rig.")
            return
        self.stop_preview()
        wizard = CalibrationWizard(study.calibration, board_dir=study.board_dir,
                                   run_job=self.context.job, choice=self.choice(), parent=self)
        wizard.exec()
        self.restart_preview()

    def showEvent(self, event) -> None:  # noqa: N802 - Qt override: preview while shown
        super().showEvent(event)
        if not self._devices_searched:
            self._devices_searched = True
            self.find_devices()
        if self._preview is None:
            self.restart_preview()

    def hideEvent(self, event) -> None:  # noqa: N802 - Qt override
        if self.recorder is None:
            self.stop_preview()
        super().hideEvent(event)

    def shutdown(self) -> None:
        """Stop recording and the preview thread (the window is closing)."""
        self.stop_recording()
        self.stop_preview()
