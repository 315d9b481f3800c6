"""The Trajectories tab: the paper's Figure 10 for any utterance of the study's corpus.

Consumes the open study's ``corpus/`` (``.wav``, ``.TextGrid``, ``.c3d``) and its trained model
``results/model/codebook`` (:func:`pipeline.codebook.model.load_model`); produces a view: the waveform
with phone labels, the centre upper-lip and lower-lip y trajectories (original, synthesized raw
and smoothed; :func:`pipeline.evaluation.figures.utterance_trajectories`), any marker axis or PC on
request, a cursor that plays the audio from its time, and the codebook entries that made the
frame under the cursor with their weights. Exports the figure as PNG or SVG.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QComboBox,
    QFileDialog,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.tabs.context import TabContext
from pipeline.codebook.model import TrainedModel, load_model
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn
from pipeline.evaluation import figures
from pipeline.study.layout import StudyLayout
from widgets.trajectory_plot import TrajectoryPlot

log = logging.getLogger(__name__)

ENTRY_COLUMNS = ("Entry", "Context (l | c | r)", "Recorded in", "Score (eq. 3)", "Weight")


def model_path(study: Path | None) -> Path | None:
    """The study's trained model (``results/model/codebook.json``), or None."""
    if study is None:
        return None
    path = StudyLayout(Path(study)).codebook_model.with_suffix(".json")
    return path if path.is_file() else None


def audio_output() -> tuple[object | None, str]:
    """``(sounddevice module, "")`` when audio can be played, else ``(None, why not)``."""
    try:
        import sounddevice  # deferred: optional, needs the PortAudio library
    except (ImportError, OSError) as error:
        return None, f"Playback off: sounddevice is unavailable ({error})."
    try:
        sounddevice.query_devices(kind="output")
    except Exception as error:  # noqa: BLE001 - PortAudioError, ValueError: no output device
        return None, f"Playback off: no audio output device ({error})."
    return sounddevice, ""


def load_utterance(corpus: Path, speaker: str, uid: str, model: TrainedModel | str | Path, *,
                   progress: ProgressFn | None = None, cancel: CancelFn | None = None
                   ) -> tuple[TrainedModel, figures.UtteranceTrajectories]:
    """Job: ``(model, UtteranceTrajectories)`` (the model is loaded when a path is given)."""
    if isinstance(model, (str, Path)):
        model = load_model(model)
    return model, figures.utterance_trajectories(corpus, speaker, uid, model, progress=progress,
                                                 cancel=cancel)


class TrajectoriesTab(QWidget):
    """Figure 10 for a chosen utterance, extra channels on request, cursor entries, playback."""

    title = "Trajectories"

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context = context
        self.model = context.model
        self.trained = None            # TrainedModel, loaded with the first utterance
        self._trained_key = None
        self.data: figures.UtteranceTrajectories | None = None
        self.channels: list[tuple[str, str]] = []
        self.sounddevice, self.audio_note = audio_output()
        self._build()
        self.model.studyOpened.connect(lambda _p: self.refresh())
        self.model.studyChanged.connect(self.refresh)
        self.model.studyClosed.connect(self.refresh)
        self.refresh()

    # --- layout ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.utterance_box = QComboBox(self)
        self.utterance_box.setMinimumContentsLength(18)
        self.utterance_box.setToolTip("Utterance of the corpus (speaker/id)")
        self.utterance_box.currentIndexChanged.connect(self._on_utterance_chosen)
        self.channel_box = QComboBox(self)
        self.channel_box.setToolTip("A marker coordinate (head frame, mm from neutral) or a PC")
        self.add_button = QPushButton("Add plot", self)
        self.add_button.clicked.connect(lambda: self.add_channel(self.channel_box.currentText()))
        self.reset_button = QPushButton("Figure 10 only", self)
        self.reset_button.clicked.connect(self.reset_channels)
        self.play_button = QPushButton("▶ Play from cursor", self)
        self.play_button.clicked.connect(self.play)
        self.play_button.setEnabled(self.sounddevice is not None)
        self.play_note = QLabel(self.audio_note, self)
        self.play_note.setStyleSheet("color: #b35900")
        self.export_buttons = {}
        bar = QHBoxLayout()
        for widget in (QLabel("Utterance:", self), self.utterance_box, QLabel("Channel:", self),
                       self.channel_box, self.add_button, self.reset_button, self.play_button,
                       self.play_note):
            bar.addWidget(widget)
        bar.addStretch(1)
        for suffix in ("png", "svg"):
            button = QPushButton(f"Export {suffix.upper()}…", self)
            button.clicked.connect(lambda _=False, s=suffix: self.export_dialog(s))
            bar.addWidget(button)
            self.export_buttons[suffix] = button
        self.plot = TrajectoryPlot(self)
        self.plot.cursorMoved.connect(self.show_time)
        self.frame_label = QLabel(self)
        self.frame_label.setWordWrap(True)
        self.entries = QTableWidget(0, len(ENTRY_COLUMNS), self)
        self.entries.setHorizontalHeaderLabels(ENTRY_COLUMNS)
        self.entries.verticalHeader().setVisible(False)
        self.entries.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.entries.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        side = QWidget(self)
        side_layout = QVBoxLayout(side)
        side_layout.setContentsMargins(0, 0, 0, 0)
        side_layout.addWidget(QLabel("<b>Codebook entries of the frame under the cursor</b>", side))
        side_layout.addWidget(self.frame_label)
        side_layout.addWidget(self.entries, 1)
        body = QSplitter(Qt.Orientation.Horizontal, self)
        body.addWidget(self.plot)
        body.addWidget(side)
        body.setStretchFactor(0, 4)
        body.setStretchFactor(1, 1)
        self.status = QLabel(self)
        layout = QVBoxLayout(self)
        layout.addLayout(bar)
        layout.addWidget(body, 1)
        layout.addWidget(self.status)

    # --- utterances -----------------------------------------------------------------------
    @property
    def corpus(self) -> Path | None:
        return None if self.model.path is None else StudyLayout(self.model.path).corpus_dir

    def refresh(self) -> None:
        """Re-list the corpus's utterances (the study opened, changed or closed)."""
        current = self.utterance_box.currentData()
        self.utterance_box.blockSignals(True)
        self.utterance_box.clear()
        items = []
        if self.model.path is not None and StudyLayout(self.model.path).corpus_file.is_file():
            try:
                items = figures.list_utterances(self.corpus)
            except FacelabError as error:
                self.status.setText(str(error))
        for speaker, uid, has_c3d in items:
            self.utterance_box.addItem(f"{speaker}/{uid}" + ("" if has_c3d else "  (no .c3d)"),
                                       f"{speaker}/{uid}")
        self.utterance_box.blockSignals(False)
        if model_path(self.model.path) is None:
            self.status.setText("No trained model: train the codebook (results/model/codebook) first."
                                if self.model.path is not None else "No study open.")
            self.data = None
            return
        if not items:
            self.status.setText("The study's corpus has no aligned utterances.")
            return
        index = max(self.utterance_box.findData(current), 0) if current else 0
        self.utterance_box.setCurrentIndex(index)
        self._on_utterance_chosen(index)

    def _on_utterance_chosen(self, index: int) -> None:
        choice = self.utterance_box.itemData(index)
        if choice:
            self.load(*choice.split("/", 1))

    def load(self, speaker: str, uid: str) -> None:
        """Measure and synthesize ``speaker/uid`` as a job, then show it."""
        path = model_path(self.model.path)
        if path is None or self.corpus is None:
            return
        key = (str(path), path.stat().st_mtime_ns)
        model = self.trained if key == self._trained_key else path
        self.status.setText(f"Synthesizing {speaker}/{uid}…")
        self.context.job(load_utterance, self.corpus, speaker, uid, model,
                         title=f"Synthesize {speaker}/{uid}",
                         on_success=lambda result: self._show(result, key))

    def _show(self, result, key) -> None:
        self.trained, data = result
        self._trained_key = key
        first = self.data is None
        self.data = data
        self.channel_box.clear()
        self.channel_box.addItems(figures.channel_names(data))
        if first or not self.channels or any(c not in figures.channel_names(data)
                                             for _, c in self.channels):
            self.channels = figures.figure10_channels(data)
        self._redraw()
        truth = "" if data.has_truth else " — no measured trajectories (.c3d) for this utterance"
        self.status.setText(f"{data.speaker}/{data.uid}: {data.times_s.shape[0]} frames at "
                            f"{self.trained.fps:g} fps{truth}")

    # --- channels -------------------------------------------------------------------------
    def add_channel(self, channel: str) -> None:
        """Add a plot of ``channel`` (see :func:`pipeline.evaluation.figures.channel_names`)."""
        if self.data is None or not channel or channel in [c for _, c in self.channels]:
            return
        figures.channel_series(self.data, channel)          # refuses an unknown channel
        unit = "" if channel.startswith("PC") else " (mm)"
        self.channels.append((channel + unit, channel))
        self._redraw()

    def reset_channels(self) -> None:
        if self.data is not None:
            self.channels = figures.figure10_channels(self.data)
            self._redraw()

    def _redraw(self) -> None:
        data = self.data
        series = [(f"{title} (mm)" if title.endswith(" y") else title, data.times_s,
                   *figures.channel_series(data, channel)) for title, channel in self.channels]
        self.plot.set_data(data.samples, data.rate_hz, data.phones, series)
        self.show_time(self.plot.cursor_time)

    # --- cursor ---------------------------------------------------------------------------
    def frame_at(self, time_s: float) -> int:
        """The video frame nearest ``time_s``."""
        n = self.data.times_s.shape[0]
        return int(np.clip(round(time_s * self.trained.fps), 0, n - 1))

    def show_time(self, time_s: float) -> None:
        """Put the cursor at ``time_s`` and list the entries that made its frame."""
        if self.data is None:
            return
        self.plot.set_cursor(time_s)
        frame = self.frame_at(time_s)
        rows = figures.contributing_entries(self.data, frame, self.trained.codebook,
                                            context=self.trained.settings.context)
        gamma = float(self.data.weights_debug.gamma[frame])
        phone = next((label for label, start, end in self.data.phones
                      if start <= self.data.times_s[frame] < end), "")
        self.frame_label.setText(f"Frame {frame} at {self.data.times_s[frame]:.3f} s, phone "
                                 f"'{phone}', γ = {gamma:.1f}; weights sum to "
                                 f"{sum(r['weight'] for r in rows):.3f}")
        self.entries.setRowCount(len(rows))
        for i, row in enumerate(rows):
            cells = (str(row["entry"]), row["context"], f"{row['utterance']} @ {row['start_s']:.2f} s",
                     f"{row['score']:.4f}", f"{row['weight']:.3f}")
            for j, text in enumerate(cells):
                item = QTableWidgetItem(text)
                if j in (0, 3, 4):
                    item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
                self.entries.setItem(i, j, item)
        self.cursor_rows = rows

    def play(self) -> None:
        """Play the utterance's audio from the cursor (silently refuses without an output)."""
        if self.data is None or self.sounddevice is None:
            return
        start = int(np.clip(self.plot.cursor_time * self.data.rate_hz, 0, self.data.samples.size))
        try:
            self.sounddevice.stop()
            self.sounddevice.play(self.data.samples[start:].astype(np.float32), self.data.rate_hz)
        except Exception as error:  # noqa: BLE001 - PortAudioError: say so, keep working
            self.sounddevice, self.audio_note = None, f"Playback off: {error}"
            self.play_button.setEnabled(False)
            self.play_note.setText(self.audio_note)
            log.warning("Audio playback failed: %s", error)

    # --- export ---------------------------------------------------------------------------
    def export(self, path: str | Path) -> Path:
        """Write the figure as PNG or SVG (by the suffix)."""
        return self.plot.export_image(path)

    def export_dialog(self, suffix: str) -> None:
        if self.data is None:
            return
        start = Path(self.model.last_folder("figures")) / f"figure10_{self.data.speaker}_{self.data.uid}.{suffix}"
        name, _ = QFileDialog.getSaveFileName(self, f"Export figure ({suffix.upper()})", str(start),
                                              f"{suffix.upper()} (*.{suffix})")
        if name:
            path = self.export(Path(name).with_suffix(f".{suffix}"))
            self.model.remember_folder("figures", path.parent)
            self.status.setText(f"Exported {path}")
