"""FrameView: the image shown is the array given (BGR → RGB), and points follow what is set."""
from __future__ import annotations

import gc

import numpy as np
import pytest
from PySide6.QtGui import QPixmap

from widgets.frame_view import FrameView, PointItem, bgr_to_qimage

pytestmark = pytest.mark.gui


def _pixels(qimage) -> np.ndarray:
    """(H, W, 3) RGB of a QImage, copied (a view of constBits dies with the image)."""
    from PySide6.QtGui import QImage

    rgb = qimage.convertToFormat(QImage.Format.Format_RGB888)
    h, w, stride = rgb.height(), rgb.width(), rgb.bytesPerLine()
    return np.frombuffer(rgb.constBits(), np.uint8).reshape(h, stride)[:, :3 * w].reshape(h, w, 3).copy()


def test_the_pixmap_holds_the_image_pixels_after_the_array_is_gone(qtbot):
    view = FrameView()
    qtbot.addWidget(view)
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    expected = image[:, :, ::-1].copy()                         # what cv2.cvtColor BGR2RGB gives
    # Reference: a pixmap made from a QImage that owns a copy (the display's colour depth,
    # 16 bits under the test X server, applies to both).
    reference = _pixels(QPixmap.fromImage(bgr_to_qimage(image.copy())).toImage())
    view.set_image(image)
    image[:] = 0                                                # the view must not borrow it
    del image
    gc.collect()
    shown = _pixels(view._pixmap.pixmap().toImage())
    np.testing.assert_array_equal(shown, reference)
    assert np.abs(shown.astype(int) - expected).max() <= 8
    grey = rng.integers(0, 256, (30, 40), dtype=np.uint8)
    view.set_image(grey)
    shown = _pixels(view._pixmap.pixmap().toImage())[:, :, 1].astype(int)
    assert np.abs(shown - grey).max() <= 8
    np.testing.assert_array_equal(_pixels(bgr_to_qimage(expected[:, :, ::-1])), expected)
    with pytest.raises(ValueError, match="uint8"):
        view.set_image(np.zeros((4, 4, 3), np.float32))


def test_points_follow_each_set_and_hidden_rows_keep_their_index(qtbot):
    view = FrameView()
    qtbot.addWidget(view)
    view.set_image(np.zeros((100, 100, 3), np.uint8))
    xy = np.array([[10.0, 20.0], [np.nan, np.nan], [50.5, 60.25]])
    view.set_points(xy, colors=["#ff0000", "#00ff00", "#0000ff"], labels=["a", "b", "c"],
                    styles=["tracked", "manual", "candidate"])
    items = [i for i in view.scene().items() if isinstance(i, PointItem)]
    by_index = {i.index: i for i in items}
    assert by_index[0].isVisible() and not by_index[1].isVisible() and by_index[2].isVisible()
    assert (by_index[2].pos().x(), by_index[2].pos().y()) == (50.5, 60.25)
    assert by_index[2].style == "candidate" and by_index[2].label.text() == "c"
    # The same values again change nothing; new values are all taken.
    view.set_points(xy, colors=["#ff0000", "#00ff00", "#0000ff"], labels=["a", "b", "c"],
                    styles=["tracked", "manual", "candidate"])
    view.set_points(xy[::-1], colors=["#0000ff"] * 3, labels=["x", "", "z"],
                    styles=["missing", "interpolated", "manual"])
    assert (by_index[0].pos().x(), by_index[0].pos().y()) == (50.5, 60.25)
    assert not by_index[1].isVisible() and by_index[2].isVisible()
    assert by_index[0].style == "missing" and by_index[0].label.text() == "x"
    assert by_index[0].color.name() == "#0000ff"
    view.set_selected([2])
    assert by_index[2].selected and not by_index[0].selected and view.selected() == [2]
    view.set_points(xy[:1])                                      # fewer points: the rest hidden
    assert by_index[0].isVisible() and not by_index[2].isVisible()
    np.testing.assert_array_equal(view.points(), xy[:1])
