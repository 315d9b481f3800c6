"""The Labeling tab on a demo take: label a frame by clicking, undo/redo, save and reload,
fix a swap, and track with the corrected labels. References: the demo generator's truth
(2-D marker positions per camera, 3-D rig positions)."""
from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest
from PySide6.QtCore import Qt

pytest.importorskip("pytestqt")

from app.jobs import JobRunner  # noqa: E402
from app.study_model import StudyModel  # noqa: E402
from app.tabs import TabContext  # noqa: E402
from app.tabs.labeling import LabelingTab  # noqa: E402
from pipeline import labels_store as store  # noqa: E402
from pipeline.formats.trajectories import read_c3d  # noqa: E402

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
def tab(qtbot, study, tmp_path):
    model = StudyModel(preferences_file=tmp_path / "prefs.toml")

    def run_job(fn, *args, title, on_success=None, **kwargs):
        runner = JobRunner(synchronous=True)
        runner.failed.connect(lambda message: pytest.fail(f"{title}: {message}"))
        if on_success is not None:
            runner.succeeded.connect(on_success)
        runner.start(fn, *args, title=title, **kwargs)
        return runner

    model.open_study(study)
    widget = LabelingTab(TabContext(model, run_job))
    qtbot.addWidget(widget)
    widget.resize(1400, 800)
    widget.show()
    return widget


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
