"""The Face tab's Live mode: the microphone (or a file played as one) to Mike, as it is spoken.

Consumes audio blocks from an input (:func:`pipeline.live.session.open_input`, or
:class:`pipeline.live.session.VirtualInput` playing a file in real time where there is no sound
card) and a streaming synthesizer (:class:`pipeline.live.streaming.LiveSynthesizer` of the study's model
and aligner); produces, on the GUI thread, the newest :class:`pipeline.live.streaming.LiveFrame` drawn on
Mike, a level meter, a latency readout and the recognised phone, and on request a saved take
(:func:`pipeline.live.streaming.save_live_take`, a job).

Threads: the input's callback (its own thread) only queues the block in a
:class:`pipeline.live.session.LiveSession` and returns; a worker thread (:class:`LiveRunner`) runs
the synthesizer on the queue, and the session keeps all audio and frames; the worker tells the
GUI thread through a queued Qt signal, at most one pending at a time, and the GUI draws only the
newest frame — it never waits for the worker. An input overflow, a device that disappears, or
the synthesizer falling more than ``MAX_BACKLOG_S`` behind is shown in the tab; what was
captured is kept and can be saved.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal, Slot
from PySide6.QtWidgets import QFileDialog, QHBoxLayout, QLabel, QPushButton, QWidget

from pipeline.core.errors import FacelabError
from pipeline.formats.faps import N_FAPS
from pipeline.formats.phoneset import LETTER_TO_PHONE, SHORT_PAUSE, SILENCE
from pipeline.live.session import LiveSession, VirtualInput, open_input, save_live_take
from pipeline.live.streaming import LiveSynthesizer
from pipeline.mpeg4.fap_encoder import ENCODED_FAPS
from pipeline.speech.hmm import load_hmm
from pipeline.speech.phone_recognition import load_bigram
from widgets.face_view import FaceView
from widgets.level_meter import LevelMeter

log = logging.getLogger(__name__)

RATE_HZ = 16000
BLOCK_S = 0.01
#: The longest live session kept, s (then it stops by itself).
MAX_SECONDS = 600.0
#: Audio waiting for the synthesizer beyond this is reported as falling behind, s.
MAX_BACKLOG_S = 1.0
WATCH_MS = 500
NO_MICROPHONE = ("No microphone: {why}. Use “Play a file as the microphone…” to watch Mike "
                 "follow a recording as if it were spoken now.")


# --- inputs (module functions so that tests can replace them) ------------------------------
def open_microphone(callback, *, on_status=None):
    """The default microphone, started, calling ``callback(samples)``; FacelabError without one."""
    source = open_input(None, rate_hz=RATE_HZ, block_s=BLOCK_S, callback=callback,
                        status_callback=on_status)
    source.start()
    return source


def open_file_input(path, callback, *, on_status=None):
    """``path`` played in real time through ``callback(samples)`` as if it were the microphone."""
    source = VirtualInput(path, realtime=True, block_s=BLOCK_S, callback=callback,
                          status_callback=on_status, rate_hz=RATE_HZ)
    source.start()
    return source


def microphone_problem() -> str | None:
    """Why there is no microphone to record from (None when an input device is listed)."""
    try:
        import sounddevice  # deferred: optional, needs the PortAudio library
        devices = sounddevice.query_devices()
    except Exception as error:  # noqa: BLE001 - PortAudio missing or failing: no microphone
        return f"audio input is unavailable ({error})"
    if not any(d["max_input_channels"] > 0 for d in devices):
        return "this computer lists no audio input device"
    return None


def close_input(source) -> None:
    """Stop an input; errors of a device that is already gone are logged only."""
    try:
        source.stop()
    except Exception:
        log.warning("stopping the live input failed", exc_info=True)


def phone_text(label: str) -> str:
    """A recognised tr29 label as a therapist reads it: the Turkish letter (``S1`` → ``ş``)."""
    if label == SILENCE:
        return "(silence)"
    if label == SHORT_PAUSE:
        return "(pause)"
    letters = {phone: letter for letter, phone in LETTER_TO_PHONE.items()}
    return letters.get(label, label)


def default_synthesizer(model, hmm, *, bigram=None):
    """The live synthesizer of a codebook model and its aligner, with the phone bigram
    (:class:`pipeline.speech.phone_recognition.PhoneBigram`, or None for a flat phone loop)."""
    return LiveSynthesizer(model, hmm, rate_hz=RATE_HZ, bigram=bigram)


# --- the worker ----------------------------------------------------------------------------
class LiveRunner(QObject):
    """Runs a :class:`pipeline.live.session.LiveSession` on a worker thread.

    :meth:`feed` and :meth:`report` are the input's callbacks (audio thread): they queue the
    block or the status and return at once. Signals (queued to the GUI thread):
    ``framesReady()`` when a newer frame is there (at most one pending), ``faulted(kind,
    message)`` for input trouble (``overflow``, ``lost``, ``ended``), ``failed(str)``
    when the synthesizer raised, ``finished()`` once the worker has ended (after the flush).
    """

    framesReady = Signal()
    faulted = Signal(str, str)
    failed = Signal(str)
    finished = Signal()

    def __init__(self, synthesizer, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.session = LiveSession(synthesizer, max_seconds=MAX_SECONDS)
        self.samples_fed = 0
        self._last_arrival = time.monotonic()
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._latest = None
        self._notified = False
        self._thread = threading.Thread(target=self._run, name="facelab-live", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def feed(self, samples) -> None:
        """Audio thread: queue the block (mono float32); never waits for the worker."""
        if self._stopping.is_set():
            return
        block = np.asarray(samples, dtype=np.float32)
        block = block.mean(axis=1) if block.ndim == 2 else block.reshape(-1)
        self._last_arrival = time.monotonic()
        self.samples_fed += block.shape[0]
        self.session.callback(block)

    def report(self, status) -> None:
        """Audio thread: an :class:`pipeline.live.session.InputStatus` to keep and show."""
        self.session.status_callback(status)
        self.faulted.emit(status.kind, status.message)

    def stop(self) -> None:
        """Ask the worker to synthesize what is queued, flush and end; returns at once."""
        self._stopping.set()

    def wait(self, timeout_s: float = 5.0) -> bool:
        """Block until the worker has ended (closing the window); False on timeout."""
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def backlog_s(self) -> float:
        """Audio received but not synthesized yet, s."""
        return max(self.samples_fed / RATE_HZ - self.session.duration_s, 0.0)

    def take_latest(self):
        """GUI thread: ``(frame, delay_s)`` of a frame newer than the last taken, or None; re-arms
        the signal."""
        with self._lock:
            latest = self._latest if self._notified else None
            self._notified = False
        return latest

    def _run(self) -> None:  # worker thread
        session = self.session
        try:
            while not (self._stopping.is_set() or session.ended):
                arrived = self._last_arrival
                self._publish(session.process(timeout_s=0.05), arrived)
            self._publish(session.finish(), None)
        except FacelabError as error:
            self.failed.emit(str(error))
        except Exception as error:
            log.error("live synthesis failed", exc_info=True)
            self.failed.emit(f"live synthesis failed ({type(error).__name__}: {error})")
        finally:
            self._stopping.set()
            self.finished.emit()

    def _publish(self, frames, arrived: float | None) -> None:
        if not frames:
            return
        delay = 0.0 if arrived is None else max(time.monotonic() - arrived, 0.0)
        with self._lock:
            self._latest = (frames[-1], delay)
            notify, self._notified = not self._notified, True
        if notify:
            self.framesReady.emit()


# --- the mode ------------------------------------------------------------------------------
class LiveMode(QObject):
    """The Live mode's controls (``controls``) and view (``view``) for a :class:`FaceTab`."""

    def __init__(self, tab, *, synthesizer_factory=None) -> None:
        super().__init__(tab)

        self.tab = tab
        self.synthesizer_factory = synthesizer_factory or self._default_synthesizer
        self.runner: LiveRunner | None = None
        self.source = None
        self.session_runner: LiveRunner | None = None      # the last finished one, to save
        self.source_name = ""
        self.hmm = None
        self.frames_drawn = 0
        self.controls = row = QWidget(tab)
        self.start_button = QPushButton("Start microphone", row)
        self.start_button.clicked.connect(self.toggle)
        self.file_button = QPushButton("Play a file as the microphone…", row)
        self.file_button.clicked.connect(self.ask_file)
        self.meter = LevelMeter(row)
        self.latency_label = QLabel("latency – ms", row)
        self.phone_label = QLabel("–", row)
        self.phone_label.setStyleSheet("font-size: 18pt; font-weight: bold; min-width: 3em")
        self.save_button = QPushButton("Save as take…", row)
        self.save_button.clicked.connect(self.ask_save)
        self.save_button.setEnabled(False)
        box = QHBoxLayout(row)
        box.setContentsMargins(0, 0, 0, 0)
        for w in (self.start_button, self.file_button, QLabel("level", row), self.meter,
                  self.latency_label, QLabel("phone", row), self.phone_label, self.save_button):
            box.addWidget(w, 1 if w is self.meter else 0)
        self.view = FaceView(tab.face, title="Mike, live from the input", parent=tab)
        self.watch = QTimer(self)                  # a cheap look at the backlog, twice a second
        self.watch.setInterval(WATCH_MS)
        self.watch.timeout.connect(self._check_backlog)
        self._behind = False

    # --- state ---------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self.runner is not None

    def entered(self) -> None:
        """The tab switched to Live mode: say what is needed and whether a microphone is there."""
        if self.running:
            return
        problem = microphone_problem()
        self.file_button.setStyleSheet("font-weight: bold" if problem else "")
        self._say("Live: press “Start microphone” and speak, or play a file as the microphone.",
                  note=NO_MICROPHONE.format(why=problem) if problem else "")

    def _models(self):
        """(codebook model, aligner HMM) of the open study; FacelabError when missing."""
        model = self.tab.study_model()
        study = self.tab.context.model.layout
        aligner = None if study is None else study.aligner_model
        if model is None or aligner is None or not aligner.with_suffix(".json").is_file():
            raise FacelabError("Live needs a trained model and its aligner "
                               "(results/model/codebook and aligner): train one in the "
                               "Training tab")
        if self.hmm is None or self.hmm[0] != aligner:
            self.hmm = (aligner, load_hmm(aligner))
        return model, self.hmm[1]

    def _default_synthesizer(self, model, hmm):
        """:func:`default_synthesizer` with the study's ``results/model/phone_bigram.json``
        when there is one (FacelabError when that file is unreadable)."""
        study = self.tab.context.model.layout
        bigram = None if study is None or not study.phone_bigram.is_file() else \
            load_bigram(study.phone_bigram)
        return default_synthesizer(model, hmm, bigram=bigram)

    def _say(self, text: str, *, note: str | None = None) -> None:
        self.tab.status.setText(text)
        if note is not None:
            self.tab.note.setText(note)
            self.tab.note.setVisible(bool(note))

    # --- start / stop --------------------------------------------------------------------------
    def toggle(self) -> None:
        self.stop() if self.running else self.start_microphone()

    def start_microphone(self) -> bool:
        """Start live synthesis from the microphone; False (and a visible note) without one."""
        return self._start(lambda runner: open_microphone(runner.feed, on_status=runner.report),
                           "the microphone")

    def ask_file(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self.tab, "Play a file as the microphone", "",
                                              "Speech (*.wav *.flac)")
        if path:
            self.play_file(path)

    def play_file(self, path) -> bool:
        """Play ``path`` in real time as if it were the microphone."""
        path = Path(path)
        return self._start(lambda runner: open_file_input(path, runner.feed,
                                                          on_status=runner.report),
                           path.name)

    def _start(self, open_source, name: str) -> bool:
        if self.running:
            self.stop()
        try:
            model, hmm = self._models()
            runner = LiveRunner(self.synthesizer_factory(model, hmm), self)
        except FacelabError as error:
            self._say(f"Live: {error}", note="")
            return False
        runner.framesReady.connect(self.draw_latest)
        runner.faulted.connect(self._on_fault)
        runner.failed.connect(self._on_failed)
        runner.finished.connect(self._on_finished)
        try:
            source = open_source(runner)         # blocks queue in the session until started
        except FacelabError as error:
            why = microphone_problem() or error.message
            self._say("Live: no input.", note=NO_MICROPHONE.format(why=why)
                      if name == "the microphone" else f"Cannot play {name}: {error}")
            self.file_button.setStyleSheet("font-weight: bold")
            return False
        runner.start()
        self.source = source
        self.runner, self.source_name, self.frames_drawn = runner, name, 0
        self._behind = False
        self.watch.start()
        self.start_button.setText("Stop")
        self.file_button.setEnabled(False)
        self.save_button.setEnabled(False)
        if name == "the microphone":
            self._say("Live from the microphone: speak now.", note="")
        else:
            problem = microphone_problem()
            self._say(f"Live: playing {name} as the microphone.",
                      note=f"No microphone ({problem}): {name} plays as if it were spoken now."
                      if problem else "")
        return True

    def stop(self) -> None:
        """Stop the input; the worker finishes the queued audio and the take can be saved."""
        if self.source is not None:
            close_input(self.source)
            self.source = None
        if self.runner is not None:
            self.runner.stop()

    def close(self) -> None:
        """Stop and wait for the worker (closing the window)."""
        runner = self.runner
        self.stop()
        if runner is not None:
            runner.wait()

    @Slot()
    def _on_finished(self) -> None:
        runner = self.sender()
        if not isinstance(runner, LiveRunner) or runner is not self.runner:
            return
        self.draw_latest()
        if self.source is not None:              # the input ended by itself (end of the file)
            close_input(self.source)
            self.source = None
        self.runner, self.session_runner = None, runner
        self.watch.stop()
        self.start_button.setText("Start microphone")
        self.file_button.setEnabled(True)
        session = runner.session
        self.save_button.setEnabled(session.duration_s > 0)
        self.tab.status.setText(f"Live stopped: {session.duration_s:.1f} s captured, "
                                f"{len(session.frames)} frames. “Save as take…” keeps them.")

    def _check_backlog(self) -> None:
        behind = self.runner is not None and self.runner.backlog_s() > MAX_BACKLOG_S
        if behind and not self._behind:
            self._say(self.tab.status.text(), note="The computer cannot keep up: Mike lags the "
                      f"voice by more than {MAX_BACKLOG_S:g} s (nothing is lost).")
        self._behind = behind

    @Slot(str, str)
    def _on_fault(self, kind: str, message: str) -> None:
        if kind == "ended":
            self.stop()
            return
        text = message[0].upper() + message[1:]
        if "kept" not in text:
            text += " What was captured is kept."
        self._say(self.tab.status.text(), note=text)
        if kind == "lost":
            self.stop()

    @Slot(str)
    def _on_failed(self, message: str) -> None:
        self._say("Live stopped by an error.", note=message)
        if self.source is not None:
            close_input(self.source)
            self.source = None

    # --- drawing -------------------------------------------------------------------------------
    def vertices(self, frame) -> np.ndarray:
        """(V, 3) Mike's vertices for a frame's FAPs, with the tab's exaggeration, mm."""
        faps = np.asarray(frame.faps, dtype=float).reshape(-1)
        if faps.shape[0] != N_FAPS:                      # the 20 encoded FAPs, ascending
            full = np.full(N_FAPS, np.nan)
            full[np.array(sorted(ENCODED_FAPS)) - 1] = faps
            faps = full
        return self.tab.decoder.deform(np.nan_to_num(faps), mask=np.isfinite(faps),
                                       exaggeration=self.tab.exaggeration)

    @Slot()
    def draw_latest(self) -> None:
        """Draw the newest frame (GUI thread); older ones are skipped, never waited for."""
        runner = self.runner if self.runner is not None else self.sender()
        latest = runner.take_latest() if isinstance(runner, LiveRunner) else None
        if latest is None:
            return
        self.show_frame(*latest)

    def show_frame(self, frame, delay_s: float = 0.0) -> None:
        """Draw one frame: Mike, the level, the latency (``frame.latency_s`` + ``delay_s``), the
        phone."""
        self.view.set_vertices(self.vertices(frame))
        level = float(frame.level_db)
        self.meter.set_level_dbfs(level if math.isfinite(level) else -math.inf)
        latency_ms = 1000 * (float(frame.latency_s) + delay_s)
        self.latency_label.setText(f"latency {latency_ms:.0f} ms")
        self.latency_label.setToolTip(f"{1000 * float(frame.latency_s):.0f} ms look-ahead and "
                                      f"analysis, {1000 * delay_s:.0f} ms computing")
        self.phone_label.setText(phone_text(str(frame.phone)))
        self.phone_label.setToolTip(f"recognised phone: {frame.phone} (tr29)")
        self.frames_drawn += 1

    # --- saving --------------------------------------------------------------------------------
    def ask_save(self) -> None:
        study = self.tab.context.model.layout
        start = str(study.live_dir) if study is not None else ""
        folder = QFileDialog.getExistingDirectory(self.tab, "Save the live take in", start)
        if folder:
            self.save(Path(folder) / time.strftime("live-%Y%m%d-%H%M%S"))

    def save(self, out_dir) -> None:
        """Save the last live session (its audio and synthesized FAPs) as a take, as a job."""
        runner = self.session_runner
        if runner is None or runner.session.duration_s == 0:
            self.tab.status.setText("Nothing captured to save yet.")
            return
        model, _ = self._models()
        self.tab.context.job(save_live_take, runner.session, Path(out_dir), model,
                             title="Save live take",
                             on_success=lambda p: self.tab.status.setText(
                                 f"Live take saved: {Path(p).parent}"))

