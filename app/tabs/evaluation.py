"""The Evaluation tab: Table 1, Table 2 and Figure 9 of the paper, run as jobs and exported.

Consumes the open study's ``corpus/``, its model ``results/model/codebook`` (trained on the
train split when absent) and the reports ``results/evaluation.json`` (FORMATS.md §9) and
``results/sweep.json`` (``facelab-sweep/1``), read when present. Produces new reports there
(:func:`pipeline.evaluation.report.evaluate_corpus`, :func:`pipeline.evaluation.sweep.sweep`, the same functions
``facelab evaluate`` and ``facelab sweep`` call), and on request the tables as CSV and the
Figure 9 plot as PNG / SVG.
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QFileDialog,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from app.commands.sweep import parse_levels as parse
from app.tabs.context import TabContext
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn
from pipeline.evaluation import figures
from pipeline.evaluation.report import evaluate_corpus
from pipeline.evaluation.sweep import read_sweep, sweep, write_sweep
from pipeline.formats.evaluation import read_evaluation, write_evaluation
from pipeline.study.layout import StudyLayout
from widgets.trajectory_plot import export_scene

log = logging.getLogger(__name__)

CONTEXT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd")


def _model_or_none(layout: StudyLayout) -> Path | None:
    path = layout.codebook_model.with_suffix(".json")
    return path if path.is_file() else None


def evaluate_study(study: str | Path, *, progress: ProgressFn | None = None,
                   cancel: CancelFn | None = None) -> dict:
    """Job: evaluate the study's model (with its own settings; trained with the paper's when
    the study has none) on its corpus; write ``results/evaluation.json``."""
    layout = StudyLayout(Path(study))
    report = evaluate_corpus(layout.corpus_dir, model=_model_or_none(layout), progress=progress,
                             cancel=cancel)
    write_evaluation(report, layout.evaluation_report)
    return report


def sweep_study(study: str | Path, *, contexts: tuple[int, ...] = (0, 1, 2, 3, 4),
                tops: tuple[int, ...] = tuple(range(1, 13)), progress: ProgressFn | None = None,
                cancel: CancelFn | None = None) -> dict:
    """Job: the Figure 9 sweep of the study's corpus; write ``results/sweep.json``."""
    layout = StudyLayout(Path(study))
    report = sweep(layout.corpus_dir, contexts=contexts, tops=tops, model=_model_or_none(layout),
                   progress=progress, cancel=cancel)
    write_sweep(report, layout.sweep_report)
    return report


def parse_levels(text: str, name: str) -> tuple[int, ...]:
    """``"0..4"`` / ``"1,2,6"`` → integers (as ``facelab sweep``); FacelabError naming ``name``."""
    try:
        return parse(text)
    except argparse.ArgumentTypeError as error:
        raise FacelabError(str(error), field=name) from None


def _fill(table: QTableWidget, header: list[str], rows: list[list]) -> None:
    table.clear()
    table.setColumnCount(len(header))
    table.setRowCount(len(rows))
    table.setHorizontalHeaderLabels(header)
    for i, row in enumerate(rows):
        for j, value in enumerate(row):
            text = "n/a" if value is None else f"{value:.4f}" if isinstance(value, float) else str(value)
            item = QTableWidgetItem(text)
            if isinstance(value, float) or value is None:
                item.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            table.setItem(i, j, item)
    table.resizeColumnsToContents()


class EvaluationTab(QWidget):
    """Run evaluation and sweep; show Tables 1 and 2 and Figure 9; export CSV, PNG, SVG."""

    title = "Evaluation"

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context = context
        self.model = context.model
        self.report: dict | None = None
        self.sweep_report: dict | None = None
        #: (context, split) -> PlotDataItem of the Figure 9 plot
        self.sweep_curves: dict[tuple[int, str], pg.PlotDataItem] = {}
        self._build()
        self.model.studyOpened.connect(lambda _p: self.reload())
        self.model.studyChanged.connect(self.reload)
        self.model.studyClosed.connect(self.reload)
        self.reload()

    # --- layout ---------------------------------------------------------------------------
    def _build(self) -> None:
        self.evaluate_button = QPushButton("Run evaluation", self)
        self.evaluate_button.clicked.connect(self.run_evaluation)
        self.contexts_edit = QLineEdit("0..4", self)
        self.contexts_edit.setToolTip("Context levels C, e.g. 0..4 or 0,3")
        self.tops_edit = QLineEdit("1..12", self)
        self.tops_edit.setToolTip("Numbers N of top context-phones, e.g. 1..12")
        self.sweep_button = QPushButton("Run Figure 9 sweep", self)
        self.sweep_button.clicked.connect(self.run_sweep)
        self.csv_button = QPushButton("Export tables (CSV)…", self)
        self.csv_button.clicked.connect(self.export_tables_dialog)
        self.png_button = QPushButton("Export Figure 9 (PNG)…", self)
        self.png_button.clicked.connect(lambda: self.export_plot_dialog("png"))
        self.svg_button = QPushButton("Export Figure 9 (SVG)…", self)
        self.svg_button.clicked.connect(lambda: self.export_plot_dialog("svg"))
        bar = QHBoxLayout()
        for widget in (self.evaluate_button, QLabel("C:", self), self.contexts_edit,
                       QLabel("N:", self), self.tops_edit, self.sweep_button):
            bar.addWidget(widget)
        bar.addStretch(1)
        for widget in (self.csv_button, self.png_button, self.svg_button):
            bar.addWidget(widget)
        self.summary = QLabel(self)
        self.summary.setWordWrap(True)
        self.table1 = self._table()
        self.table2 = self._table()
        tables = QWidget(self)
        tables_layout = QVBoxLayout(tables)
        tables_layout.setContentsMargins(0, 0, 0, 0)
        for title, widget in (("Table 1: synthesis performance (PM, eq. 10)", self.table1),
                              ("Table 2: average correlation of face point trajectories", self.table2)):
            box = QGroupBox(title, tables)
            QVBoxLayout(box).addWidget(widget)
            tables_layout.addWidget(box)
        tables_layout.addWidget(self.summary)
        self.figure = pg.GraphicsLayoutWidget(self)
        self.figure.setBackground("w")
        self.sweep_plots = {}
        for col, split in enumerate(("train", "test")):
            plot = self.figure.addPlot(row=0, col=col, title=f"Figure 9: {split} data")
            plot.setLabel("bottom", "N (top context-phones)")
            plot.setLabel("left", "PM (solid smoothed, dashed raw)")
            plot.showGrid(x=True, y=True, alpha=0.25)
            if split == "test":
                plot.addLegend(offset=(-10, -10), labelTextColor="k", brush=pg.mkBrush(255, 255, 255, 200))
            self.sweep_plots[split] = plot
        self.sweep_plots["test"].setYLink(self.sweep_plots["train"])
        body = QSplitter(Qt.Orientation.Horizontal, self)
        body.addWidget(tables)
        body.addWidget(self.figure)
        body.setSizes([560, 840])
        self.status = QLabel(self)
        layout = QVBoxLayout(self)
        layout.addLayout(bar)
        layout.addWidget(body, 1)
        layout.addWidget(self.status)

    def _table(self) -> QTableWidget:
        table = QTableWidget(0, 0, self)
        table.verticalHeader().setVisible(False)
        table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        return table

    # --- data -----------------------------------------------------------------------------
    def reload(self) -> None:
        """Read the study's ``results/evaluation.json`` and ``results/sweep.json`` if present."""

        self.report = self.sweep_report = None
        study = self.model.path
        problems = []
        if study is not None:
            layout = StudyLayout(study)
            if layout.evaluation_report.is_file():
                try:
                    self.report = read_evaluation(layout.evaluation_report)
                except FacelabError as error:
                    problems.append(str(error))
            if layout.sweep_report.is_file():
                try:
                    self.sweep_report = read_sweep(layout.sweep_report)
                except FacelabError as error:
                    problems.append(str(error))
        for button in (self.evaluate_button, self.sweep_button):
            button.setEnabled(study is not None)
        self.show_report(self.report)
        self.show_sweep(self.sweep_report)
        self.status.setText("; ".join(problems) if problems else "" if study is not None
                            else "No study open.")

    def show_report(self, report: dict | None) -> None:
        """Fill Tables 1 and 2 from a §9 report (empty tables for None)."""
        self.report = report
        if report is None:
            for table in (self.table1, self.table2):
                table.setRowCount(0)
            self.summary.setText("No evaluation yet: press Run evaluation.")
            return
        _fill(self.table1, *figures.table1_rows(report))
        _fill(self.table2, *figures.table2_rows(report))
        self.summary.setText(
            f"Context level {report['context_level']}, top {report['top_n']}, {report['n_pcs']} PCs; "
            f"{report['utterances']['train']} train / {report['utterances']['test']} test utterances; "
            f"RMSE (test, smoothed, 3-D) {report['rmse_mm']['test_smoothed']:.3f} mm.")

    def show_sweep(self, report: dict | None) -> None:
        """Draw Figure 9: one curve per context level and split (solid smoothed, dashed raw)."""
        self.sweep_report = report
        self.sweep_curves = {}
        for plot in self.sweep_plots.values():
            plot.clear()
        if report is None:
            return
        for c, split, tops, pm in figures.figure9_series(report):
            part, kind = split.split("_")
            colour = CONTEXT_COLOURS[c % len(CONTEXT_COLOURS)]
            style = Qt.PenStyle.SolidLine if kind == "smoothed" else Qt.PenStyle.DashLine
            self.sweep_curves[(c, split)] = self.sweep_plots[part].plot(
                tops, pm, pen=pg.mkPen(colour, width=2, style=style), symbol="o", symbolSize=5,
                symbolBrush=colour, symbolPen=None, connect="finite",
                name=f"context C={c}" if kind == "smoothed" else None)

    # --- jobs -----------------------------------------------------------------------------
    def run_evaluation(self) -> None:
        if self.model.path is None:
            return
        self.status.setText("Evaluating…")
        self.context.job(evaluate_study, self.model.path, title="Evaluate the codebook",
                         on_success=self._evaluated)

    def _evaluated(self, report: dict) -> None:
        self.show_report(report)
        self.status.setText(f"Evaluation written to {StudyLayout(self.model.path).evaluation_report}")

    def run_sweep(self) -> None:
        if self.model.path is None:
            return
        try:
            contexts = parse_levels(self.contexts_edit.text(), "contexts")
            tops = parse_levels(self.tops_edit.text(), "tops")
        except FacelabError as error:
            self.status.setText(str(error))
            return
        self.status.setText("Sweeping…")
        self.context.job(sweep_study, self.model.path, contexts=contexts, tops=tops,
                         title="Figure 9 sweep", on_success=self._swept)

    def _swept(self, report: dict) -> None:
        self.show_sweep(report)
        self.status.setText(f"Sweep written to {StudyLayout(self.model.path).sweep_report}")

    # --- export ---------------------------------------------------------------------------
    def export_tables(self, folder: str | Path) -> list[Path]:
        """Write ``table1.csv``, ``table2.csv`` (and ``figure9.csv`` with a sweep) into ``folder``."""
        folder = Path(folder)
        written = []
        if self.report is not None:
            written.append(figures.write_csv(*figures.table1_rows(self.report), folder / "table1.csv"))
            written.append(figures.write_csv(*figures.table2_rows(self.report), folder / "table2.csv"))
        if self.sweep_report is not None:
            written.append(figures.write_csv(*figures.figure9_rows(self.sweep_report),
                                             folder / "figure9.csv"))
        return written

    def export_plot(self, path: str | Path) -> Path:
        """Write Figure 9 as PNG or SVG (by the suffix)."""
        return export_scene(self.figure.scene(), path)

    def export_tables_dialog(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Export tables (CSV) into",
                                                  self.model.last_folder("tables"))
        if folder:
            written = self.export_tables(folder)
            self.model.remember_folder("tables", folder)
            self.status.setText(f"Wrote {', '.join(p.name for p in written) or 'nothing'} in {folder}")

    def export_plot_dialog(self, suffix: str) -> None:
        start = Path(self.model.last_folder("figures")) / f"figure9.{suffix}"
        name, _ = QFileDialog.getSaveFileName(self, f"Export Figure 9 ({suffix.upper()})",
                                              str(start), f"{suffix.upper()} (*.{suffix})")
        if name:
            path = self.export_plot(Path(name).with_suffix(f".{suffix}"))
            self.model.remember_folder("figures", path.parent)
            self.status.setText(f"Exported {path}")
