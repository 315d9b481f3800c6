"""A 3-D view of a face mesh (Mike), smooth-shaded, whose vertices change every frame.

Consumes a face (triangles, neutral vertices) and (V, 3) vertex positions in mm; produces
nothing (a view). It is a pyvistaqt ``QtInteractor`` where OpenGL works (the ``xcb`` platform,
under Xvfb too); on ``offscreen`` or without pyvistaqt it says so in a visible message and shows
a software-rasterised image (:func:`pipeline.video_export.render_frame`) instead, and
:attr:`FaceView.available` is False. Run ``python -m widgets.face_view`` for a demo.
"""
from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QGuiApplication, QImage, QPixmap
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget


def _gl_usable() -> tuple[bool, str]:
    if QGuiApplication.platformName() in ("offscreen", "minimal"):
        return False, f"the '{QGuiApplication.platformName()}' display has no OpenGL"
    try:
        import pyvistaqt  # noqa: F401
    except Exception as error:  # noqa: BLE001 - shown as the fallback message
        return False, f"pyvistaqt cannot be used ({error})"
    return True, ""


class FaceView(QWidget):
    """One face; :meth:`set_vertices` moves it, :meth:`set_view` turns the camera."""

    def __init__(self, face, *, title: str = "", parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.face = face
        self.title = title
        self.view = "front"
        self._vertices = np.asarray(face.vertices_mm, dtype=float).copy()
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.caption = QLabel(title, self)
        layout.addWidget(self.caption)
        self.available, why = _gl_usable()
        self.plotter = None
        if self.available:
            try:
                self._make_plotter(layout)
            except Exception as error:  # noqa: BLE001 - no GL context: fall back, say why
                self.available, why = False, f"OpenGL failed ({error})"
        if not self.available:
            self.message = QLabel(f"3-D view unavailable: {why}. Showing a software rendering.",
                                  self)
            self.message.setWordWrap(True)
            self.image = QLabel(self)
            self.image.setAlignment(Qt.AlignmentFlag.AlignCenter)
            self.image.setMinimumSize(240, 240)
            layout.addWidget(self.message)
            layout.addWidget(self.image, 1)
        self._refresh()

    def _make_plotter(self, layout) -> None:
        import pyvista as pv
        from pyvistaqt import QtInteractor

        tri = np.asarray(self.face.triangles)
        faces = np.column_stack([np.full(len(tri), 3), tri]).ravel()
        self.mesh = pv.PolyData(self._vertices.copy(), faces)
        self.plotter = QtInteractor(self)
        self.plotter.set_background("#282828")
        self.plotter.add_mesh(self.mesh, color="#e1b496", smooth_shading=True,
                              specular=0.2, name="face")
        layout.addWidget(self.plotter.interactor, 1)
        self._camera()

    def _camera(self) -> None:
        if self.plotter is None:
            return
        if self.view == "front":
            self.plotter.view_xy()
        else:
            self.plotter.view_yz()
        self.plotter.enable_parallel_projection()
        self.plotter.reset_camera()

    def vertices(self) -> np.ndarray:
        """(V, 3) the positions shown, mm (a copy)."""
        return self._vertices.copy()

    def set_vertices(self, vertices_mm: np.ndarray) -> None:
        """Show the face at (V, 3) positions, mm."""
        v = np.asarray(vertices_mm, dtype=float)
        if v.shape != self._vertices.shape:
            raise ValueError(f"vertices have shape {v.shape}; expected {self._vertices.shape}")
        self._vertices = v.copy()
        self._refresh()

    def set_view(self, view: str) -> None:
        """``front`` or ``profile`` (from the face's own left)."""
        if view not in ("front", "profile"):
            raise ValueError(f"view is {view!r}; expected 'front' or 'profile'")
        self.view = view
        self._camera()
        self._refresh()

    def _refresh(self) -> None:
        if self.plotter is not None:
            self.mesh.points = self._vertices
            self.mesh.compute_normals(inplace=True)
            self.plotter.render()
            return
        from pipeline.video_export import render_frame

        size = max(min(self.image.width(), self.image.height()), 240)
        bgr = render_frame(self._vertices, self.face, view=self.view, size=(size, size))
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        image = QImage(rgb.data, rgb.shape[1], rgb.shape[0], 3 * rgb.shape[1],
                       QImage.Format.Format_RGB888).copy()
        self.image.setPixmap(QPixmap.fromImage(image))

    def closeEvent(self, event) -> None:  # noqa: N802 - Qt override
        if self.plotter is not None:
            self.plotter.close()
        super().closeEvent(event)


def _demo() -> None:  # pragma: no cover - manual demo
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from pipeline.face_model import load_mike
    from pipeline.fap_decoder import FapDecoder

    app = QApplication.instance() or QApplication([])
    face = load_mike()
    decoder = FapDecoder(face)
    view = FaceView(face, title="Mike (open_jaw oscillating)")
    view.resize(500, 560)
    view.show()
    values = np.zeros(68)
    state = {"t": 0.0}

    def tick() -> None:
        state["t"] += 0.04
        values[2] = 400 * (1 + np.sin(2 * np.pi * state["t"]))
        view.set_vertices(decoder.deform(values))

    timer = QTimer()
    timer.timeout.connect(tick)
    timer.start(40)
    app.exec()


if __name__ == "__main__":  # pragma: no cover
    _demo()
