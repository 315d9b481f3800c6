"""The PCA explained-variance plot: one bar per PC and the cumulative fraction as a line.

Consumes ``explained_ratio`` (K,), each PC's fraction of the total variance (0–1); produces a
view only. Run ``python -m widgets.variance_plot [--grab out.png]`` for a demo.
"""
from __future__ import annotations

import sys

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import QApplication, QVBoxLayout, QWidget


class VariancePlot(QWidget):
    """Bars: % of variance per PC; line: cumulative %."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.plot = pg.PlotWidget(self, background="w")
        self.plot.setLabel("bottom", "principal component")
        self.plot.setLabel("left", "variance explained (%)")
        self.plot.showGrid(y=True, alpha=0.3)
        self.plot.setMouseEnabled(False, False)
        self.plot.addLegend(offset=(-10, 60))
        self.bars = pg.BarGraphItem(x=[], height=[], width=0.7, brush="#4c78a8", name="per PC")
        self.plot.addItem(self.bars)
        self.cumulative = self.plot.plot([], [], pen=pg.mkPen("#e45756", width=2), symbol="o",
                                         symbolSize=5, symbolBrush="#e45756", name="cumulative")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.plot)
        self.ratio = np.zeros(0)

    def set_explained(self, explained_ratio: np.ndarray) -> None:
        """Show the fractions (K,) of PCs 1 … K."""
        self.ratio = np.asarray(explained_ratio, dtype=float).ravel()
        k = np.arange(1, self.ratio.size + 1)
        self.bars.setOpts(x=k, height=100 * self.ratio)
        self.cumulative.setData(k, 100 * np.cumsum(self.ratio))
        self.plot.setXRange(0.3, max(self.ratio.size, 1) + 0.7, padding=0)
        self.plot.setYRange(0, 100, padding=0.02)

    def cumulative_percent(self) -> np.ndarray:
        return 100 * np.cumsum(self.ratio)


def _demo() -> None:  # python -m widgets.variance_plot [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    ratio = 0.6 ** np.arange(20)
    plot = VariancePlot()
    plot.set_explained(ratio / ratio.sum() * 0.97)
    plot.resize(600, 350)
    plot.show()
    if "--grab" in sys.argv:
        app.processEvents()
        plot.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
