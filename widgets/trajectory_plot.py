"""The paper's Figure 10: a waveform with phone labels over linked trajectory plots, and a cursor.

Consumes the audio (samples, rate), the phone intervals ``(label, start_s, end_s)`` and any
number of channels, each ``(title, times_s (T,), original (T,), raw (T,), smoothed (T,))``
(NaN = missing, drawn as gaps); draws original as circles, synthesized raw as crosses and
smoothed as a dashed line, all plots sharing one time axis (zoom and pan linked). Produces
``cursorMoved(time_s)`` when the user clicks a plot or drags the cursor (rate-limited: one
signal per :data:`MIN_INTERVAL_MS`, the latest always delivered). ``set_cursor`` moves it
without emitting. :meth:`export_image` writes PNG or SVG.
Run ``python -m widgets.trajectory_plot`` for a demo with synthetic data.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyqtgraph as pg
import pyqtgraph.exporters
from PySide6.QtCore import QRectF, QSize, Qt, QTimer, Signal
from PySide6.QtGui import QPainter
from PySide6.QtSvg import QSvgGenerator
from PySide6.QtWidgets import QApplication, QVBoxLayout, QWidget

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import FacelabError

MIN_INTERVAL_MS = 30
KINDS = ("original", "raw", "smoothed")
STYLES = {
    "original": dict(pen=None, symbol="o", symbolSize=6, symbolPen=pg.mkPen("#1f77b4"),
                     symbolBrush=None, name="original"),
    "raw": dict(pen=None, symbol="x", symbolSize=7, symbolPen=pg.mkPen("#d62728"),
                symbolBrush=pg.mkBrush("#d62728"), name="synthesized (raw)"),
    "smoothed": dict(pen=pg.mkPen("#2ca02c", width=2, style=Qt.PenStyle.DashLine),
                     name="synthesized (smoothed)"),
}


def envelope(samples: np.ndarray, rate_hz: float, *, bins: int = 4000
             ) -> tuple[np.ndarray, np.ndarray]:
    """A min/max envelope of a waveform for drawing: (times_s (2B,), values (2B,))."""
    samples = np.asarray(samples, dtype=float)
    if samples.size <= 2 * bins:
        return np.arange(samples.size) / rate_hz, samples
    edges = np.linspace(0, samples.size, bins + 1).astype(int)
    lo = np.minimum.reduceat(samples, edges[:-1])
    hi = np.maximum.reduceat(samples, edges[:-1])
    centre = (edges[:-1] + edges[1:]) / 2 / rate_hz
    return np.repeat(centre, 2), np.column_stack([lo, hi]).ravel()


class TrajectoryPlot(QWidget):
    """Waveform + phone labels on top, one plot per channel below, one linked time cursor."""

    cursorMoved = Signal(float)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.view = pg.GraphicsLayoutWidget(self)
        self.view.setBackground("w")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.view)
        self.wave_plot: pg.PlotItem | None = None
        self.wave_curve: pg.PlotDataItem | None = None
        self.plots: list[pg.PlotItem] = []
        #: (plot index, kind) -> PlotDataItem, kind in :data:`KINDS`
        self.curves: dict[tuple[int, str], pg.PlotDataItem] = {}
        self.cursors: list[pg.InfiniteLine] = []
        self.phone_items: list[pg.TextItem] = []
        self._time = 0.0
        self._pending: float | None = None
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(MIN_INTERVAL_MS)
        self._timer.timeout.connect(self._flush)
        self.view.scene().sigMouseClicked.connect(self._on_click)

    # --- data ----------------------------------------------------------------------------
    def set_data(self, samples: np.ndarray, rate_hz: float, phones, channels) -> None:
        """Show an utterance.

        Parameters
        ----------
        samples : (n,) audio; rate_hz : its rate, Hz.
        phones : sequence of (label, start_s, end_s).
        channels : sequence of (title, times_s (T,), original (T,), raw (T,), smoothed (T,)).
        """
        self.view.clear()
        self.plots, self.curves, self.cursors, self.phone_items = [], {}, [], []
        self.wave_plot = self.view.addPlot(row=0, col=0)
        self.wave_plot.setLabel("left", "audio")
        self.wave_plot.hideAxis("bottom")
        t, v = envelope(samples, rate_hz)
        self.wave_curve = self.wave_plot.plot(t, v, pen=pg.mkPen("#444444"))
        self.wave_plot.setMouseEnabled(y=False)
        top = float(np.max(np.abs(v))) if v.size else 1.0
        for label, start, end in phones:
            line = pg.InfiniteLine(pos=start, angle=90, pen=pg.mkPen("#bbbbbb", width=1))
            self.wave_plot.addItem(line)
            text = pg.TextItem(label, color="#000000", anchor=(0.5, 0))
            text.setPos((start + end) / 2, top * 1.05)
            self.wave_plot.addItem(text)
            self.phone_items.append(text)
        self.wave_plot.setYRange(-top * 1.05, top * 1.35, padding=0)
        self._add_cursor(self.wave_plot)
        for row, (title, times, original, raw, smoothed) in enumerate(channels, start=1):
            plot = self.view.addPlot(row=row, col=0)
            plot.setLabel("left", title)
            plot.setXLink(self.wave_plot)
            plot.showGrid(x=True, y=True, alpha=0.2)
            if row == 1:
                plot.addLegend(offset=(-10, 5), labelTextColor="k", brush=pg.mkBrush(255, 255, 255, 200))
            for kind, values in zip(KINDS, (original, raw, smoothed)):
                self.curves[(row - 1, kind)] = plot.plot(
                    np.asarray(times, float), np.asarray(values, float), connect="finite",
                    **STYLES[kind])
            self._add_cursor(plot)
            self.plots.append(plot)
        self.view.ci.layout.setRowStretchFactor(0, 2)
        for row in range(1, len(self.plots) + 1):
            self.view.ci.layout.setRowStretchFactor(row, 3)
        if self.plots:
            self.plots[-1].setLabel("bottom", "time", units="s")
        duration = max([samples.shape[0] / rate_hz] + [float(c[1][-1]) for c in channels if len(c[1])])
        self.wave_plot.setXRange(0, duration, padding=0.01)
        self.set_cursor(min(self._time, duration))

    def _add_cursor(self, plot: pg.PlotItem) -> None:
        line = pg.InfiniteLine(pos=self._time, angle=90, movable=True,
                               pen=pg.mkPen("#ff7f0e", width=2))
        line.sigDragged.connect(lambda item: self._request(float(item.value())))
        plot.addItem(line)
        self.cursors.append(line)

    # --- cursor --------------------------------------------------------------------------
    @property
    def cursor_time(self) -> float:
        return self._time

    def set_cursor(self, time_s: float) -> None:
        """Move the cursor to ``time_s`` in every plot without emitting ``cursorMoved``."""
        self._time = float(time_s)
        for line in self.cursors:
            line.blockSignals(True)
            line.setValue(self._time)
            line.blockSignals(False)

    def _on_click(self, event) -> None:
        if event.button() != Qt.MouseButton.LeftButton:
            return
        for plot in [self.wave_plot, *self.plots]:
            if plot is not None and plot.sceneBoundingRect().contains(event.scenePos()):
                self._request(float(plot.vb.mapSceneToView(event.scenePos()).x()))
                return

    def _request(self, time_s: float) -> None:
        self.set_cursor(max(time_s, 0.0))
        self._pending = self._time
        if not self._timer.isActive():
            self._flush()
            self._timer.start()

    def _flush(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self.cursorMoved.emit(pending)

    # --- export --------------------------------------------------------------------------
    def export_image(self, path: str | Path, *, width: int = 1600) -> Path:
        """Write the whole figure as PNG (``width`` pixels) or SVG, by the suffix; atomically."""
        return export_scene(self.view.scene(), path, width=width)


def export_scene(scene, path: str | Path, *, width: int = 1600) -> Path:
    """Export a whole pyqtgraph scene to ``.png`` (``width`` pixels wide, through pyqtgraph's
    ImageExporter) or ``.svg`` (vector, through Qt's QSvgGenerator: pyqtgraph 0.14's SVG
    exporter fails on the closed paths Qt 6.12 writes), through a temporary file."""


    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".png", ".svg"):
        raise FacelabError(f"has suffix {path.suffix!r}; expected .png or .svg", path=path)
    with atomic_path(path) as tmp:
        if suffix == ".png":
            exporter = pg.exporters.ImageExporter(scene)
            exporter.parameters()["width"] = int(width)
            exporter.export(str(tmp))
        else:
            rect = scene.sceneRect()
            generator = QSvgGenerator()
            generator.setFileName(str(tmp))
            generator.setSize(QSize(int(rect.width()), int(rect.height())))
            generator.setViewBox(QRectF(0, 0, rect.width(), rect.height()))
            generator.setTitle(path.stem)
            painter = QPainter(generator)
            try:
                scene.render(painter, QRectF(0, 0, rect.width(), rect.height()), rect)
            finally:
                painter.end()
    return path


def _demo() -> None:  # pragma: no cover - manual demo


    app = QApplication.instance() or QApplication(sys.argv)
    rng = np.random.default_rng(0)
    rate, fps, duration = 16000, 30.0, 2.0
    samples = 0.3 * np.sin(2 * np.pi * 180 * np.arange(int(rate * duration)) / rate) \
        * np.sin(np.pi * np.arange(int(rate * duration)) / (rate * duration))
    labels = ["sil", "m", "e", "r", "h", "a", "b", "a", "sil"]
    edges = np.linspace(0, duration, len(labels) + 1)
    phones = [(lab, edges[i], edges[i + 1]) for i, lab in enumerate(labels)]
    t = np.arange(int(duration * fps)) / fps
    truth = 2 * np.sin(2 * np.pi * 1.5 * t)
    channels = [(name, t, truth * s + 0.2 * rng.normal(size=t.size),
                 truth * s + 0.4 * rng.normal(size=t.size), truth * s)
                for name, s in (("upper lip y (mm)", 0.5), ("lower lip y (mm)", -1.0))]
    plot = TrajectoryPlot()
    plot.set_data(samples, rate, phones, channels)
    plot.cursorMoved.connect(lambda s: print(f"cursor at {s:.3f} s"))
    plot.resize(1200, 700)
    plot.show()
    sys.exit(app.exec())


if __name__ == "__main__":  # pragma: no cover
    _demo()
