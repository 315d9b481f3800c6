"""A 3-D view of a face mesh (Mike), smooth-shaded and coloured, whose vertices change every frame.

Consumes a face (triangles, neutral vertices, regions) and (V, 3) vertex positions in mm;
produces nothing (a view). It is a pyvistaqt ``QtInteractor`` where OpenGL works (the ``xcb``
platform, under Xvfb too); on ``offscreen`` or without pyvistaqt it says so in a visible message
and shows a software-rasterised image (:func:`pipeline.mpeg4.video_export.render_frame`) instead, and
:attr:`FaceView.available` is False. Both show the face's display colours — skin, lips, mouth,
eyes — from the one definition the video export uses
(:func:`pipeline.mpeg4.face_model.triangle_colors_rgb`).

Made for playback at 30 frames/s and more with Mesa's software OpenGL: a frame writes the new
positions and vertex normals into the mesh's existing VTK arrays (no new meshes, no filters),
renders once, synchronously, and only when the vertices changed; no multisampling and two
lights (a headlight and one from above), which is most of the cost on a software renderer.
Run ``python -m widgets.face_view`` for a demo.
"""
from __future__ import annotations

import collections
import time

import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QGuiApplication, QImage, QPixmap
from PySide6.QtWidgets import QApplication, QLabel, QVBoxLayout, QWidget
from scipy.sparse import csr_matrix

from pipeline.mpeg4.face_model import load_mike, triangle_colors_rgb
from pipeline.mpeg4.fap_decoder import FapDecoder
from pipeline.mpeg4.video_export import render_frame

BACKGROUND = "#282828"
#: Margin around the neutral head in the view, as in :func:`pipeline.mpeg4.video_export.render_frame`.
MARGIN = 1.1


def _gl_usable() -> tuple[bool, str]:
    if QGuiApplication.platformName() in ("offscreen", "minimal"):
        return False, f"the '{QGuiApplication.platformName()}' display has no OpenGL"
    try:
        import pyvistaqt  # noqa: F401
    except Exception as error:  # noqa: BLE001 - shown as the fallback message
        return False, f"pyvistaqt cannot be used ({error})"
    return True, ""


class VertexNormals:
    """Vertex normals of a fixed triangle mesh, for moving vertices: the normalised sum of the
    unit normals of the triangles around each vertex (as VTK's ``vtkPolyDataNormals``).

    The vertex × triangle incidence is built once (a sparse matrix), so a frame costs one
    cross product per triangle and one sparse product.
    """

    def __init__(self, triangles: np.ndarray, n_vertices: int) -> None:
        tri = np.asarray(triangles, dtype=np.int64)
        self.triangles = tri
        rows = tri.ravel()
        cols = np.repeat(np.arange(len(tri)), 3)
        self.incidence = csr_matrix((np.ones(rows.size), (rows, cols)),
                                    shape=(n_vertices, len(tri)))

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """(V, 3) unit normals (zero for vertices on no triangle) of (V, 3) ``vertices``."""
        p = vertices[self.triangles]
        face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-12)
        normals = self.incidence @ face
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        return normals / np.maximum(length, 1e-12)


class FaceView(QWidget):
    """One face; :meth:`set_vertices` moves it, :meth:`set_view` turns the camera.

    Attributes
    ----------
    available : True when the OpenGL view is shown, False for the software fallback.
    frames_drawn : how many frames were rendered (an unchanged :meth:`set_vertices` draws none).
    render_latency_s : typical time from :meth:`set_vertices` to the frame on screen (after
        the buffer swap), s: the median of the last 15 frames, so one stalled frame does not
        move it. A player that shows the face at its clock's position plus this is in step
        with the clock when the frame appears.
    """

    def __init__(self, face, *, title: str = "", parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.face = face
        self.title = title
        self.view = "front"
        self.frames_drawn = 0
        self.render_latency_s = 0.0
        self._render_times = collections.deque(maxlen=15)
        self._vertices = np.asarray(face.vertices_mm, dtype=float).copy()
        self._colors_rgb = triangle_colors_rgb(face)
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

    # --- OpenGL ------------------------------------------------------------------------------
    def _make_plotter(self, layout) -> None:
        import pyvista as pv  # deferred: optional 3-D view, needs OpenGL
        from pyvistaqt import QtInteractor  # deferred: optional 3-D view, needs OpenGL
        from vtkmodules.util.numpy_support import vtk_to_numpy  # deferred: optional 3-D view, needs OpenGL

        tri = np.asarray(self.face.triangles)
        self._normals = VertexNormals(tri, len(self._vertices))
        faces = np.column_stack([np.full(len(tri), 3), tri]).ravel()
        self.mesh = pv.PolyData(self._vertices.copy(), faces)
        self.mesh.cell_data["rgb"] = self._colors_rgb
        self.mesh.point_data["Normals"] = self._normals(self._vertices)
        self.mesh.point_data.active_normals_name = "Normals"
        self._points_array = vtk_to_numpy(self.mesh.GetPoints().GetData())
        self._normals_vtk = self.mesh.GetPointData().GetNormals()
        self._normals_array = vtk_to_numpy(self._normals_vtk)
        self.plotter = QtInteractor(self, multi_samples=0, auto_update=False, lighting="none")
        self.plotter.set_background(BACKGROUND)
        self.plotter.add_light(pv.Light(light_type="headlight", intensity=0.75))
        self.plotter.add_light(pv.Light(position=(0.0, 1.0, 0.6), light_type="camera light",
                                        intensity=0.35))
        actor = self.plotter.add_mesh(self.mesh, scalars="rgb", rgb=True, specular=0.15,
                                      specular_power=20.0, ambient=0.12, name="face",
                                      reset_camera=False)
        actor.GetProperty().SetInterpolationToGouraud()
        layout.addWidget(self.plotter.interactor, 1)
        self._camera()

    def _camera(self) -> None:
        if self.plotter is None:
            return
        neutral = np.asarray(self.face.vertices_mm)
        centre = (neutral.max(0) + neutral.min(0)) / 2
        across = 0 if self.view == "front" else 2
        half_height = np.ptp(neutral[:, 1]) * MARGIN / 2
        half_width = np.ptp(neutral[:, across]) * MARGIN / 2
        width, height = self.plotter.render_window.GetSize()
        aspect = width / height if width > 0 and height > 0 else 1.0
        direction = np.array([0.0, 0.0, 1.0]) if self.view == "front" else np.array([1.0, 0, 0])
        distance = 4 * np.ptp(neutral, axis=0).max()
        camera = self.plotter.camera
        camera.SetParallelProjection(True)
        camera.SetFocalPoint(*centre)
        camera.SetPosition(*(centre + distance * direction))
        camera.SetViewUp(0.0, 1.0, 0.0)
        camera.SetParallelScale(max(half_height, half_width / aspect))
        camera.SetClippingRange(distance / 4, distance * 2)

    def resizeEvent(self, event) -> None:  # noqa: N802 - Qt override
        super().resizeEvent(event)
        if self.plotter is not None:
            self._camera()

    # --- API ---------------------------------------------------------------------------------
    def vertices(self) -> np.ndarray:
        """(V, 3) the positions shown, mm (a copy)."""
        return self._vertices.copy()

    def set_vertices(self, vertices_mm: np.ndarray) -> None:
        """Show the face at (V, 3) positions, mm (nothing is drawn when they are unchanged)."""
        v = np.asarray(vertices_mm, dtype=float)
        if v.shape != self._vertices.shape:
            raise ValueError(f"vertices have shape {v.shape}; expected {self._vertices.shape}")
        if np.array_equal(v, self._vertices):
            return
        self._vertices[...] = v
        self._refresh()

    def set_view(self, view: str) -> None:
        """``front`` or ``profile`` (from the face's own left)."""
        if view not in ("front", "profile"):
            raise ValueError(f"view is {view!r}; expected 'front' or 'profile'")
        self.view = view
        self._camera()
        self._refresh()

    def _refresh(self) -> None:
        started = time.perf_counter()
        self._draw()
        self._render_times.append(time.perf_counter() - started)
        self.render_latency_s = float(np.median(self._render_times))
        self.frames_drawn += 1

    def _draw(self) -> None:
        if self.plotter is not None:
            self._points_array[...] = self._vertices
            self.mesh.GetPoints().Modified()
            self._normals_array[...] = self._normals(self._vertices)
            self._normals_vtk.Modified()
            self.plotter.render()
            return

        size = max(min(self.image.width(), self.image.height()), 240)
        bgr = render_frame(self._vertices, self.face, view=self.view, size=(size, size),
                           colors=self._colors_rgb[:, ::-1].astype(float))
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        image = QImage(rgb.data, rgb.shape[1], rgb.shape[0], 3 * rgb.shape[1],
                       QImage.Format.Format_RGB888).copy()
        self.image.setPixmap(QPixmap.fromImage(image))

    def closeEvent(self, event) -> None:  # noqa: N802 - Qt override
        if self.plotter is not None:
            self.plotter.close()
        super().closeEvent(event)


def _demo() -> None:  # pragma: no cover - manual demo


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
