"""Two :class:`~widgets.frame_view.FrameView` side by side: the left and right camera of a frame.

Consumes two BGR images and per-camera points (2, K, 2) with colours, labels and styles;
produces the frame views' signals with the camera (0 left, 1 right) in front:
``pointClicked(camera, index)``, ``pointDragged(camera, index, x, y)``,
``pointMoved(camera, index, x, y)`` and ``selectionChanged()``. Selecting a point in one view
selects the same index in the other. Run ``python -m widgets.stereo_view`` for a demo.
"""
from __future__ import annotations

import sys

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QApplication, QHBoxLayout, QSplitter, QWidget

from widgets.frame_view import STYLES, FrameView

CAMERAS = ("left", "right")


class StereoView(QWidget):
    """Left and right :class:`FrameView` with shared selection."""

    pointClicked = Signal(int, int)
    pointDragged = Signal(int, int, float, float)
    pointMoved = Signal(int, int, float, float)
    selectionChanged = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.views = (FrameView(self), FrameView(self))
        splitter = QSplitter(Qt.Orientation.Horizontal, self)
        for camera, view in enumerate(self.views):
            splitter.addWidget(view)
            view.pointClicked.connect(lambda i, c=camera: self.pointClicked.emit(c, i))
            view.pointDragged.connect(lambda i, x, y, c=camera: self.pointDragged.emit(c, i, x, y))
            view.pointMoved.connect(lambda i, x, y, c=camera: self.pointMoved.emit(c, i, x, y))
            view.selectionChanged.connect(lambda c=camera: self._sync_selection(c))
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(splitter)

    def set_images(self, left: np.ndarray | None, right: np.ndarray | None) -> None:
        """Show the two camera images ((H, W, 3) BGR uint8)."""
        self.views[0].set_image(left)
        self.views[1].set_image(right)

    def set_points(self, xy: np.ndarray, *, colors=None, labels=None, styles=None,
                   draggable=True) -> None:
        """Points of both cameras: ``xy`` (2, K, 2); ``styles`` (2, K) names of :data:`STYLES`."""
        xy = np.asarray(xy, dtype=float)
        for camera, view in enumerate(self.views):
            view.set_points(xy[camera], colors=colors, labels=labels,
                            styles=None if styles is None else styles[camera],
                            draggable=draggable)

    def set_titles(self, left: str, right: str) -> None:
        self.views[0].set_title(left)
        self.views[1].set_title(right)

    def set_selected(self, indices) -> None:
        for view in self.views:
            view.set_selected(indices)

    def selected(self) -> list[int]:
        return self.views[0].selected()

    def _sync_selection(self, camera: int) -> None:
        chosen = self.views[camera].selected()
        other = self.views[1 - camera]
        if other.selected() != chosen:
            other.blockSignals(True)
            other.set_selected(chosen)
            other.blockSignals(False)
        self.selectionChanged.emit()


def _demo() -> None:  # python -m widgets.stereo_view [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    rng = np.random.default_rng(1)
    images = [(rng.random((480, 640, 3)) * 80).astype(np.uint8) for _ in range(2)]
    xy = rng.uniform((100, 100), (540, 380), size=(2, 10, 2))
    view = StereoView()
    view.set_images(*images)
    view.set_points(xy, colors=["#3080ff"] * 5 + ["#30d060"] * 5,
                    labels=[f"m{i}" for i in range(10)],
                    styles=[[STYLES[(i + c) % 4] for i in range(10)] for c in range(2)])
    view.resize(1200, 480)
    view.show()
    if "--grab" in sys.argv:
        app.processEvents()
        view.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
