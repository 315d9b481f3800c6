"""The Face tab: watch Mike speak — a file, typed Turkish text, or the microphone live.

Three modes, chosen in a bar at the top (for speech therapists):

- **Open file**: an audio file (synthesized by the study's model), a measured take (``uNNN.c3d``
  of a corpus, with the synthesized track beside it when the study has a model) or a
  synthesized result (``.fap`` or ``.c3d``); loading runs as a job (:mod:`pipeline.mpeg4.video_export`).
- **Type text**: Turkish text spoken by the built-in voice with a voice, rate (wpm) and pitch
  chosen beside the text box, then synthesized (:func:`pipeline.mpeg4.text_to_face.say`, a job) and played.
- **Live microphone**: start / stop, a level meter, a latency readout, the recognised phone and
  Mike moving with the stream (:class:`app.tabs.face_live.LiveRunner`); "Play a file as the
  microphone" where there is no sound card; "Save as take…" keeps what was captured.

File and text results play with one :class:`widgets.face_view.FaceView` per track (measured and
synthesized side by side), play / pause, a scrub slider, speed 0.25×–1× (audio time-stretched,
pitch kept), a loop selection, front / profile view, an exaggeration slider that scales the
displacements, and "Export video…". The animation follows :class:`pipeline.mpeg4.playback.PlaybackClock`
— the audio clock when a sound device plays, a timer otherwise, with a visible note saying so.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSlider,
    QSpinBox,
    QStackedWidget,
    QTabBar,
    QVBoxLayout,
    QWidget,
)

from app.tabs.context import TabContext
from app.tabs.face_live import LiveMode
from pipeline.codebook.model import load_model
from pipeline.core.errors import FacelabError
from pipeline.mpeg4.face_model import load_mike
from pipeline.mpeg4.fap_decoder import FapDecoder
from pipeline.mpeg4.playback import PlaybackClock
from pipeline.mpeg4.text_to_face import say
from pipeline.mpeg4.video_export import (
    FaceAnimation,
    animation_from_audio,
    animation_from_result,
    animation_from_take,
    export_video,
    face_vertices,
    frames_between,
)
from pipeline.speech.tts import DEFAULT_PITCH, DEFAULT_RATE_WPM, MAIN_VOICES, PITCH_RANGE, RATE_RANGE_WPM
from widgets.face_view import FaceView

log = logging.getLogger(__name__)

SPEEDS = (1.0, 0.75, 0.5, 0.25)
SCRUB_STEPS_PER_S = 100
#: The display tick: faster than the 25 fps FAP rate, so the face follows the clock closely.
TICK_MS = 20
MODES = ("Open file", "Type text", "Live microphone")


class FaceTab(QWidget):
    """Mike speaking, with the audio, measured and synthesized side by side, or live."""

    title = "Face"

    def __init__(self, context: TabContext, parent: QWidget | None = None, *,
                 open_stream="default", synthesizer_factory=None) -> None:
        super().__init__(parent)

        self.context = context
        self.face = load_mike()
        self.decoder = FapDecoder(self.face)
        self.open_stream = open_stream
        self.animation: FaceAnimation | None = None
        self.clock: PlaybackClock | None = None
        self.displacements: dict[str, np.ndarray] = {}
        self.views: dict = {}
        self.exaggeration = 1.0
        self.trained = None
        self._build()
        self.live = LiveMode(self, synthesizer_factory=synthesizer_factory)
        self.mode_stack.addWidget(self.live.controls)
        self.views_row.addWidget(self.live.view, 1)
        self.live.view.hide()
        self.timer = QTimer(self)
        self.timer.setInterval(TICK_MS)
        self.timer.setTimerType(Qt.TimerType.PreciseTimer)
        self.timer.timeout.connect(self.tick)
        context.model.studyOpened.connect(self._forget_model)
        context.model.studyClosed.connect(self._forget_model)

    def _forget_model(self, *_args) -> None:
        """Another study: its own model is loaded when next needed; live stops."""
        self.trained = None
        self.live.stop()

    # --- layout --------------------------------------------------------------------------------
    def _build(self) -> None:
        self.mode_bar = QTabBar(self)
        for name in MODES:
            self.mode_bar.addTab(name)
        self.mode_bar.currentChanged.connect(self.set_mode)
        self.mode_stack = QStackedWidget(self)
        self.mode_stack.addWidget(self._file_row())
        self.mode_stack.addWidget(self._text_row())
        self.status = QLabel("Open something to play, or type text.", self)
        self.note = QLabel("", self)
        self.note.setStyleSheet("color: #b36b00; font-weight: bold")
        self.note.setWordWrap(True)
        self.views_row = QHBoxLayout()
        self.playback = QWidget(self)
        self.play_button = QPushButton("Play", self)
        self.play_button.clicked.connect(self.toggle_play)
        self.scrub = QSlider(Qt.Orientation.Horizontal, self)
        self.scrub.sliderMoved.connect(lambda v: self.seek(v / SCRUB_STEPS_PER_S))
        self.time_label = QLabel("0.00 s", self)
        self.speed_combo = QComboBox(self)
        self.speed_combo.addItems([f"{s:g}×" for s in SPEEDS])
        self.speed_combo.currentIndexChanged.connect(lambda i: self.set_speed(SPEEDS[i]))
        self.loop_check = QCheckBox("Loop", self)
        self.loop_start = QDoubleSpinBox(self, suffix=" s", decimals=2, singleStep=0.05)
        self.loop_end = QDoubleSpinBox(self, suffix=" s", decimals=2, singleStep=0.05)
        for w in (self.loop_check, self.loop_start, self.loop_end):
            (w.toggled if w is self.loop_check else w.valueChanged).connect(self._apply_loop)
        self.view_combo = QComboBox(self)
        self.view_combo.addItems(["front", "profile"])
        self.view_combo.currentTextChanged.connect(self.set_view)
        self.exaggeration_slider = QSlider(Qt.Orientation.Horizontal, self)
        self.exaggeration_slider.setRange(0, 300)
        self.exaggeration_slider.setValue(100)
        self.exaggeration_slider.valueChanged.connect(lambda v: self.set_exaggeration(v / 100))
        self.exaggeration_slider.setMaximumWidth(180)
        self.exaggeration_label = QLabel("exaggeration 100 %", self)
        self.export_button = QPushButton("Export video…", self)
        self.export_button.clicked.connect(self.ask_export)
        transport = QHBoxLayout(self.playback)
        transport.setContentsMargins(0, 0, 0, 0)
        for w in (self.play_button, self.scrub, self.time_label, QLabel("speed", self),
                  self.speed_combo, self.loop_check, self.loop_start, self.loop_end,
                  self.export_button):
            transport.addWidget(w, 3 if w is self.scrub else 0)
        controls = QHBoxLayout()
        controls.addWidget(self.playback, 1)
        controls.addStretch(0)
        for w in (self.view_combo, self.exaggeration_label, self.exaggeration_slider):
            controls.addWidget(w)
        layout = QVBoxLayout(self)
        layout.addWidget(self.mode_bar)
        layout.addWidget(self.mode_stack)
        layout.addWidget(self.status)
        layout.addWidget(self.note)
        layout.addLayout(self.views_row, 1)
        layout.addLayout(controls)
        self._enable(False)

    def _file_row(self) -> QWidget:
        row = QWidget(self)
        self.open_button = QPushButton("Open audio, take or result…", row)
        self.open_button.clicked.connect(self.ask_open)
        box = QHBoxLayout(row)
        box.setContentsMargins(0, 0, 0, 0)
        box.addWidget(self.open_button)
        box.addWidget(QLabel("a .wav with its .TextGrid, a take (.c3d) or a result "
                             "(.fap, .c3d)", row), 1)
        return row

    def _text_row(self) -> QWidget:
        row = QWidget(self)
        self.text_edit = QLineEdit(row)
        self.text_edit.setPlaceholderText("Type Turkish text for Mike to say, e.g. "
                                          "Merhaba, nasılsın?")
        self.voice_combo = QComboBox(row)
        for name in MAIN_VOICES:
            self.voice_combo.addItem(f"{name} ({'male' if name[0] == 'm' else 'female'})", name)
        self.voice_combo.setToolTip("The built-in Turkish voice: male m1–m8, female f1–f5")
        self.rate_spin = QSpinBox(row, minimum=RATE_RANGE_WPM[0], maximum=RATE_RANGE_WPM[1],
                                  singleStep=10, suffix=" wpm")
        self.rate_spin.setValue(DEFAULT_RATE_WPM)
        self.rate_spin.setToolTip("Speaking rate, words per minute (slower helps lip reading)")
        self.pitch_spin = QSpinBox(row, minimum=PITCH_RANGE[0], maximum=PITCH_RANGE[1],
                                   singleStep=5)
        self.pitch_spin.setValue(DEFAULT_PITCH)
        self.pitch_spin.setToolTip("Pitch 0–100 (50: the voice's own)")
        self.say_button = QPushButton("Say", row)
        self.say_button.clicked.connect(lambda: self.say(self.text_edit.text()))
        self.text_edit.returnPressed.connect(self.say_button.click)
        box = QHBoxLayout(row)
        box.setContentsMargins(0, 0, 0, 0)
        for w in (self.text_edit, QLabel("voice", row), self.voice_combo, QLabel("rate", row),
                  self.rate_spin, QLabel("pitch", row), self.pitch_spin, self.say_button):
            box.addWidget(w, 1 if w is self.text_edit else 0)
        return row

    def _enable(self, on: bool) -> None:
        for w in (self.play_button, self.scrub, self.speed_combo, self.loop_check,
                  self.loop_start, self.loop_end, self.export_button):
            w.setEnabled(on)

    def set_mode(self, index: int) -> None:
        """Show the controls of mode ``index`` (0 file, 1 text, 2 live)."""
        if self.mode_bar.currentIndex() != index:
            self.mode_bar.setCurrentIndex(index)      # comes back here through the signal
            return
        live = index == 2
        self.mode_stack.setCurrentIndex(index)
        if live:
            self.pause()
        else:
            self.live.stop()
        self.playback.setVisible(not live)
        for view in self.views.values():
            view.setVisible(not live)
        self.live.view.setVisible(live)
        if live:
            self.live.entered()
        elif self.animation is None:
            self.status.setText("Open something to play." if index == 0 else
                                "Type Turkish text and press Say.")
        if not live:
            self.note.setText(self.clock.note if self.clock is not None else "")
            self.note.setVisible(bool(self.note.text()))

    # --- loading -------------------------------------------------------------------------------
    def study_model(self):
        """The open study's trained model (``results/model/codebook``), or None."""
        if self.trained is not None:
            return self.trained
        study = self.context.model.layout
        target = None if study is None else study.codebook_model
        if target is None or not target.with_suffix(".json").is_file():
            return None
        self.trained = load_model(target)
        return self.trained

    def ask_open(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open audio, take or result", "",
                                              "Speech or motion (*.wav *.c3d *.fap)")
        if path:
            self.open_path(path)

    def open_path(self, path) -> None:
        """A ``.wav`` (synthesized), a take ``.c3d`` (beside ``neutral.c3d``), or a result."""
        path = Path(path)
        self.set_mode(0)
        if path.suffix.lower() == ".wav":
            try:
                model = self._need_model()
            except FacelabError:
                return
            self._load(animation_from_audio, path, model, title="Synthesize")
        elif path.suffix.lower() == ".c3d" and (path.parent / "neutral.c3d").is_file():
            self._load(animation_from_take, path, model=self.study_model(), title="Load take")
        else:
            self._load(animation_from_result, path, model=self.study_model(), title="Load result")

    def say(self, text: str) -> None:
        """Speak ``text`` with the chosen voice, rate and pitch, synthesize, show and play it."""
        self.set_mode(1)
        if not text.strip():
            self.status.setText("Type some Turkish text first.")
            return
        try:
            model = self._need_model()
        except FacelabError:
            return
        self.status.setText("Say…")
        self.context.job(say, text, model, voice=self.voice_combo.currentData(),
                         rate_wpm=self.rate_spin.value(), pitch=self.pitch_spin.value(),
                         title="Say", on_success=self._said)

    def _said(self, animation: FaceAnimation) -> None:
        self.set_animation(animation)
        self.play()

    def _need_model(self):
        model = self.study_model()
        if model is None:
            self.status.setText("No trained model: open a study with results/model/codebook.")
            raise FacelabError("no trained model: open a study with results/model/codebook "
                               "(train one in the Training tab)")
        return model

    def _load(self, fn, *args, title: str, **kwargs) -> None:
        self.status.setText(f"{title}…")
        self.context.job(fn, *args, title=title, on_success=self.set_animation, **kwargs)

    def set_animation(self, animation: FaceAnimation) -> None:
        """Show ``animation`` (its tracks side by side) and make its clock."""
        self.pause()
        if self.clock is not None:
            self.clock.close()
        self.animation = animation
        self.displacements = {k: face_vertices(self.decoder, s) - self.decoder.neutral_mm
                              for k, s in animation.tracks.items()}
        for view in self.views.values():
            self.views_row.removeWidget(view)
            view.close()
            view.deleteLater()
        self.views = {k: FaceView(self.face, title=k, parent=self) for k in animation.tracks}
        for i, view in enumerate(self.views.values()):
            view.set_view(self.view_combo.currentText())
            self.views_row.insertWidget(i, view, 1)
        self.clock = PlaybackClock(duration_s=animation.duration_s, samples=animation.samples,
                                   rate_hz=animation.rate_hz, open_stream=self.open_stream)
        self.clock.set_speed(SPEEDS[self.speed_combo.currentIndex()])
        self.note.setText(self.clock.note)
        self.note.setVisible(bool(self.clock.note))
        self.scrub.setRange(0, int(round(animation.duration_s * SCRUB_STEPS_PER_S)))
        for box in (self.loop_start, self.loop_end):
            box.setRange(0.0, animation.duration_s)
        self.loop_end.setValue(animation.duration_s)
        self.status.setText(f"{animation.title}: {animation.duration_s:.2f} s, "
                            f"{', '.join(animation.tracks)}")
        self._enable(True)
        self.show_time(0.0)

    # --- playback ------------------------------------------------------------------------------
    def vertices_at(self, label: str, time_s: float) -> np.ndarray:
        """(V, 3) vertices of track ``label`` at ``time_s``, with the exaggeration, mm."""
        seq = self.animation.tracks[label]
        return self.decoder.neutral_mm + self.exaggeration * \
            frames_between(self.displacements[label], seq.fps, time_s)

    def show_time(self, time_s: float) -> None:
        for label, view in self.views.items():
            view.set_vertices(self.vertices_at(label, time_s))
        self.time_label.setText(f"{time_s:.2f} s")
        self.scrub.blockSignals(True)
        self.scrub.setValue(int(round(time_s * SCRUB_STEPS_PER_S)))
        self.scrub.blockSignals(False)

    def tick(self) -> None:
        if self.clock is None:
            return
        # Show the face for the moment the frame reaches the screen: the clock's position plus
        # the views' measured render-and-swap time.
        ahead_s = sum(v.render_latency_s for v in self.views.values()) if self.clock.playing else 0.0
        self.show_time(min(self.clock.position_s() + ahead_s, self.clock.duration_s))
        if not self.clock.playing:
            self.timer.stop()
            self.play_button.setText("Play")

    def toggle_play(self) -> None:
        if self.clock is not None and self.clock.playing:
            self.pause()
        else:
            self.play()

    def play(self) -> None:
        if self.clock is None:
            return
        self.clock.play()
        self.timer.start()
        self.play_button.setText("Pause")

    def pause(self) -> None:
        if self.clock is not None:
            self.clock.pause()
        self.timer.stop()
        self.play_button.setText("Play")

    def seek(self, time_s: float) -> None:
        if self.clock is not None:
            self.clock.seek(time_s)
            self.show_time(self.clock.position_s())

    def set_speed(self, speed: float) -> None:
        if self.clock is not None:
            self.clock.set_speed(speed)

    def _apply_loop(self, *_args) -> None:
        if self.clock is None:
            return
        a, b = self.loop_start.value(), self.loop_end.value()
        self.clock.set_loop(a, b) if self.loop_check.isChecked() and b > a else \
            self.clock.set_loop(None)

    def set_view(self, view: str) -> None:
        for v in [*self.views.values(), self.live.view]:
            v.set_view(view)

    def set_exaggeration(self, factor: float) -> None:
        self.exaggeration = float(factor)
        self.exaggeration_label.setText(f"exaggeration {factor * 100:.0f} %")
        if self.clock is not None:
            self.show_time(self.clock.position_s())

    # --- export --------------------------------------------------------------------------------
    def ask_export(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export video", "", "MP4 video (*.mp4)")
        if path:
            self.export(path)

    def export(self, path, *, view: str | None = None) -> None:
        """Write the animation as an MP4 with its audio, as a job."""
        if self.animation is None:
            return
        self.context.job(export_video, self.animation, Path(path), face=self.face,
                         view=view or self.view_combo.currentText(),
                         exaggeration=self.exaggeration, title="Export video",
                         on_success=lambda p: self.status.setText(f"written {p}"))

    def shutdown(self) -> None:
        """Stop playback and the live input, and wait for the live worker (window closing)."""
        self.timer.stop()
        self.live.close()
        if self.clock is not None:
            self.clock.close()

    def closeEvent(self, event) -> None:  # noqa: N802 - Qt override
        self.shutdown()
        super().closeEvent(event)
