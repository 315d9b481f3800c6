"""The 3-D face view of :mod:`widgets.face_view`: what it draws, when, and in which colours.

References: VTK's own vertex normals (``vtkPolyDataNormals`` through pyvista's
``compute_normals``); the software rasteriser of :mod:`pipeline.mpeg4.video_export` for the silhouette
and the camera (front and profile); the face's display colours
(:func:`pipeline.mpeg4.face_model.triangle_colors_rgb`) for the lips and eyes. Under Xvfb (pytest-xvfb,
the ``xcb`` platform) the OpenGL view is tested; on ``offscreen`` its software fallback.
"""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.mpeg4.face_model import load_mike, triangle_colors_rgb
from pipeline.mpeg4.fap_decoder import FapDecoder
from pipeline.mpeg4.video_export import render_frame, vertex_colors
from widgets.face_view import FaceView, VertexNormals

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def face():
    return load_mike()


@pytest.fixture(scope="module")
def open_mouth(face):
    values = np.zeros(68)
    values[2], values[51] = 600.0, -200.0           # open_jaw, raise_b_midlip_o (lower lip down)
    return FapDecoder(face).deform(values)


@pytest.fixture
def view(qtbot, face):
    view = FaceView(face, title="test")
    qtbot.addWidget(view)
    view.resize(640, 520)
    view.show()
    qtbot.waitExposed(view)
    return view


def shown(view) -> np.ndarray:
    """(H, W, 3) uint8 RGB of what the view shows."""
    if view.available:
        return np.asarray(view.plotter.screenshot(return_img=True))[:, :, :3]
    from PySide6.QtGui import QImage
    image = view.image.pixmap().toImage().convertToFormat(QImage.Format.Format_RGB888)
    rgb = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), image.bytesPerLine())
    return rgb[:, :3 * image.width()].reshape(image.height(), image.width(), 3).copy()


def test_normals_match_vtk(face, open_mouth):
    import pyvista as pv
    tri = np.asarray(face.triangles)
    mesh = pv.PolyData(open_mouth, np.column_stack([np.full(len(tri), 3), tri]).ravel())
    reference = mesh.compute_normals(cell_normals=False, split_vertices=False,
                                     consistent_normals=False, auto_orient_normals=False)
    np.testing.assert_allclose(VertexNormals(tri, face.n_vertices)(open_mouth),
                               reference.point_data["Normals"], atol=1e-5)


def test_draws_only_when_the_vertices_change(view, face, open_mouth):
    before = view.frames_drawn
    view.set_vertices(face.vertices_mm.copy())        # the same as shown: nothing to draw
    assert view.frames_drawn == before
    view.set_vertices(open_mouth)
    assert view.frames_drawn == before + 1
    np.testing.assert_array_equal(view.vertices(), open_mouth)
    assert view.render_latency_s > 0
    if view.available:                                 # the GL mesh holds the new positions
        np.testing.assert_array_equal(np.asarray(view.mesh.points), open_mouth)
    with pytest.raises(ValueError, match="shape"):
        view.set_vertices(open_mouth[:10])


def test_colours_are_the_export_colours(view, face):
    rgb = triangle_colors_rgb(face)
    np.testing.assert_array_equal(vertex_colors(face), rgb[:, ::-1])      # the export: BGR
    if view.available:
        np.testing.assert_array_equal(np.asarray(view.mesh.cell_data["rgb"]), rgb)


@pytest.mark.parametrize("camera", ["front", "profile"])
def test_silhouette_and_colours_match_the_software_rendering(view, face, open_mouth, camera):
    view.set_view(camera)
    view.set_vertices(open_mouth)
    image = shown(view)
    h, w = image.shape[:2]
    reference = render_frame(open_mouth, face, view=camera, size=(w, h))[:, :, ::-1]
    background = np.abs(image.astype(int) - image[2, 2].astype(int)).sum(axis=2) < 12
    lit, lit_reference = ~background, (reference != 40).any(axis=2)
    iou = (lit & lit_reference).sum() / (lit | lit_reference).sum()
    assert iou > 0.93, iou
    if camera == "front":
        red = (image[:, :, 0].astype(int) - image[:, :, 1] > 50) & lit   # lips
        assert red.sum() > 50
        blue = (image[:, :, 2].astype(int) - image[:, :, 0] > 15) & lit  # irises
        assert blue.sum() > 20
        # the lips lie where the software rendering draws its lips
        red_reference = (reference[:, :, 0].astype(int) - reference[:, :, 1] > 50)
        assert np.abs(np.argwhere(red).mean(0) - np.argwhere(red_reference).mean(0)).max() < 6
