"""A 3-D view of one frame's markers (pyqtgraph.opengl), or a message where OpenGL is missing.

Consumes (M, 3) positions in mm (NaN = not shown), colours and a selection; produces nothing
(a view). The camera orbits with the left mouse button and zooms with the wheel. Where
OpenGL cannot be used (no ``pyqtgraph.opengl``/PyOpenGL, or the ``offscreen`` Qt platform) the
widget says so and shows 2-D front and side projections instead and :attr:`Markers3DView.available` is False.
Run ``python -m widgets.markers3d`` for a demo.
"""
from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor, QGuiApplication
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget


def _gl_usable() -> tuple[bool, str]:
    if QGuiApplication.platformName() in ("offscreen", "minimal"):
        return False, f"the '{QGuiApplication.platformName()}' display has no OpenGL"
    try:
        import pyqtgraph.opengl  # noqa: F401
    except Exception as error:  # noqa: BLE001 - shown as the fallback message
        return False, f"pyqtgraph.opengl cannot be used ({error})"
    return True, ""


class Markers3DView(QWidget):
    """Markers of one frame as 3-D points; the selected ones drawn larger."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.available, why = _gl_usable()
        self._centre: np.ndarray | None = None
        if not self.available:
            import pyqtgraph as pg

            self.message = QLabel(f"3-D view unavailable: {why}. Front and side projections:",
                                  self)
            self.message.setWordWrap(True)
            layout.addWidget(self.message)
            self.projections = pg.GraphicsLayoutWidget(self)
            self._flat = []
            for title in ("front (x, y)", "side (z, y)"):
                plot = self.projections.addPlot(title=title)
                plot.setAspectLocked(True)
                plot.showGrid(x=True, y=True, alpha=0.3)
                scatter = pg.ScatterPlotItem(size=8, pen=None)
                plot.addItem(scatter)
                self._flat.append(scatter)
            layout.addWidget(self.projections, 1)
            return
        import pyqtgraph.opengl as gl

        self.view = gl.GLViewWidget(self)
        self.view.setBackgroundColor(QColor(30, 30, 30))
        self.view.setCameraPosition(distance=250, elevation=10, azimuth=-90)
        grid = gl.GLGridItem()
        grid.setSize(200, 200)
        grid.setSpacing(20, 20)
        self.view.addItem(grid)
        self.scatter = gl.GLScatterPlotItem(pos=np.zeros((1, 3)), size=8.0, pxMode=True)
        self.view.addItem(self.scatter)
        layout.addWidget(self.view)

    def set_points(self, positions_mm: np.ndarray, *, colors=None, selected=()) -> None:
        """Show (M, 3) positions (rig frame, mm; y down as in the camera: drawn upright)."""
        p = np.asarray(positions_mm, dtype=float).reshape(-1, 3)
        ok = np.isfinite(p).all(axis=1)
        if self._centre is None and ok.any():
            self._centre = p[ok].mean(axis=0)
        centre = self._centre if self._centre is not None else np.zeros(3)
        shown = (p - centre) * np.array([1.0, -1.0, -1.0])   # camera y down, z away → up, toward
        rgba = np.ones((len(p), 4))
        if colors is not None:
            rgba[:, :3] = [QColor(c).getRgbF()[:3] if isinstance(c, str) else
                           np.asarray(c[:3]) / 255.0 for c in colors]
        size = np.full(len(p), 8.0)
        if selected is not None and len(selected):
            size[list(selected)] = 16.0
        if not self.available:
            brushes = [QColor.fromRgbF(*c) for c in rgba[ok]]
            for scatter, axis in zip(self._flat, (0, 2)):
                scatter.setData(x=shown[ok, axis], y=shown[ok, 1], brush=brushes, size=size[ok] * 0.7)
            return
        self.scatter.setData(pos=shown[ok] if ok.any() else np.zeros((0, 3)),
                             color=rgba[ok], size=size[ok])

    def reset_centre(self) -> None:
        """Centre the view on the next frame shown (a new take)."""
        self._centre = None


def _demo() -> None:  # python -m widgets.markers3d [--grab out.png]
    import sys

    from PySide6.QtWidgets import QApplication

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
