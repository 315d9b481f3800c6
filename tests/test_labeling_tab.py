"""The Labeling tab on a demo take: label a frame by clicking, undo/redo, save and reload,
fix a swap, and track with the corrected labels. References: the demo generator's truth
(2-D marker positions per camera, 3-D rig positions)."""
from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest
from PySide6.QtCore import Qt

from app.tabs import labeling as labeling_tab
from app.tabs.labeling import LabelingTab
from pipeline.formats.trajectories import read_c3d
from pipeline.tracking import labels_store as store

pytestmark = pytest.mark.gui


def _truth_2d(demo_study, take="take01", frame=0) -> dict[tuple[str, str], np.ndarray]:
    out = {}
    with open(demo_study / "truth" / "takes" / take / "points2d.csv", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            if int(row["frame"]) == frame and row["visible"] == "1":
                out[(row["camera"], row["marker"])] = np.array([float(row["x_px"]), float(row["y_px"])])
    return out


def _truth_rig(demo_study, marker, t_s: float, take="take01") -> np.ndarray:
    """True rig-frame position (mm) of ``marker`` at audio time ``t_s``, linearly interpolated
    between the video frames (frames.csv times) around it."""
    from pipeline.formats.recording import read_frames_csv

    times = read_frames_csv(demo_study / "recordings" / take / "frames.csv")[:, 0]
    rows = {}
    with open(demo_study / "truth" / "takes" / take / "positions.csv", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            if row["marker"] == marker and int(row["frame"]) < 4:
                rows[int(row["frame"])] = [float(row[k]) for k in ("rig_x_mm", "rig_y_mm", "rig_z_mm")]
    frames = sorted(rows)
    return np.array([np.interp(t_s, times[frames], [rows[f][i] for f in frames]) for i in range(3)])


@pytest.fixture
def study(demo_study, tmp_path):
    """A study holding take01 of the demo (videos linked, not copied) and no results."""
    folder = tmp_path / "study"
    take = folder / "recordings" / "take01"
    take.mkdir(parents=True)
    (folder / "study.toml").write_text('format = "facelab-study/1"\nname = "etiket"\n', encoding="utf-8")
    shutil.copy(demo_study / "markers.toml", folder / "markers.toml")
    shutil.copytree(demo_study / "rig", folder / "rig", ignore=shutil.ignore_patterns("board"))
    source = demo_study / "recordings" / "take01"
    for item in source.iterdir():
        if item.suffix in (".mkv", ".wav"):
            (take / item.name).symlink_to(item)
        else:
            shutil.copy(item, take / item.name)
    return folder


@pytest.fixture
def tab(qtbot, study, tab_context):
    tab_context.model.open_study(study)
    widget = LabelingTab(tab_context.context)
    qtbot.addWidget(widget)
    widget.resize(1400, 800)
    widget.show()
    yield widget
    assert not tab_context.errors


def _nearest(cands, xy) -> int:
    return int(np.argmin(np.linalg.norm(cands.xy_px - xy, axis=1)))


def test_a_frame_is_labeled_by_clicking_a_candidate_and_naming_it(qtbot, tab, study, demo_study,
                                                                  tmp_path):
    truth = _truth_2d(demo_study)
    labels = tab.labels
    assert labels is not None and tab.labels_file().is_file()       # automatic labels, saved
    names = labels.names
    # The automatic labels that were made sit on the true markers.
    for side, camera in enumerate(("left", "right")):
        for m, name in enumerate(names):
            if labels.labeled[side, m] and (camera, name) in truth:
                assert np.linalg.norm(labels.px[side, m] - truth[camera, name]) < 1.5, name
    m = names.index("lip_upper_mid")
    tab.select_markers([m])
    qtbot.keyClick(tab.table, Qt.Key.Key_Delete)                     # mark absent (keyboard)
    assert not tab.labels.labeled[:, m].any()
    tab.model.undo_stack.undo()
    assert tab.labels.labeled[:, m].all()
    tab.model.undo_stack.redo()
    assert not tab.labels.labeled[:, m].any()
    # Click the candidate under the true position in the left view, choose the name, Return.
    cands = tab.shown.candidates[0]
    k = _nearest(cands, truth["left", "lip_upper_mid"])
    view = tab.views[0]
    qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=view.view_position(k).toPoint())
    assert tab.selected_candidate == (0, k)
    tab.marker.setCurrentText("lip_upper_mid")
    tab.assign_selected()
    np.testing.assert_allclose(tab.labels.px[0, m], cands.xy_px[k])
    assert tab.labels.manual[0, m] and not tab.labels.labeled[1, m]
    # Saved as it happened: a fresh read of the file equals what the tab holds.
    saved = store.read_labels(tab.labels_file(), names=names)
    np.testing.assert_array_equal(saved.px, tab.labels.px)
    np.testing.assert_array_equal(saved.manual, tab.labels.manual)
    # Reopening the take (a new tab) shows the saved labels, not new automatic ones.
    again = LabelingTab(tab.context)
    qtbot.addWidget(again)
    np.testing.assert_array_equal(again.labels.px, tab.labels.px)
    tab.grab().save(str(tmp_path / "labeling.png"))


def test_a_swap_is_fixed_and_tracking_uses_the_corrected_labels(qtbot, tab, study, demo_study):
    truth = _truth_2d(demo_study)
    labels = tab.labels
    names = labels.names
    # Two markers of one colour labeled in both cameras: inject a label swap, then fix it.
    blue = [m for m, marker in enumerate(tab.layout_markers.markers)
            if marker.color == "blue" and labels.labeled[:, m].all()]
    a, b = blue[:2]
    before = labels.px.copy()
    tab.push(store.swap_edit(labels, a, b))
    np.testing.assert_array_equal(tab.labels.px[:, a], before[:, b])
    tab.select_markers([a, b])
    qtbot.keyClick(tab.table, Qt.Key.Key_S)                          # the fix, from the keyboard
    np.testing.assert_array_equal(tab.labels.px, before)
    # Relabel a marker the automatic labeling could not label (or, failing one, move one).
    missing = [m for m in range(len(names)) if not tab.labels.labeled[:, m].all()
               and all((c, names[m]) in truth for c in ("left", "right"))]
    m = missing[0] if missing else a
    for side, camera in enumerate(("left", "right")):
        k = _nearest(tab.shown.candidates[side], truth[camera, names[m]])
        tab.select_candidate(side, k)
        tab.marker.setCurrentIndex(m)
        tab.assign_selected()
    assert tab.labels.labeled[:, m].all() and tab.labels.manual[:, m].all()
    runner = tab.track()
    assert runner is not None and tab.last_tracking is not None
    raw = tab.last_tracking.paths["raw"]
    assert raw.is_file() and tab.last_tracking.paths["head"].is_file()
    trajectories = read_c3d(raw)
    frame = 1                                   # C3D frame 1 (t = 1/30 s): the first one after video frame 0
    t_s = frame / trajectories.rate_hz
    # The relabeled marker and the swapped pair came out right: each is where the truth has it.
    for marker in (m, a, b):
        j = list(trajectories.labels).index(names[marker])
        position = trajectories.positions_mm[frame, j]
        assert np.isfinite(position).all(), names[marker]
        assert np.linalg.norm(position - _truth_rig(demo_study, names[marker], t_s)) < 3.0   # mm


def _near_truth(labels, truth, tolerance_px=1.5) -> int:
    """How many labeled points sit on the true marker of their name (asserting none is off)."""
    count = 0
    for side, camera in enumerate(("left", "right")):
        for m, name in enumerate(labels.names):
            if labels.labeled[side, m] and (camera, name) in truth:
                assert np.linalg.norm(labels.px[side, m] - truth[camera, name]) < tolerance_px, name
                count += 1
    return count


FRAME = 40


def test_any_frame_shows_its_own_candidates_and_labels_and_is_edited_there(qtbot, tab, demo_study):
    first = tab.labels
    assert first.frame == 0 and tab.on_labeled_frame()
    tab.slider.setValue(FRAME)                                       # the slider (on release)
    assert tab.shown.frame == FRAME and tab.frame.value() == FRAME
    truth = _truth_2d(demo_study, frame=FRAME)
    start = _truth_2d(demo_study, frame=0)
    moved = [np.linalg.norm(p - start[key]) for key, p in truth.items() if key in start]
    assert max(moved) > 3.0                                          # the face moved since frame 0
    shown = tab.current_labels()
    assert shown.frame == FRAME and not tab.on_labeled_frame()
    assert _near_truth(shown, truth) >= 0.8 * len(truth)             # automatic labels of frame 40
    for side, camera in enumerate(("left", "right")):                # candidates of frame 40
        xy = tab.shown.candidates[side].xy_px
        for (cam, name), p in truth.items():
            if cam == camera:
                assert np.linalg.norm(xy - p, axis=1).min() < 1.5, (camera, name)
    assert "labels are on frame 0" in tab.status.text()
    # An edit on frame 40 makes it the labeled frame, starting from its automatic labels.
    m = next(i for i, name in enumerate(shown.names) if shown.labeled[:, i].all()
             and ("left", name) in truth and ("right", name) in truth)
    name = shown.names[m]
    tab.select_markers([m])
    qtbot.keyClick(tab.table, Qt.Key.Key_Delete)
    assert tab.labels.frame == FRAME and tab.on_labeled_frame()
    assert not tab.labels.labeled[:, m].any()
    others = [i for i in range(len(shown.names)) if i != m]
    np.testing.assert_array_equal(tab.labels.px[:, others], shown.px[:, others])
    saved = store.read_labels(tab.labels_file(), names=shown.names)
    assert saved.frame == FRAME and not saved.labeled[:, m].any()
    assert "labeled frame 40" in tab.labeled_note.text()
    # One undo gives back frame 0's labels, in the tab and in the file; redo frame 40's.
    tab.model.undo_stack.undo()
    assert tab.labels.frame == 0
    np.testing.assert_array_equal(tab.labels.px, first.px)
    assert store.read_labels(tab.labels_file()).frame == 0
    tab.model.undo_stack.redo()
    assert tab.labels.frame == FRAME and not tab.labels.labeled[:, m].any()
    # Give the marker back by clicking its candidate in each camera.
    for side, camera in enumerate(("left", "right")):
        cands = tab.shown.candidates[side]
        tab.select_candidate(side, _nearest(cands, truth[camera, name]))
        tab.marker.setCurrentText(name)
        tab.assign_selected()
    assert tab.labels.manual[:, m].all()
    assert _near_truth(tab.labels, truth) >= 0.8 * len(truth)
    # Other frames can be looked at without touching the labels; reopening shows frame 40.
    qtbot.keyClick(tab.table, Qt.Key.Key_PageDown)
    assert tab.shown.frame == FRAME + 10 and tab.labels.frame == FRAME
    again = LabelingTab(tab.context)
    qtbot.addWidget(again)
    assert again.shown.frame == FRAME and again.on_labeled_frame()
    np.testing.assert_array_equal(again.labels.px, tab.labels.px)


def _tracking_from_any_frame() -> bool:
    import inspect

    from pipeline.tracking import take_tracking
    return "start_frame" in inspect.signature(take_tracking.track_take).parameters


@pytest.mark.skipif(not _tracking_from_any_frame(),
                    reason="pipeline.tracking.take_tracking.track_take has no start_frame yet")
def test_tracking_starts_from_the_labeled_frame(qtbot, tab, demo_study, monkeypatch):
    from pipeline.tracking import take_tracking
    from pipeline.tracking.track_store import read_tracks

    calls = []
    real = take_tracking.track_take
    monkeypatch.setattr(labeling_tab, "track_take",       # the name the tab calls
                        lambda *a, **k: calls.append(k.get("start_frame")) or real(*a, **k))
    tab.show_frame(FRAME)
    tab.auto_label()                                                 # Ctrl+L: label frame 40
    assert tab.labels.frame == FRAME
    tab.track()
    assert calls == [FRAME] and tab.last_tracking is not None
    tracks = read_tracks(tab.out_dir() / "take01")
    names = list(tracks.names)
    for frame in (FRAME, FRAME + 20, 5):                             # at, after and before it
        truth = _truth_2d(demo_study, frame=frame)
        close = [np.linalg.norm(tracks.px[side, frame, names.index(name)] - p) < 1.5
                 for (camera, name), p in truth.items()
                 for side in [("left", "right").index(camera)]
                 if np.isfinite(tracks.px[side, frame, names.index(name)]).all()]
        assert len(close) >= 0.8 * len(truth) and all(close), frame
