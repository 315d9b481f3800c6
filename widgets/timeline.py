"""A heat strip of markers × frames with a metric selector and a frame cursor.

Consumes named metrics, each an (N, M) float array (time on axis 0, NaN = no value, shown
grey), the M marker names and, per metric, whether high values are bad; produces
``frameSelected(frame)`` when the user clicks or drags on the strip (rate-limited: at most one
signal per :data:`MIN_INTERVAL_MS`, the latest frame always delivered) and
``metricChanged(name)``. ``set_frame`` moves the cursor without emitting.
Run ``python -m widgets.timeline`` for a demo.
"""
from __future__ import annotations

import sys

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import QApplication, QComboBox, QHBoxLayout, QLabel, QVBoxLayout, QWidget

MIN_INTERVAL_MS = 30


def heat_rgba(values: np.ndarray, *, high_is_bad: bool, limits=None) -> np.ndarray:
    """(N, M) values → (N, M, 4) uint8 colours: green (good) … red (bad); NaN grey.

    ``limits`` (lo, hi) default to the 2nd and 98th percentiles; values that are all alike are
    all green (nothing stands out)."""
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    lo, hi = limits if limits is not None else (
        (np.nanpercentile(v, 2), np.nanpercentile(v, 98)) if finite.any() else (0.0, 1.0))
    if hi - lo <= 1e-12 * max(abs(hi), 1.0):          # all values alike: none stands out
        t = np.zeros_like(v)
    else:
        t = np.clip((v - lo) / (hi - lo), 0.0, 1.0)
        t = np.where(finite, t if high_is_bad else 1.0 - t, 0.0)
    rgba = np.empty(v.shape + (4,), np.uint8)
    rgba[..., 0] = (40 + 215 * np.clip(2 * t, 0, 1)).astype(np.uint8)
    rgba[..., 1] = (200 * np.clip(2 - 2 * t, 0, 1)).astype(np.uint8)
    rgba[..., 2] = 40
    rgba[..., 3] = 255
    rgba[~finite] = (90, 90, 90, 255)
    return rgba


class Timeline(QWidget):
    """Heat strip (frames across, markers down) with a cursor; click or drag to scrub."""

    frameSelected = Signal(int)
    metricChanged = Signal(str)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.selector = QComboBox(self)
        self.selector.setToolTip("Metric shown in the heat strip")
        self.selector.currentTextChanged.connect(self._on_metric)
        self.plot = pg.PlotWidget(self)
        self.plot.setMenuEnabled(False)
        self.plot.setMouseEnabled(x=False, y=False)
        self.plot.hideButtons()
        self.plot.invertY(True)
        self.plot.setLabel("bottom", "frame")
        self.image = pg.ImageItem(axisOrder="row-major")
        self.plot.addItem(self.image)
        self.cursor = pg.InfiniteLine(pos=0, angle=90, pen=pg.mkPen("w", width=2))
        self.plot.addItem(self.cursor)
        self.label = QLabel(self)
        top = QHBoxLayout()
        top.addWidget(QLabel("Heat strip:", self))
        top.addWidget(self.selector)
        top.addWidget(self.label, 1)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(top)
        layout.addWidget(self.plot, 1)
        self._metrics: dict[str, tuple[np.ndarray, bool]] = {}
        self._names: tuple[str, ...] = ()
        self._frame = 0
        self._n_frames = 0
        self._pending: int | None = None
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(MIN_INTERVAL_MS)
        self._timer.timeout.connect(self._flush)
        self.plot.scene().sigMouseClicked.connect(self._on_click)
        self.plot.scene().sigMouseMoved.connect(self._on_move)

    # --- data ----------------------------------------------------------------------------
    def set_metrics(self, metrics: dict[str, tuple[np.ndarray, bool]], names) -> None:
        """``metrics``: name → ((N, M) values, high_is_bad); ``names``: the M marker names."""
        current = self.selector.currentText()
        self._metrics = {k: (np.asarray(v, float), bool(bad)) for k, (v, bad) in metrics.items()}
        self._names = tuple(names)
        self._n_frames = next(iter(self._metrics.values()))[0].shape[0] if metrics else 0
        self.selector.blockSignals(True)
        self.selector.clear()
        self.selector.addItems(list(self._metrics))
        if current in self._metrics:
            self.selector.setCurrentText(current)
        self.selector.blockSignals(False)
        self._draw()
        m = len(self._names)
        self.plot.getAxis("left").setTicks([[(i + 0.5, n) for i, n in enumerate(self._names)
                                             if i % max(1, m // 8) == 0]])

    def update_metric(self, name: str, values: np.ndarray) -> None:
        """Replace one metric's values (same shape) and redraw if shown."""
        self._metrics[name] = (np.asarray(values, float), self._metrics[name][1])
        if name == self.current_metric():
            self._draw()

    def current_metric(self) -> str:
        return self.selector.currentText()

    def set_metric(self, name: str) -> None:
        self.selector.setCurrentText(name)

    def set_frame(self, frame: int) -> None:
        """Move the cursor (no signal)."""
        self._frame = int(frame)
        self.cursor.setValue(frame + 0.5)
        if self._metrics and self.current_metric() in self._metrics:
            values = self._metrics[self.current_metric()][0]
            if 0 <= frame < len(values):
                with np.errstate(invalid="ignore"):
                    finite = values[frame][np.isfinite(values[frame])]
                text = f"frame {frame}: median {np.median(finite):.3g}" if finite.size else \
                    f"frame {frame}"
                self.label.setText(text)

    def frame(self) -> int:
        return self._frame

    # --- drawing and mouse ---------------------------------------------------------------
    def _draw(self) -> None:
        name = self.current_metric()
        if name not in self._metrics:
            self.image.clear()
            return
        values, high_is_bad = self._metrics[name]
        self.image.setImage(heat_rgba(values.T, high_is_bad=high_is_bad), autoLevels=False)
        self.image.setRect(0, 0, values.shape[0], values.shape[1])
        self.plot.setXRange(0, max(values.shape[0], 1), padding=0)
        self.plot.setYRange(0, max(values.shape[1], 1), padding=0)

    def _on_metric(self, name: str) -> None:
        self._draw()
        self.set_frame(self._frame)
        self.metricChanged.emit(name)

    def frame_at(self, scene_pos) -> int:
        x = self.plot.getViewBox().mapSceneToView(scene_pos).x()
        return int(np.clip(np.floor(x), 0, max(self._n_frames - 1, 0)))

    def _request(self, frame: int) -> None:
        self.set_frame(frame)
        self._pending = frame
        if not self._timer.isActive():
            self._flush()
            self._timer.start()

    def _flush(self) -> None:
        if self._pending is not None:
            frame, self._pending = self._pending, None
            self.frameSelected.emit(frame)

    def _on_click(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self._n_frames:
            self._request(self.frame_at(event.scenePos()))

    def _on_move(self, scene_pos) -> None:
        if QApplication.mouseButtons() & Qt.MouseButton.LeftButton and self._n_frames:
            self._request(self.frame_at(scene_pos))

    def scrub_to(self, frame: int) -> None:
        """What a click at ``frame`` does (for keyboard paths and tests)."""
        self._request(int(np.clip(frame, 0, max(self._n_frames - 1, 0))))


def _demo() -> None:  # python -m widgets.timeline [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    rng = np.random.default_rng(2)
    score = np.clip(0.9 + 0.05 * rng.standard_normal((300, 20)), 0, 1)
    score[100:140, 3:6] = np.nan
    reproj = np.abs(rng.standard_normal((300, 20))) * 0.3
    timeline = Timeline()
    timeline.set_metrics({"NCC score": (score, False), "reprojection px": (reproj, True)},
                         [f"marker_{i}" for i in range(20)])
    timeline.set_frame(120)
    timeline.frameSelected.connect(lambda f: print("frame", f))
    timeline.resize(900, 300)
    timeline.show()
    if "--grab" in sys.argv:
        app.processEvents()
        timeline.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
