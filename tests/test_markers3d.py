"""Markers3DView: the points drawn are the points given (rigidly moved, y and z flipped to
draw upright), rows with a NaN are hidden, colours and the selection follow, and in the 2-D
fallback the axes are fitted once per take, not every frame. Both the OpenGL path (under
Xvfb) and the fallback (forced) are checked, by reading back what the plot items hold."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtGui import QColor

import widgets.markers3d as markers3d
from widgets.markers3d import Markers3DView

UPRIGHT = np.array([1.0, -1.0, -1.0])     # documented: camera y down, z away → drawn upright


def _frame(rng, m=12):
    return np.column_stack([rng.uniform(-50, 50, m), rng.uniform(-40, 40, m),
                            600 + rng.uniform(-20, 20, m)])


def _colors(m):
    return [QColor.fromHsv(int(360 * i / m) % 360, 200, 230).name() for i in range(m)]


@pytest.fixture(params=["gl", "fallback"])
def view(request, qtbot, monkeypatch):
    if request.param == "fallback":
        monkeypatch.setattr(markers3d, "_gl_usable", lambda: (False, "forced by the test"))
    widget = Markers3DView()
    qtbot.addWidget(widget)
    widget.resize(400, 300)
    if request.param == "gl" and not widget.available:
        pytest.skip("no OpenGL on this Qt platform")
    return widget


def _drawn(view):
    """(N, 3) drawn points, (N, 4) RGBA colours and (N,) sizes, read back from the items."""
    if view.available:
        s = view.scatter
        return (np.asarray(s.pos, float), np.asarray(s.color, float).reshape(-1, 4),
                np.broadcast_to(np.asarray(s.size, float), len(s.pos)))
    front, side = view._flat
    fx, fy = front.getData()
    sz, sy = side.getData()
    np.testing.assert_array_equal(fy, sy)                  # both projections share drawn y
    rgba = np.array([b.color().getRgbF() for b in front.data["brush"]]).reshape(-1, 4)
    return np.column_stack([fx, fy, sz]), rgba, front.data["size"]


def _assert_same_shape(drawn, given):
    """Drawn = given flipped upright, up to one translation (the view's centre)."""
    expected = given * UPRIGHT
    np.testing.assert_allclose(drawn - drawn.mean(0), expected - expected.mean(0), atol=1e-3)


def test_points_drawn_equal_points_given(view, rng):
    given = _frame(rng)
    colors = _colors(len(given))
    view.set_points(given, colors=colors, selected=[2, 5])
    drawn, rgba, size = _drawn(view)
    assert drawn.shape == given.shape
    _assert_same_shape(drawn, given)
    want = np.array([QColor(c).getRgbF() for c in colors])
    np.testing.assert_allclose(rgba, want, atol=1 / 255)
    big = size > np.median(size)
    assert np.flatnonzero(big).tolist() == [2, 5]


def test_missing_points_hidden_and_later_frames_move_only_the_points(view, rng):
    first = _frame(rng)
    view.set_points(first, colors=_colors(len(first)))
    drawn0, _, _ = _drawn(view)
    for step in range(4):                                  # playback: the same take moves on
        frame = first + rng.normal(0, 2.0, first.shape)
        missing = rng.choice(len(frame), size=step + 1, replace=False)
        frame[missing, rng.integers(0, 3, len(missing))] = np.nan
        view.set_points(frame, colors=_colors(len(frame)))
        drawn, rgba, _ = _drawn(view)
        keep = np.isfinite(frame).all(axis=1)
        assert len(drawn) == keep.sum()
        # the centre stays that of the take's first frame: drawn − drawn0 = motion, flipped
        shift = (frame[keep] - first[keep]) * UPRIGHT
        np.testing.assert_allclose(drawn - drawn0[keep], shift, atol=1e-3)
        want = np.array([QColor(c).getRgbF() for c in _colors(len(frame))])[keep]
        np.testing.assert_allclose(rgba, want, atol=1 / 255)
    view.set_points(np.full((5, 3), np.nan))
    assert len(_drawn(view)[0]) == 0


def test_reset_centre_recentres_on_the_next_take(view, rng):
    view.set_points(_frame(rng))
    second = _frame(rng) + np.array([300.0, -200.0, 150.0])   # another take, elsewhere
    view.reset_centre()
    view.set_points(second)
    drawn, _, _ = _drawn(view)
    np.testing.assert_allclose(drawn.mean(0), 0.0, atol=1e-6)  # centred on it again
    _assert_same_shape(drawn, second)


def test_fallback_fits_axes_once_per_take(qtbot, monkeypatch, rng):
    monkeypatch.setattr(markers3d, "_gl_usable", lambda: (False, "forced by the test"))
    view = Markers3DView()
    qtbot.addWidget(view)
    assert not view.available and "forced by the test" in view.message.text()
    first = _frame(rng)
    view.set_points(first)
    plots = view._flat_plots
    ranges = [p.viewRange() for p in plots]
    for plot, scatter in zip(plots, view._flat):            # every point of the frame inside
        (x0, x1), (y0, y1) = plot.viewRange()
        x, y = scatter.getData()
        assert x0 <= x.min() and x.max() <= x1 and y0 <= y.min() and y.max() <= y1
    view.set_points(first + 10.0)                           # same take: the axes stay put
    assert [p.viewRange() for p in plots] == ranges
    view.reset_centre()
    view.set_points(first * 3.0)                            # a larger take: refitted
    assert all(np.ptp(p.viewRange()[0]) > np.ptp(r[0]) for p, r in zip(plots, ranges))
