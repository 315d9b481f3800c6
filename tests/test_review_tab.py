"""GUI test of the Tracking review tab on the demo study: drag, undo/redo, corrections, export."""
from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt

from app.tabs.review import ReviewTab
from pipeline.formats.trajectories import read_c3d
from pipeline.tracking import corrections as C
from pipeline.tracking.track_store import SOURCES, write_tracks
from tests.fixtures.tracks import truth_tracks

pytestmark = pytest.mark.gui


@pytest.fixture
def study(demo_study, tmp_path):
    """A copy of the demo study whose take01 has tracks (the true 2-D points)."""
    out = tmp_path / "study"
    shutil.copytree(demo_study, out, ignore=shutil.ignore_patterns("results", "corpus"))
    write_tracks(truth_tracks(out, "take01"), out / "results" / "tracking" / "take01")
    return out


@pytest.fixture
def tab(qtbot, study, tmp_path, tab_context):
    """The tab alone, with the study model and a synchronous job runner (errors collected)."""
    model, errors = tab_context.model, tab_context.errors

    tab = ReviewTab(tab_context.context)
    qtbot.addWidget(tab)
    tab.resize(1400, 860)
    tab.show()
    tab.activateWindow()
    qtbot.waitUntil(tab.isActiveWindow, timeout=5_000)
    model.open_study(study)
    qtbot.waitUntil(lambda: tab.editor is not None, timeout=10_000)
    tab.errors = errors
    return tab


def drag(qtbot, view, index: int, dx: int, dy: int) -> None:
    start = view.view_position(index).toPoint()
    port = view.viewport()
    qtbot.mousePress(port, Qt.MouseButton.LeftButton, pos=start)
    for step in (0.3, 0.6, 1.0):
        qtbot.mouseMove(port, pos=start + QPoint(int(dx * step), int(dy * step)))
    qtbot.mouseRelease(port, Qt.MouseButton.LeftButton, pos=start + QPoint(dx, dy))


def log_lines(tab) -> list[dict]:
    return [json.loads(line) for line in tab.editor.log.path.read_text().splitlines()[1:]]


def test_drag_is_one_undo_step_saved_at_once(qtbot, tab):
    stack = tab.model.undo_stack
    tab.show_frame(10)
    before = tab.tracks.px.copy()
    marker = int(np.flatnonzero(np.isfinite(before[0, 10]).all(axis=1))[0])
    view = tab.stereo.views[0]
    drag(qtbot, view, marker, 30, 15)
    assert stack.count() == 1
    moved = tab.tracks.px[0, 10, marker]
    scale = view.transform().m11()
    np.testing.assert_allclose(moved - before[0, 10, marker], [30 / scale, 15 / scale], atol=2 / scale)
    assert SOURCES[tab.tracks.source[0, 10, marker]] == "manual"
    assert [e["action"] for e in log_lines(tab)] == ["do"]
    stack.undo()
    assert np.array_equal(tab.tracks.px, before, equal_nan=True)
    stack.redo()
    np.testing.assert_array_equal(tab.tracks.px[0, 10, marker], moved)
    assert [e["action"] for e in log_lines(tab)] == ["do", "undo", "redo"]
    # a crash now: a fresh replay of the log gives the same state
    _, replayed, _ = C.open_log(tab.editor.stem, tab.editor.base)
    assert np.array_equal(replayed.px, tab.tracks.px, equal_nan=True)


def test_keyboard_corrections_retrack_and_export(qtbot, tab, study):
    stack = tab.model.undo_stack
    tab.stereo.views[0].setFocus()
    marker = 0
    tab.stereo.set_selected([marker])
    qtbot.keyClick(tab, Qt.Key.Key_Right)
    assert tab.frame == 1
    tab.show_frame(20)
    qtbot.keyClick(tab, Qt.Key.Key_M)                   # mark missing, left camera
    assert not np.isfinite(tab.tracks.px[0, 20, marker]).any()
    qtbot.keyClick(tab, Qt.Key.Key_I)                   # interpolate that one-frame gap
    expected = (tab.editor.base.px[0, 19, marker] + tab.editor.base.px[0, 21, marker]) / 2
    np.testing.assert_allclose(tab.tracks.px[0, 20, marker], expected, rtol=1e-12)
    assert SOURCES[tab.tracks.source[0, 20, marker]] == "interpolated"
    assert stack.count() == 2
    tab.show_frame(30)                                  # correct frame 30, then re-track from it
    tab.push(C.MoveMarker(0, 30, marker, *(tab.tracks.px[0, 30, marker] + 1.0)), "nudge")
    qtbot.keyClick(tab, Qt.Key.Key_R)
    assert stack.count() == 4 and "Re-track" in stack.text(3)
    qtbot.keyClick(tab, Qt.Key.Key_N)                   # jump to the worst suspect
    assert tab.frame == tab.suspects[0].frame
    qtbot.keyClick(tab, Qt.Key.Key_E, Qt.KeyboardModifier.ControlModifier)
    out = study / "results" / "tracking"
    trajectories = read_c3d(out / "take01.raw.c3d")
    with open(out / "take01.quality.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    name = tab.tracks.names[marker]
    manual = {int(r["frame"]) for r in rows if r["marker"] == name and r["source"] == "manual"}
    interpolated = {int(r["frame"]) for r in rows
                    if r["marker"] == name and r["source"] == "interpolated"}
    assert manual and interpolated                      # on the audio clock, near 30 and 20
    assert min(abs(f - 30) for f in manual) <= 1 and min(abs(f - 20) for f in interpolated) <= 1
    automatic = C.export(tab.editor.base, study / "automatic")        # the uncorrected tracks
    reference = read_c3d(automatic.paths["raw"])
    change = np.linalg.norm(trajectories.positions_mm[:, marker] - reference.positions_mm[:, marker],
                            axis=1)
    changed = set(np.flatnonzero(change > 0.01).tolist())
    assert changed and changed <= manual | interpolated | {f for f in range(16, 45)}
    others = np.delete(np.arange(len(tab.tracks.names)), marker)
    np.testing.assert_allclose(trajectories.positions_mm[:, others], reference.positions_mm[:, others],
                               atol=1e-3)
    assert tab.errors == []


def test_screenshot(qtbot, tab, study):
    tab.jump_to_suspect(0)
    qtbot.wait(50)
    assert tab.errors == []
    image = tab.grab()
    target = study / "review.png"
    assert image.save(str(target)) and target.stat().st_size > 10_000


def test_scrubbing_shows_the_exact_frame_in_any_order(qtbot, tab, study):
    """Frames reached through the timeline in any order (seeks, cache hits, prefetched
    neighbours) are the frames OpenCV decodes reading the video from the start."""
    import cv2

    from pipeline.formats.recording import read_recording

    recording = read_recording(study / "recordings" / "take01")
    reference = [[], []]
    for camera, path in enumerate((recording.left_path, recording.right_path)):
        capture = cv2.VideoCapture(str(path))
        for _ in range(50):
            reference[camera].append(capture.read()[1])
        capture.release()
    order = [int(f) for f in np.random.default_rng(9).permutation(50)[:12]] + [30, 29, 28, 31]
    for frame in order:
        tab.timeline.scrub_to(frame)
        qtbot.waitUntil(lambda frame=frame: tab.frame == frame, timeout=5_000)
        left, right = tab.frames.get(frame)
        np.testing.assert_array_equal(left, reference[0][frame], err_msg=f"left {frame}")
        np.testing.assert_array_equal(right, reference[1][frame], err_msg=f"right {frame}")
    # Once a frame is drawn its neighbours are decoded in the background, both directions.
    qtbot.waitUntil(lambda: tab.frames.is_cached(33) and tab.frames.is_cached(27), timeout=10_000)
    for frame in (27, 32, 33):
        np.testing.assert_array_equal(tab.frames.get(frame)[0], reference[0][frame])
    assert tab.errors == []
