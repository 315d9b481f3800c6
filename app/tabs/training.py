"""The Training tab: train the speech-to-face model on a corpus and browse its codebook.

Consumes a corpus folder (FORMATS.md §6; by default the open study's ``corpus/``) and the
training parameters (speakers, context level, top N, PCs); produces, as a job with progress
per stage (alignment when the corpus lacks TextGrids, PCA, codebook, similarity matrix) and
cancel, the model file ``STUDY/results/model/codebook.json`` + ``.npz``, then
``modelTrained(path)`` and ``StudyModel.notify_changed()`` so other tabs reload. It shows the
PCA explained-variance plot, the number of context-phones and entries, and a codebook browser
(filter by centre phone and neighbours; an entry's speakers, acoustic vectors and PCs).
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QListWidget,
    QListWidgetItem,
    QPlainTextEdit,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.jobs import JobRunner
from app.tabs.context import TabContext
from pipeline.codebook.context_codebook import MAX_CONTEXT, PHONES
from pipeline.codebook.model import TrainedModel, load_model, save_model, train_model
from pipeline.codebook.params import CodebookParams
from pipeline.core.errors import CancelFn, CancelledError, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.formats.corpus import MANIFEST, read_corpus
from pipeline.speech.alignment import align_corpus
from pipeline.study.layout import StudyLayout
from widgets.variance_plot import VariancePlot

log = logging.getLogger(__name__)

STAGES = ("alignment", "PCA", "codebook", "similarity matrix")
PAPER_CONTEXT_PHONES = 4057
MAX_ROWS = 300
ANY = "(any)"
#: LSFs are in radians at 16 kHz: Hz = rad · 8000 / π
LSF_HZ = 8000.0 / np.pi


@dataclass(frozen=True)
class TrainingResult:
    model: TrainedModel
    path: Path          # the model's .json
    aligned: bool       # whether the corpus was aligned first


def model_path(study: Path | None, corpus: Path) -> Path:
    """Where a trained model goes: ``STUDY/results/model/codebook`` (next to the corpus without
    a study)."""
    return StudyLayout(Path(study) if study is not None else Path(corpus).parent).codebook_model


def needs_alignment(corpus_dir: Path) -> bool:
    """Whether an utterance of the corpus's audio-visual speaker lacks its TextGrid."""
    corpus = read_corpus(corpus_dir)
    return any(not corpus.utterance_paths(corpus.av_speaker, u).has_textgrid
               for u in corpus.speakers.get(corpus.av_speaker, ()))


def train_and_save(corpus_dir: str | Path, out: str | Path, *, params: CodebookParams | None = None,
                   progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> TrainingResult:
    """Align the corpus if it lacks TextGrids, train the model with ``params`` (None: the
    paper's) and save it to ``out``.

    Progress messages start with the stage (one of :data:`STAGES`) and `` · ``. Nothing is
    written when cancelled before the end.
    """
    report = progress or no_progress
    corpus_dir, out = Path(corpus_dir), Path(out)
    aligned = needs_alignment(corpus_dir)
    share = 0.4 if aligned else 0.0
    if aligned:
        out.parent.mkdir(parents=True, exist_ok=True)
        align_corpus(corpus_dir, corpus_dir, train=True, save_model=out.with_name("aligner"),
                     cancel=cancel, progress=lambda f, m: report(share * f, f"alignment · {m}"))

    def stage(f: float, m: str) -> None:
        name = "PCA" if f < 0.4 else "codebook" if f < 1.0 else "similarity matrix"
        report(share + (0.98 - share) * f, f"{name} · {m}")

    model = train_model(corpus_dir, params=params, progress=stage, cancel=cancel)
    check_cancel(cancel)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = save_model(model, out)
    report(1.0, "similarity matrix · model saved")
    return TrainingResult(model=model, path=path, aligned=aligned)


def context_strings(contexts: np.ndarray, level: int) -> list[str]:
    """``l_C … l_1 [c] r_1 … r_C`` of each entry (L,) at context level ``level``."""
    c = MAX_CONTEXT
    window = contexts[:, c - level:c + level + 1]
    labels = np.array(PHONES, dtype=object)[window]
    return [" ".join([*row[:level], f"[{row[level]}]", *row[level + 1:]]) for row in labels]


class TrainingTab(QWidget):
    """Training parameters and job on the left; results and the codebook browser on the right."""

    title = "Training"
    modelTrained = Signal(str)
    trainingProgressed = Signal(float, str)

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context = context
        self.model = context.model
        self.trained: TrainedModel | None = None        # the model shown
        self.runner: JobRunner | None = None
        self._cancel_event = threading.Event()
        self._outcome = ""
        self._last_emit = 0.0
        self._stage = ""
        self._contexts: list[str] = []
        self._own_change = False
        self._build()
        self.trainingProgressed.connect(self._on_progress)
        self.model.studyOpened.connect(lambda _p: self._on_study())
        self.model.studyChanged.connect(self._on_study_changed)
        self.model.studyClosed.connect(self._on_study)
        self._on_study()

    # --- layout -----------------------------------------------------------------------------
    def _build(self) -> None:
        self.corpus_edit = QLineEdit(self)
        self.corpus_edit.setPlaceholderText("corpus folder (corpus.toml)")
        self.corpus_edit.editingFinished.connect(lambda: self.set_corpus(self.corpus_edit.text()))
        browse = QPushButton("Browse…", self)
        browse.clicked.connect(self._browse)
        row = QHBoxLayout()
        row.addWidget(self.corpus_edit, 1)
        row.addWidget(browse)
        self.speakers = QListWidget(self)
        self.speakers.setMaximumHeight(130)
        defaults = CodebookParams()
        self.context_spin = _spin(0, MAX_CONTEXT, defaults.context,
                                  "context level C: phones of context each side")
        self.top_n_spin = _spin(1, 50, defaults.top_n, "N: codebook entries blended per frame")
        self.pcs_spin = _spin(1, 87, defaults.n_pcs, "principal components kept")
        form = QFormLayout()
        form.addRow("Corpus", row)
        form.addRow("Speakers", self.speakers)
        form.addRow("Context level", self.context_spin)
        form.addRow("Top N", self.top_n_spin)
        form.addRow("PCs", self.pcs_spin)
        self.train_button = QPushButton("Train", self)
        self.train_button.clicked.connect(self.train)
        self.cancel_button = QPushButton("Cancel", self)
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        buttons = QHBoxLayout()
        buttons.addWidget(self.train_button)
        buttons.addWidget(self.cancel_button)
        self.bar = QProgressBar(self)
        self.bar.setRange(0, 1000)
        self.stage_labels = {s: QLabel(f"○ {s}", self) for s in STAGES}
        stages = QHBoxLayout()
        for label in self.stage_labels.values():
            stages.addWidget(label)
        self.log_view = QPlainTextEdit(self)
        self.log_view.setReadOnly(True)
        self.log_view.setMaximumBlockCount(2000)
        left = QWidget(self)
        lay = QVBoxLayout(left)
        lay.addLayout(form)
        lay.addLayout(buttons)
        lay.addWidget(self.bar)
        lay.addLayout(stages)
        lay.addWidget(QLabel("Log", self))
        lay.addWidget(self.log_view, 1)

        self.counts = QLabel("No model trained yet.", self)
        self.counts.setWordWrap(True)
        self.variance = VariancePlot(self)
        self.variance.setMinimumHeight(200)
        right = QSplitter(Qt.Orientation.Vertical, self)
        top = QWidget(self)
        top_lay = QVBoxLayout(top)
        top_lay.setContentsMargins(0, 0, 0, 0)
        top_lay.addWidget(self.counts)
        top_lay.addWidget(self.variance, 1)
        right.addWidget(top)
        right.addWidget(self._build_browser())
        right.setStretchFactor(0, 2)
        right.setStretchFactor(1, 3)
        split = QSplitter(Qt.Orientation.Horizontal, self)
        split.addWidget(left)
        split.addWidget(right)
        split.setStretchFactor(0, 2)
        split.setStretchFactor(1, 5)
        QVBoxLayout(self).addWidget(split)

    def _build_browser(self) -> QWidget:
        box = QGroupBox("Codebook browser", self)
        self.centre_combo, self.left_combo, self.right_combo = (_phone_combo(self) for _ in range(3))
        self.filter_edit = QLineEdit(self)
        self.filter_edit.setPlaceholderText("context contains… (e.g. 'a [b]')")
        filters = QHBoxLayout()
        for text, widget in (("centre", self.centre_combo), ("left", self.left_combo),
                             ("right", self.right_combo)):
            filters.addWidget(QLabel(text, self))
            filters.addWidget(widget)
            widget.currentIndexChanged.connect(self.apply_filter)
        filters.addWidget(self.filter_edit, 1)
        self.filter_edit.textChanged.connect(self.apply_filter)
        self.entries = QTableWidget(0, 5, self)
        self.entries.setHorizontalHeaderLabels(("entry", "context-phone", "utterance", "time (s)",
                                                "speakers"))
        self.entries.verticalHeader().setVisible(False)
        self.entries.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.entries.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.entries.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.entries.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.entries.horizontalHeader().setStretchLastSection(True)
        self.entries.itemSelectionChanged.connect(self._on_entry_selected)
        self.match_label = QLabel(self)
        self.entry_label = QLabel("Select an entry.", self)
        self.entry_label.setWordWrap(True)
        self.lsf_plot = pg.PlotWidget(self, background="w",
                                      title="acoustic vectors (LSF), one colour per speaker")
        self.lsf_plot.setLabel("bottom", "location in the phone")
        self.lsf_plot.setLabel("left", "LSF (Hz)")
        self.lsf_plot.addLegend(offset=(-5, 5), brush=(255, 255, 255, 220))
        self.pc_plot = pg.PlotWidget(self, background="w",
                                     title="PCs: entry (solid), mean of its context-phone (dashed)")
        self.pc_plot.setLabel("bottom", "location in the phone")
        self.pc_plot.setLabel("left", "PC value")
        self.pc_plot.addLegend(offset=(-5, 5), brush=(255, 255, 255, 220))
        plots = QVBoxLayout()
        plots.addWidget(self.lsf_plot)
        plots.addWidget(self.pc_plot)
        lay = QVBoxLayout(box)
        lay.addLayout(filters)
        body = QHBoxLayout()
        table_side = QVBoxLayout()
        table_side.addWidget(self.entries, 1)
        table_side.addWidget(self.match_label)
        body.addLayout(table_side, 2)
        detail = QVBoxLayout()
        detail.addWidget(self.entry_label)
        detail.addLayout(plots, 1)
        body.addLayout(detail, 3)
        lay.addLayout(body, 1)
        return box

    # --- corpus and study -------------------------------------------------------------------
    def _on_study(self) -> None:
        path = self.model.path
        if path is not None and StudyLayout(path).corpus_file.is_file():
            self.set_corpus(StudyLayout(path).corpus_dir)
        self.reload_model()

    def _on_study_changed(self) -> None:
        if not self._own_change and (self.runner is None or not self.runner.is_running()):
            self.reload_model()

    def _browse(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Corpus folder", self.corpus_edit.text())
        if folder:
            self.set_corpus(folder)

    def set_corpus(self, folder) -> None:
        """Choose the corpus and list its speakers (the audio-visual one always included)."""
        self.corpus_edit.setText(str(folder))
        self.speakers.clear()
        try:
            corpus = read_corpus(folder)
        except FacelabError as error:
            self.log(f"Cannot read the corpus: {error}")
            return
        for name in corpus.speakers:
            item = QListWidgetItem(name + ("  (audio-visual)" if name == corpus.av_speaker else ""))
            item.setData(Qt.ItemDataRole.UserRole, name)
            item.setCheckState(Qt.CheckState.Checked)
            if name == corpus.av_speaker:
                item.setFlags(item.flags() & ~Qt.ItemFlag.ItemIsUserCheckable)
            self.speakers.addItem(item)

    def selected_speakers(self) -> list[str]:
        return [self.speakers.item(i).data(Qt.ItemDataRole.UserRole)
                for i in range(self.speakers.count())
                if self.speakers.item(i).checkState() == Qt.CheckState.Checked]

    def reload_model(self) -> None:
        """Show the study's saved model, if any."""
        path = self.model.path
        target = StudyLayout(path).codebook_model.with_suffix(".json") if path is not None else None
        if target is None or not target.is_file():
            return
        try:
            self.show_model(load_model(target))
        except FacelabError as error:
            self.log(f"Cannot read the model: {error}")

    # --- training job -----------------------------------------------------------------------
    def train(self) -> JobRunner | None:
        """Start training with the chosen parameters (a job); the Cancel button stops it."""
        if self.runner is not None and self.runner.is_running():
            return self.runner
        corpus = Path(self.corpus_edit.text()).expanduser()
        if not (corpus / MANIFEST).is_file():
            self.log(f"Choose a corpus folder first ({corpus} has no corpus.toml).")
            return None
        out = model_path(self.model.path, corpus)
        try:
            params = CodebookParams(context=self.context_spin.value(), top_n=self.top_n_spin.value(),
                                    n_pcs=self.pcs_spin.value(), speakers=self.selected_speakers())
        except FacelabError as error:
            self.log(f"Cannot train: {error}")
            return None
        self._cancel_event = threading.Event()
        self._outcome, self._stage = "", ""
        for name, label in self.stage_labels.items():
            label.setText(f"○ {name}")
        self.bar.setValue(0)
        self.train_button.setEnabled(False)
        self.cancel_button.setEnabled(True)
        self.log(f"Training on {corpus} with context {params.context}, top {params.top_n}, "
                 f"{params.n_pcs} PCs, speakers {', '.join(self.selected_speakers())}")
        self.runner = None
        runner = self.context.job(self._job, corpus, out, title="Training", on_success=self._on_trained,
                                  params=params)
        self.runner = runner
        if runner.is_running():
            runner.finished.connect(self._on_finished)
        else:
            self._on_finished()
        return runner

    def _job(self, corpus: Path, out: Path, *, params: CodebookParams,
             progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> TrainingResult:
        """Runs on the worker thread: forward progress to the tab, and its cancel too."""
        def report(fraction: float, message: str = "") -> None:
            if progress is not None:
                progress(fraction, message)
            now = time.monotonic()
            stage = message.split(" · ", 1)[0]
            if now - self._last_emit >= 0.04 or fraction >= 1.0 or stage != self._stage:
                self._last_emit, self._stage = now, stage
                self.trainingProgressed.emit(fraction, message)

        def stop() -> bool:
            return self._cancel_event.is_set() or bool(cancel is not None and cancel())

        try:
            result = train_and_save(corpus, out, params=params, progress=report, cancel=stop)
        except CancelledError:
            self._outcome = "cancelled"
            raise
        except Exception as error:
            self._outcome = f"failed: {error}"
            raise
        self._outcome = "done"
        return result

    def cancel(self) -> None:
        """Stop the running training (its next cancel check ends it; nothing is written)."""
        self._cancel_event.set()
        if self.runner is not None:
            self.runner.cancel()
        self.cancel_button.setEnabled(False)

    def is_training(self) -> bool:
        return self.runner is not None and self.runner.is_running()

    def _on_progress(self, fraction: float, message: str) -> None:
        self.bar.setValue(round(fraction * 1000))
        stage = message.split(" · ", 1)[0]
        if stage in self.stage_labels:
            for name in STAGES[:STAGES.index(stage)]:
                if self.stage_labels[name].text().startswith("●"):
                    self.stage_labels[name].setText(f"✓ {name}")
            if not self.stage_labels[stage].text().startswith("●"):
                self.stage_labels[stage].setText(f"● {stage}")
                self.log(f"Stage: {stage}")

    def _on_trained(self, result: TrainingResult) -> None:
        self.show_model(result.model)
        self.log(f"Model saved to {result.path}")
        self.modelTrained.emit(str(result.path))
        self._own_change = True          # the model shown is the one just saved: no reload
        try:
            self.model.notify_changed()
        finally:
            self._own_change = False

    def _on_finished(self) -> None:
        outcome = self._outcome or "failed"
        self.log(f"Training {outcome}.")
        if outcome == "done":
            for name, label in self.stage_labels.items():
                if label.text().startswith("●"):
                    label.setText(f"✓ {name}")
                elif label.text().startswith("○"):
                    label.setText(f"– {name}")
                    label.setToolTip("not needed: the corpus has its TextGrids")
        self.train_button.setEnabled(True)
        self.cancel_button.setEnabled(False)

    def outcome(self) -> str:
        """How the last training ended: "done", "cancelled", "failed: …" or "" while running."""
        return self._outcome

    def log(self, line: str) -> None:
        log.info("%s", line)
        self.log_view.appendPlainText(f"{time.strftime('%H:%M:%S')}  {line}")

    # --- results and browser ----------------------------------------------------------------
    def show_model(self, trained: TrainedModel) -> None:
        """Show a :class:`pipeline.codebook.model.TrainedModel`: variance plot, counts, browser."""
        self.trained = trained
        cb = trained.codebook
        level = trained.settings.context
        self.variance.set_explained(trained.pca.explained_ratio)
        per = ", ".join(f"{s}: {n}" for s, n in cb.vectors_per_speaker().items())
        self.counts.setText(
            f"<b>{cb.n_context_phones(level)}</b> context-phones at context level {level} "
            f"(the paper had {PAPER_CONTEXT_PHONES}) · <b>{cb.n_entries}</b> entries · "
            f"{trained.pca.n_components} PCs explain "
            f"{100 * trained.pca.cumulative_explained(trained.pca.n_components):.1f} % · "
            f"acoustic vectors per speaker: {per}")
        self._contexts = context_strings(cb.contexts, level)
        self.apply_filter()

    def counts_text(self) -> str:
        return self.counts.text()

    def filtered_entries(self) -> np.ndarray:
        """Indices of the entries that pass the browser's filters."""
        if self.trained is None:
            return np.zeros(0, dtype=np.int64)
        contexts = self.trained.codebook.contexts
        keep = np.ones(contexts.shape[0], dtype=bool)
        for combo, column in ((self.centre_combo, MAX_CONTEXT), (self.left_combo, MAX_CONTEXT - 1),
                              (self.right_combo, MAX_CONTEXT + 1)):
            if combo.currentIndex() > 0:
                keep &= contexts[:, column] == combo.currentIndex() - 1
        text = self.filter_edit.text().strip()
        if text:
            keep &= np.array([text in s for s in self._contexts], dtype=bool)
        return np.flatnonzero(keep)

    def apply_filter(self) -> None:
        if self.trained is None:
            return
        cb = self.trained.codebook
        picked = self.filtered_entries()
        shown = picked[:MAX_ROWS]
        self.entries.setUpdatesEnabled(False)
        self.entries.setRowCount(len(shown))
        for row, j in enumerate(shown):
            n_spk = np.unique(cb.audio_speaker[cb.entry_start[j]:cb.entry_start[j + 1]]).size
            start, end = cb.entry_times_s[j]
            for col, text in enumerate((str(j), self._contexts[j], str(cb.entry_utterance[j]),
                                        f"{start:.2f}–{end:.2f}", str(n_spk))):
                item = QTableWidgetItem(text)
                item.setData(Qt.ItemDataRole.UserRole, int(j))
                self.entries.setItem(row, col, item)
        self.entries.setUpdatesEnabled(True)
        more = f" (first {MAX_ROWS} shown)" if len(picked) > MAX_ROWS else ""
        self.match_label.setText(f"{len(picked)} of {cb.n_entries} entries{more}")

    def _on_entry_selected(self) -> None:
        items = self.entries.selectedItems()
        if items:
            self.show_entry(int(items[0].data(Qt.ItemDataRole.UserRole)))

    def show_entry(self, j: int) -> None:
        """Show entry ``j``: its speakers, acoustic vectors and PCs beside its context-phone's mean."""
        cb = self.trained.codebook
        rows = slice(cb.entry_start[j], cb.entry_start[j + 1])
        spk, loc, lsf = cb.audio_speaker[rows], cb.audio_location[rows], cb.audio_lsf[rows]
        names = [cb.speakers[s] for s in np.unique(spk)]
        same = [k for k, s in enumerate(self._contexts) if s == self._contexts[j]]
        self.entry_label.setText(f"Entry {j}: {self._contexts[j]} · utterance "
                                 f"{cb.entry_utterance[j]} · speakers: {', '.join(names)} · "
                                 f"{len(same)} {'entry has' if len(same) == 1 else 'entries share'} "
                                 f"this context-phone")
        self.lsf_plot.clear()
        for k, s in enumerate(np.unique(spk)):
            pen = pg.mkPen(pg.intColor(k, hues=max(len(cb.speakers), 2)), width=1.5)
            mine = spk == s
            order = np.argsort(loc[mine])
            for c in range(lsf.shape[1]):
                self.lsf_plot.plot(loc[mine][order] + 1, LSF_HZ * lsf[mine][order, c], pen=pen,
                                   name=cb.speakers[s] if c == 0 else None)
        self.pc_plot.clear()
        x = np.arange(1, cb.n_locations + 1)
        mean = cb.visual_pcs[same].mean(axis=0)
        for k in range(min(3, cb.visual_pcs.shape[2])):
            color = pg.intColor(k, hues=3)
            self.pc_plot.plot(x, cb.visual_pcs[j, :, k], pen=pg.mkPen(color, width=2),
                              symbol="o", symbolSize=5, symbolBrush=color, name=f"PC{k + 1}")
            self.pc_plot.plot(x, mean[:, k], pen=pg.mkPen(color, width=1.5,
                                                          style=Qt.PenStyle.DashLine))


def _spin(lo: int, hi: int, value: int, tip: str) -> QSpinBox:
    spin = QSpinBox()
    spin.setRange(lo, hi)
    spin.setValue(value)
    spin.setToolTip(tip)
    return spin


def _phone_combo(parent: QWidget) -> QComboBox:
    combo = QComboBox(parent)
    combo.addItems([ANY, *PHONES])
    return combo
