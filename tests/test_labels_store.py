"""First-frame labels a person set: edits and their inverses, the JSON file, the Labeling."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.tracking import labels_store as L

NAMES = ("a", "b", "c", "d")


def _labels(rng) -> L.FrameLabels:
    px = rng.uniform(0, 640, size=(2, 4, 2))
    px[1, 2] = np.nan                                  # c not seen by the right camera
    return L.FrameLabels(NAMES, px, rng.uniform(0.3, 1, 4), np.zeros((2, 4), bool), 0, "rec")


def _same(x: L.FrameLabels, y: L.FrameLabels) -> None:
    np.testing.assert_array_equal(x.px, y.px)          # NaN-aware exact equality
    np.testing.assert_array_equal(x.confidence, y.confidence)
    np.testing.assert_array_equal(x.manual, y.manual)


def test_assign_moves_a_marker_and_frees_the_candidate_it_took(rng):
    labels = _labels(rng)
    target = labels.px[0, 1].copy()                   # b's candidate in the left image
    edit = L.assign_edit(labels, 0, "a", target)
    new, inverse = L.apply_edit(labels, edit)
    np.testing.assert_array_equal(new.px[0, 0], target)
    assert not new.labeled[0, 1] and new.labeled[1, 1]  # b lost the candidate, left only
    assert new.manual[0, 0] and new.manual[0, 1] and new.confidence[0] == 1.0
    np.testing.assert_array_equal(new.px[1], labels.px[1])
    _same(L.apply_edit(new, inverse)[0], labels)


def test_swap_exchanges_two_markers_in_both_cameras_and_is_its_own_inverse(rng):
    labels = _labels(rng)
    new, inverse = L.apply_edit(labels, L.swap_edit(labels, "b", "c"))
    np.testing.assert_array_equal(new.px[:, 1], labels.px[:, 2])
    np.testing.assert_array_equal(new.px[:, 2], labels.px[:, 1])
    swapped_back, _ = L.apply_edit(new, L.swap_edit(new, "b", "c"))
    np.testing.assert_array_equal(swapped_back.px, labels.px)
    _same(L.apply_edit(new, inverse)[0], labels)


def test_absent_clears_a_marker(rng):
    labels = _labels(rng)
    new, inverse = L.apply_edit(labels, L.absent_edit(labels, "d"))
    assert not new.labeled[:, 3].any() and new.labeled[:, :3].sum() == labels.labeled[:, :3].sum()
    _same(L.apply_edit(new, inverse)[0], labels)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["assign", "swap", "absent"]), st.integers(0, 1),
                          st.integers(0, 3), st.integers(0, 3),
                          st.floats(0, 640), st.floats(0, 480)), min_size=1, max_size=8))
def test_any_sequence_of_edits_is_undone_by_its_inverses(steps):
    labels = _labels(np.random.default_rng(5))
    start, undo = labels, []
    for kind, camera, a, b, x, y in steps:
        if kind == "assign":
            edit = L.assign_edit(labels, camera, a, (x, y))
        elif kind == "swap":
            if a == b:
                continue
            edit = L.swap_edit(labels, a, b, cameras=(camera,))
        else:
            edit = L.absent_edit(labels, a)
        labels, inverse = L.apply_edit(labels, edit)
        undo.append(inverse)
    for inverse in reversed(undo):
        labels, _ = L.apply_edit(labels, inverse)
    _same(labels, start)


def test_replacing_the_labels_by_another_frames_is_undone_exactly(rng, tmp_path):
    labels = _labels(rng)
    other = L.FrameLabels(NAMES, rng.uniform(0, 640, (2, 4, 2)), np.full(4, 0.5),
                          np.zeros((2, 4), bool), 37, "rec")
    new, inverse = L.apply_edit(labels, L.ReplaceLabels(other, "label frame 37"))
    assert new is other and new.frame == 37 and inverse.text == "label frame 37"
    back, again = L.apply_edit(new, inverse)
    assert back.frame == 0
    np.testing.assert_array_equal(back.px, labels.px)
    assert again.labels is other
    path = tmp_path / "take.labels.json"                      # the file records the frame
    L.write_labels(new, path)
    assert json.loads(path.read_text(encoding="utf-8"))["frame"] == 37
    assert L.read_labels(path, names=NAMES).frame == 37
    with pytest.raises(FacelabError, match="markers"):
        L.apply_edit(labels, L.ReplaceLabels(L.empty_labels(("x", "y")), "wrong layout"))


def test_labels_round_trip_through_json(tmp_path, rng):
    labels, _ = L.apply_edit(_labels(rng), L.absent_edit(_labels(rng), "a", cameras=(0,)))
    path = L.labels_path(tmp_path / "results", "take01")
    L.write_labels(labels, path)
    assert path.name == "take01.labels.json"
    assert json.loads(path.read_text(encoding="utf-8"))["format"] == "facelab-labels/1"
    back = L.read_labels(path, names=NAMES)
    _same(back, labels)
    assert back.names == NAMES and back.frame == 0 and back.recording == "rec"


def test_read_refuses_foreign_files_with_the_reason(tmp_path, rng):
    path = tmp_path / "x.labels.json"
    L.write_labels(_labels(rng), path)
    with pytest.raises(FacelabError, match="layout has"):
        L.read_labels(path, names=("a", "b"))
    path.write_text(json.dumps({"format": "facelab-labels/2", "markers": []}), encoding="utf-8")
    with pytest.raises(FacelabError, match="facelab-labels/2"):
        L.read_labels(path)
    path.write_text("{", encoding="utf-8")
    with pytest.raises(FacelabError, match="JSON"):
        L.read_labels(path)
    with pytest.raises(FacelabError, match="labels file does not exist"):
        L.read_labels(tmp_path / "missing.json")


def test_read_accepts_a_newer_minor_version(tmp_path):
    path = tmp_path / "x.labels.json"
    doc = {"format": "facelab-labels/1.2", "recording": "rec", "frame": 3,
           "markers": [{"name": "a", "left": [1.0, 2.0], "right": None, "confidence": 0.5,
                        "manual": [True, False]}]}
    path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    back = L.read_labels(path)
    assert back.names == ("a",) and back.frame == 3 and back.manual.tolist() == [[True], [False]]
    np.testing.assert_array_equal(back.px[:, 0], [[1.0, 2.0], [np.nan, np.nan]])


def test_to_labeling_keeps_positions_and_names_the_unlabeled(rng):
    labels = _labels(rng)
    labeling = L.to_labeling(labels)
    np.testing.assert_array_equal(labeling.left_px, labels.px[0])
    np.testing.assert_array_equal(labeling.right_px, labels.px[1])
    assert labeling.unlabeled == ("c",)
    np.testing.assert_array_equal(labeling.labeled, labels.labeled)
    back = L.from_labeling(labeling, NAMES)
    np.testing.assert_array_equal(back.px, labels.px)
    later = L.to_labeling(replace(labels, frame=5))          # any frame: tracking starts there
    np.testing.assert_array_equal(later.left_px, labels.px[0])
