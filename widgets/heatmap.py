"""A labelled heat map with values on hover and an optional dendrogram above it.

Consumes a matrix (R, C) of values, its row and column labels, optionally a display order (a
permutation applied to rows and columns of a square matrix) and a ``scipy.cluster.hierarchy``
linkage matrix whose dendrogram is drawn above the columns; produces ``cellHovered(row,
column, value)`` and ``cellClicked(row, column)`` (indices into the labels as given, not as
displayed). Row 0 is drawn at the top; every label is a tick on its axis.
Run ``python -m widgets.heatmap [--grab out.png]`` for a demo.
"""
from __future__ import annotations

import sys

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QApplication, QLabel, QVBoxLayout, QWidget
from scipy.cluster.hierarchy import dendrogram, leaves_list, linkage
from scipy.spatial.distance import pdist, squareform

COLORMAP = "viridis"


def dendrogram_segments(linkage: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The dendrogram of a linkage matrix as (x (4,), height (4,)) polylines, x in cell units
    (leaf k of the dendrogram's order centred on k + ½)."""

    tree = dendrogram(np.asarray(linkage), no_plot=True)
    return [((np.asarray(xs) - 5.0) / 10.0 + 0.5, np.asarray(ys))
            for xs, ys in zip(tree["icoord"], tree["dcoord"])]


class HeatMap(QWidget):
    """Heat map of a matrix with labelled axes, a colour bar, hover read-out and a dendrogram."""

    cellHovered = Signal(int, int, float)
    cellClicked = Signal(int, int)

    def __init__(self, parent: QWidget | None = None, *, value_name: str = "value") -> None:
        super().__init__(parent)
        self.value_name = value_name
        self.graphics = pg.GraphicsLayoutWidget(self)
        self.graphics.setBackground("w")
        self.tree_plot = self.graphics.addPlot(row=0, col=0)
        self.plot = self.graphics.addPlot(row=1, col=0)
        self.graphics.ci.layout.setRowStretchFactor(0, 1)
        self.graphics.ci.layout.setRowStretchFactor(1, 4)
        self.tree_plot.hideAxis("bottom")
        self.tree_plot.getAxis("left").setLabel("distance")
        self.tree_plot.setMouseEnabled(False, False)
        self.tree_plot.setXLink(self.plot)
        self.tree_plot.hide()
        self.image = pg.ImageItem(axisOrder="row-major")
        self.plot.addItem(self.image)
        self.plot.invertY(True)
        self.plot.setAspectLocked(True)
        self.plot.showAxis("top")
        self.plot.hideButtons()
        cmap = pg.colormap.get(COLORMAP)
        self.colorbar = pg.ColorBarItem(values=(0.0, 1.0), colorMap=cmap, interactive=False)
        self.colorbar.setImageItem(self.image, insert_in=self.plot)
        self.readout = QLabel("Hover over a cell to see its value.", self)
        self.readout.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.graphics, 1)
        layout.addWidget(self.readout)
        self._values = np.zeros((0, 0))
        self._rows: tuple[str, ...] = ()
        self._cols: tuple[str, ...] = ()
        self._row_order = np.zeros(0, dtype=np.int64)
        self._col_order = np.zeros(0, dtype=np.int64)
        self._tree_items: list = []
        self.plot.scene().sigMouseMoved.connect(self._on_moved)
        self.plot.scene().sigMouseClicked.connect(self._on_clicked)

    # --- data -------------------------------------------------------------------------------
    def set_data(self, values: np.ndarray, row_labels, column_labels=None, *, order=None,
                 linkage: np.ndarray | None = None, levels: tuple[float, float] | None = None) -> None:
        """Show ``values`` (R, C) with its labels.

        Parameters
        ----------
        order : (R,) permutation, optional
            Display order of the rows (and of the columns: the matrix must then be square).
        linkage : (R − 1, 4), optional
            Draw this dendrogram above the columns (its leaf order should be ``order``).
        levels
            Colour range; default (min, max) of the finite values.
        """
        values = np.asarray(values, dtype=float)
        rows = tuple(row_labels)
        cols = tuple(column_labels) if column_labels is not None else rows
        if values.ndim != 2 or values.shape != (len(rows), len(cols)):
            raise ValueError(f"values have shape {values.shape}; labels give ({len(rows)}, {len(cols)})")
        if order is None:
            self._row_order = np.arange(len(rows))
            self._col_order = np.arange(len(cols))
        else:
            order = np.asarray(order, dtype=np.int64)
            if len(rows) != len(cols) or sorted(order.tolist()) != list(range(len(rows))):
                raise ValueError("order must be a permutation of the rows of a square matrix")
            self._row_order = self._col_order = order
        self._rows, self._cols = rows, cols
        self._levels = levels
        self._set_ticks()
        self._draw_tree(linkage)
        self.set_values(values)
        self.plot.setRange(xRange=(0, len(cols)), yRange=(0, len(rows)), padding=0.02)

    def set_values(self, values: np.ndarray) -> None:
        """Replace the values (same shape and labels) and redraw; order and tree are kept."""
        values = np.asarray(values, dtype=float)
        if values.shape != (len(self._rows), len(self._cols)):
            raise ValueError(f"values have shape {values.shape}; expected "
                             f"({len(self._rows)}, {len(self._cols)})")
        self._values = values
        shown = self.displayed_values()
        finite = shown[np.isfinite(shown)]
        levels = self._levels or ((float(finite.min()), float(finite.max())) if finite.size else (0, 1))
        if levels[1] <= levels[0]:
            levels = (levels[0], levels[0] + 1.0)
        self.image.setImage(np.nan_to_num(shown, nan=levels[0]), levels=levels)
        self.colorbar.setLevels(levels)

    def displayed_values(self) -> np.ndarray:
        """(R, C) the matrix as drawn (rows and columns in display order)."""
        return self._values[np.ix_(self._row_order, self._col_order)]

    def displayed_row_labels(self) -> tuple[str, ...]:
        return tuple(self._rows[i] for i in self._row_order)

    def displayed_column_labels(self) -> tuple[str, ...]:
        return tuple(self._cols[i] for i in self._col_order)

    def tick_labels(self, axis: str) -> list[str]:
        """The tick labels on ``axis`` ("left", "bottom", "top")."""
        ticks = self.plot.getAxis(axis)._tickLevels
        return [label for _, label in ticks[0]] if ticks else []

    def has_dendrogram(self) -> bool:
        return bool(self._tree_items) and self.tree_plot.isVisible()

    # --- hover and click --------------------------------------------------------------------
    def cell_at(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, column) indices into the labels as given of the cell at view point (x, y)."""
        c, r = int(np.floor(x)), int(np.floor(y))
        if not (0 <= r < len(self._rows) and 0 <= c < len(self._cols)):
            return None
        return int(self._row_order[r]), int(self._col_order[c])

    def describe(self, row: int, column: int) -> str:
        value = self._values[row, column]
        return f"{self._rows[row]} × {self._cols[column]}: {self.value_name} = {value:.3f}"

    def hover(self, row: int, column: int) -> None:
        """What hovering the cell (row, column) does (for keyboard paths and tests)."""
        self.readout.setText(self.describe(row, column))
        self.cellHovered.emit(row, column, float(self._values[row, column]))

    def _on_moved(self, scene_pos) -> None:
        if not self.plot.vb.sceneBoundingRect().contains(scene_pos):
            return
        point = self.plot.vb.mapSceneToView(scene_pos)
        cell = self.cell_at(point.x(), point.y())
        if cell is not None:
            self.hover(*cell)

    def _on_clicked(self, event) -> None:
        if event.button() != Qt.MouseButton.LeftButton:
            return
        point = self.plot.vb.mapSceneToView(event.scenePos())
        cell = self.cell_at(point.x(), point.y())
        if cell is not None:
            self.cellClicked.emit(*cell)

    # --- drawing ----------------------------------------------------------------------------
    def _set_ticks(self) -> None:
        xt = [[(k + 0.5, label) for k, label in enumerate(self.displayed_column_labels())], []]
        yt = [[(k + 0.5, label) for k, label in enumerate(self.displayed_row_labels())], []]
        for name in ("bottom", "top"):
            self.plot.getAxis(name).setTicks(xt)
        self.plot.getAxis("left").setTicks(yt)

    def _draw_tree(self, linkage) -> None:
        for item in self._tree_items:
            self.tree_plot.removeItem(item)
        self._tree_items = []
        if linkage is None or len(self._rows) < 2:
            self.tree_plot.hide()
            return
        pen = pg.mkPen("#333", width=1.2)
        for xs, ys in dendrogram_segments(linkage):
            item = pg.PlotDataItem(xs, ys, pen=pen)
            self.tree_plot.addItem(item)
            self._tree_items.append(item)
        self.tree_plot.show()


def _demo() -> None:  # python -m widgets.heatmap [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    rng = np.random.default_rng(4)
    points = np.concatenate([rng.normal(c, 0.3, (4, 2)) for c in ((0, 0), (2, 0), (1, 2))])
    labels = [f"p{k}" for k in range(points.shape[0])]
    z = linkage(pdist(points), method="average")
    heat = HeatMap(value_name="S")
    heat.set_data(np.exp(-squareform(pdist(points))), labels, order=leaves_list(z), linkage=z,
                  levels=(0.0, 1.0))
    heat.cellHovered.connect(lambda r, c, v: print(labels[r], labels[c], round(v, 3)))
    heat.resize(700, 700)
    heat.show()
    if "--grab" in sys.argv:
        app.processEvents()
        heat.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
