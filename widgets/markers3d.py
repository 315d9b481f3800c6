"""A 3-D view of one frame's markers (pyqtgraph.opengl), or a message where OpenGL is missing.

Consumes (M, 3) positions in mm (NaN = not shown), colours and a selection; produces nothing
(a view). The camera orbits with the left mouse button and zooms with the wheel. Where
OpenGL cannot be used (no ``pyqtgraph.opengl``/PyOpenGL, or the ``offscreen`` Qt platform) the
widget says so and shows 2-D front and side projections instead and :attr:`Markers3DView.available`
is False.

The view is meant to be fed one frame after another (the Review tab's playback), so a frame
costs little: the centre and, in the 2-D fallback, the axis ranges are fixed on the first frame
after :meth:`Markers3DView.reset_centre` (a new take) rather than re-fitted every frame; colours,
brushes and sizes are cached and only rebuilt when they change; a frame then just moves points.
Run ``python -m widgets.markers3d`` for a demo.
"""
from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np
import pyqtgraph as pg
from PySide6.QtGui import QBrush, QColor, QGuiApplication
from PySide6.QtWidgets import QApplication, QLabel, QVBoxLayout, QWidget

POINT_PX = 8.0                      # marker size in pixels (GL view)
SELECTED_PX = 16.0                  # selected markers (GL view)
FLAT_SCALE = 0.7                    # the 2-D projections draw points this much smaller
MARGIN_MM = 25.0                    # fallback axes: room around the first frame's extent
FLIP = np.array([1.0, -1.0, -1.0])  # camera y down, z away → drawn y up, z toward the viewer


def _gl_usable() -> tuple[bool, str]:
    if QGuiApplication.platformName() in ("offscreen", "minimal"):
        return False, f"the '{QGuiApplication.platformName()}' display has no OpenGL"
    try:
        import pyqtgraph.opengl  # noqa: F401
    except Exception as error:  # noqa: BLE001 - shown as the fallback message
        return False, f"pyqtgraph.opengl cannot be used ({error})"
    return True, ""


def _rgba(color) -> tuple[float, float, float, float]:
    """One colour ('#rrggbb', a Qt colour name, or 0-255 RGB[A] values) as RGBA in 0..1."""
    if isinstance(color, str):
        return QColor(color).getRgbF()[:3] + (1.0,)
    values = np.asarray(color, dtype=float)
    return tuple(values[:3] / 255.0) + (1.0,)


class Markers3DView(QWidget):
    """Markers of one frame as 3-D points; the selected ones drawn larger.

    Public API: :meth:`set_points`, :meth:`reset_centre`, :attr:`available` (False where the
    2-D front/side fallback is shown), :attr:`message` (fallback only).
    """

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.available, why = _gl_usable()
        self._centre: np.ndarray | None = None
        self._style_key: tuple | None = None       # (colours, selection, M) the caches are for
        self._rgba = np.ones((0, 4))                # (M, 4) colours, 0..1
        self._size_px = np.zeros(0)                 # (M,) point sizes in pixels
        self._brushes: dict[tuple, QBrush] = {}     # one QBrush per colour (pyqtgraph caches
        self._point_brushes = np.empty(0, object)   # symbol pixmaps by brush identity)
        self._shown_mask: np.ndarray | None = None  # (M,) rows the GL scatter holds
        if not self.available:
            self._build_flat(layout, why)
            return
        import pyqtgraph.opengl as gl  # deferred: optional 3-D view, needs OpenGL

        self.view = gl.GLViewWidget(self)
        self.view.setBackgroundColor(QColor(30, 30, 30))
        self.view.setCameraPosition(distance=250, elevation=10, azimuth=-90)
        grid = gl.GLGridItem()
        grid.setSize(200, 200)
        grid.setSpacing(20, 20)
        self.view.addItem(grid)
        self.scatter = gl.GLScatterPlotItem(pos=np.zeros((0, 3)), size=POINT_PX, pxMode=True)
        self.view.addItem(self.scatter)
        layout.addWidget(self.view)

    def _build_flat(self, layout: QVBoxLayout, why: str) -> None:

        self.message = QLabel(f"3-D view unavailable: {why}. Front and side projections:", self)
        self.message.setWordWrap(True)
        layout.addWidget(self.message)
        self.projections = pg.GraphicsLayoutWidget(self)
        self._flat = []
        self._flat_plots = []
        for title in ("front (x, y)", "side (z, y)"):
            plot = self.projections.addPlot(title=title)
            plot.setAspectLocked(True)
            plot.showGrid(x=True, y=True, alpha=0.3)
            plot.disableAutoRange()
            scatter = pg.ScatterPlotItem(size=POINT_PX * FLAT_SCALE, pen=pg.mkPen(None))
            plot.addItem(scatter)
            self._flat.append(scatter)
            self._flat_plots.append(plot)
        layout.addWidget(self.projections, 1)

    def set_points(self, positions_mm: np.ndarray, *, colors: Sequence | None = None,
                   selected: Sequence[int] | None = ()) -> None:
        """Show one frame's markers.

        Parameters
        ----------
        positions_mm : array_like, shape (M, 3)
            Rig-frame positions in mm (camera y down, z away: drawn upright); a row with a
            NaN is not shown.
        colors : sequence of M colours, optional
            '#rrggbb' strings (or Qt colour names) or 0-255 RGB values; white where omitted.
        selected : sequence of int, optional
            Indices drawn larger.
        """
        p = np.asarray(positions_mm, dtype=float).reshape(-1, 3)
        ok = np.isfinite(p).all(axis=1)
        first = self._centre is None and ok.any()
        if first:
            self._centre = p[ok].mean(axis=0)
        centre = self._centre if self._centre is not None else np.zeros(3)
        shown = (p[ok] - centre) * FLIP
        restyled = self._update_style(len(p), colors, selected)
        if not self.available:
            if first:
                self._fix_ranges(shown)
            brushes, size = self._point_brushes[ok], self._size_px[ok] * FLAT_SCALE
            for scatter, axis in zip(self._flat, (0, 2)):
                scatter.setData(x=shown[:, axis], y=shown[:, 1], brush=brushes, size=size)
            return
        if restyled or self._shown_mask is None or not np.array_equal(ok, self._shown_mask):
            self._shown_mask = ok
            self.scatter.setData(pos=shown, color=self._rgba[ok], size=self._size_px[ok])
        else:                                       # same points, same style: move them only
            self.scatter.setData(pos=shown)

    def _update_style(self, n: int, colors, selected) -> bool:
        """Rebuild the per-point colours, brushes and sizes only when they change (→ True)."""
        key = (n, None if colors is None else tuple(map(_hashable, colors)),
               tuple(sorted(selected)) if selected is not None else ())
        if key == self._style_key:
            return False
        self._style_key = key
        rgba = np.ones((n, 4))
        if colors is not None:
            rgba[:] = [_rgba(c) for c in colors]
        size = np.full(n, POINT_PX)
        if key[2]:
            size[list(key[2])] = SELECTED_PX
        self._rgba, self._size_px = rgba, size
        if not self.available:
            brushes = np.empty(n, object)
            for i, c in enumerate(map(tuple, rgba)):
                if c not in self._brushes:
                    self._brushes[c] = QBrush(QColor.fromRgbF(*c))
                brushes[i] = self._brushes[c]
            self._point_brushes = brushes
        return True

    def _fix_ranges(self, shown: np.ndarray) -> None:
        """Fallback axes: fit the first frame of a take (with a margin) once, not every frame."""
        half = float(np.abs(shown).max(initial=0.0)) + MARGIN_MM
        for plot in self._flat_plots:
            plot.setRange(xRange=(-half, half), yRange=(-half, half), padding=0)

    def reset_centre(self) -> None:
        """Centre the view (and, in the fallback, fit its axes) on the next frame shown."""
        self._centre = None


def _hashable(color):
    return color if isinstance(color, str) else tuple(np.asarray(color).ravel().tolist())


def _demo() -> None:  # python -m widgets.markers3d [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    rng = np.random.default_rng(3)
    angle = np.linspace(0, np.pi, 25)
    pos = np.stack([60 * np.cos(angle), 40 * np.sin(angle) - 20, 600 + 15 * np.sin(angle)], 1)
    pos += rng.normal(0, 1, pos.shape)
    view = Markers3DView()
    view.set_points(pos, colors=["#3080ff"] * 12 + ["#30d060"] * 13, selected=[3])
    view.resize(500, 400)
    view.show()
    if "--grab" in sys.argv:
        for _ in range(5):
            app.processEvents()
        view.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
