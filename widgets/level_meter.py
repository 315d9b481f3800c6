"""An audio level meter: a horizontal bar of the latest level in dBFS, with a held peak.

Consumes levels in dBFS (``set_level_dbfs(-18.0)``; ``-inf``, NaN or anything at or below
the floor reads "silent"); produces only a view. Green up to ``-12`` dBFS, yellow up to
``-3``, red above (clipping risk). The peak marker holds for ``hold_s`` seconds, then falls.
Run ``python -m widgets.level_meter`` for a demo with a synthetic signal.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from PySide6.QtCore import QRectF, QSize, Qt, QTimer
from PySide6.QtGui import QColor, QPainter, QPen
from PySide6.QtWidgets import QApplication, QSizePolicy, QWidget

FLOOR_DBFS = -60.0
ZONES = ((-12.0, QColor("#2fa84f")), (-3.0, QColor("#e0c020")), (0.0, QColor("#d03030")))


class LevelMeter(QWidget):
    """Horizontal level bar from ``floor_dbfs`` to 0 dBFS.

    Parameters
    ----------
    parent
        Qt parent.
    floor_dbfs
        Level shown as an empty bar, dBFS (< 0).
    hold_s
        How long the peak marker holds, seconds.
    """

    def __init__(self, parent: QWidget | None = None, *, floor_dbfs: float = FLOOR_DBFS,
                 hold_s: float = 1.5) -> None:
        super().__init__(parent)
        if not floor_dbfs < 0:
            raise ValueError(f"floor_dbfs is {floor_dbfs!r}; expected a level below 0 dBFS")
        self.floor_dbfs, self.hold_s = float(floor_dbfs), float(hold_s)
        self._level = -math.inf
        self._peak = -math.inf
        self._peak_t = 0.0
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
        self.setToolTip("Audio input level (dBFS)")

    def sizeHint(self) -> QSize:  # noqa: N802 - Qt override
        return QSize(240, 22)

    @property
    def level_dbfs(self) -> float:
        return self._level

    @property
    def peak_dbfs(self) -> float:
        return self._peak

    def set_level_dbfs(self, level: float, *, now_s: float | None = None) -> None:
        """Show ``level`` (dBFS; NaN or -inf = silence; clipped at 0)."""
        level = -math.inf if level is None or math.isnan(level) else min(float(level), 0.0)
        now = time.monotonic() if now_s is None else now_s
        self._level = level
        if level >= self._peak or now - self._peak_t > self.hold_s:
            self._peak, self._peak_t = level, now
        self.update()

    def fraction(self, level: float) -> float:
        """Bar fraction 0–1 of ``level`` dBFS."""
        if not math.isfinite(level):
            return 0.0
        return min(max(1.0 - level / self.floor_dbfs, 0.0), 1.0)

    def paintEvent(self, event) -> None:  # noqa: N802 - Qt override
        painter = QPainter(self)
        w, h = self.width(), self.height()
        painter.fillRect(0, 0, w, h, QColor(35, 35, 35))
        filled = self.fraction(self._level) * w
        start = 0.0
        for edge, color in ZONES:
            end = min(self.fraction(edge) * w, filled)
            if end > start:
                painter.fillRect(QRectF(start, 2, end - start, h - 4), color)
            start = max(start, self.fraction(edge) * w)
        if math.isfinite(self._peak):
            x = self.fraction(self._peak) * w
            painter.setPen(QPen(QColor("white"), 2))
            painter.drawLine(int(x), 1, int(x), h - 1)
        painter.setPen(QColor(200, 200, 200))
        quiet = not math.isfinite(self._level) or self._level <= self.floor_dbfs
        text = "silent" if quiet else f"{self._level:.0f} dBFS"
        painter.drawText(QRectF(0, 0, w - 4, h), Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter,
                         text)
        painter.end()


def _demo() -> None:  # python -m widgets.level_meter [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    meter = LevelMeter()
    meter.resize(400, 26)
    rng = np.random.default_rng(0)
    t0 = time.monotonic()

    def tick() -> None:
        t = time.monotonic() - t0
        amplitude = 0.5 * (1 + math.sin(2 * math.pi * 0.4 * t)) ** 2 * 0.25
        rms = float(np.sqrt(np.mean((amplitude * rng.standard_normal(480)) ** 2)))
        meter.set_level_dbfs(20 * math.log10(rms) if rms > 0 else -math.inf)

    timer = QTimer(meter)
    timer.timeout.connect(tick)
    timer.start(50)
    meter.show()
    if "--grab" in sys.argv:
        meter.set_level_dbfs(-20.0)
        meter.set_level_dbfs(-8.0)
        app.processEvents()
        meter.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
