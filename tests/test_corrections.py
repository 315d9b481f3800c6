"""Corrections: exact inverses (property test), JSON round trip, log replay after a crash, retrack."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.tracking import corrections as C
from pipeline.tracking.track_store import SOURCES, Tracks2D
from tests.fixtures.tracks import N_FRAMES as N
from tests.fixtures.tracks import N_MARKERS as M
from tests.fixtures.tracks import make_tracks, truth_tracks


def same(a: Tracks2D, b: Tracks2D) -> bool:
    return (np.array_equal(a.px, b.px, equal_nan=True) and np.array_equal(a.score, b.score,
            equal_nan=True) and np.array_equal(a.source, b.source))


cameras = st.sampled_from([0, 1, None])
frames = st.lists(st.integers(0, N - 1), min_size=1, max_size=4, unique=True).map(tuple)
corrections = st.one_of(
    st.builds(C.MoveMarker, st.integers(0, 1), st.integers(0, N - 1), st.integers(0, M - 1),
              st.floats(0, 640), st.floats(0, 480)),
    st.builds(C.MarkMissing, cameras, frames, st.integers(0, M - 1)),
    st.builds(C.SwapLabels, cameras, frames, st.integers(0, 1), st.integers(2, M - 1)),
    st.builds(C.InterpolateGap, cameras, st.sampled_from([1, 3, 4]), st.just(1), st.just(2)))


@settings(max_examples=60, deadline=None)
@given(st.lists(corrections, min_size=1, max_size=5))
def test_inverse_restores_the_tracks_exactly(sequence):
    tracks = make_tracks()
    history = [tracks]
    inverses = []
    for c in sequence:
        try:
            tracks, inverse = C.apply(tracks, c)
        except FacelabError:          # refused (e.g. a gap end made missing before): no change
            continue
        history.append(tracks)
        inverses.append(inverse)
    for inverse, before in zip(reversed(inverses), reversed(history[:-1])):
        tracks, _ = C.apply(tracks, inverse)
        assert same(tracks, before)


@settings(max_examples=40, deadline=None)
@given(corrections)
def test_json_round_trip_gives_the_same_effect(c):
    tracks = make_tracks(1)
    again = C.from_json(json.loads(json.dumps(C.to_json(c), allow_nan=False)))
    _, inverse = C.apply(tracks, c)
    inverse_again = C.from_json(json.loads(json.dumps(C.to_json(inverse), allow_nan=False)))
    assert same(C.apply(tracks, again)[0], C.apply(tracks, c)[0])
    done = C.apply(tracks, c)[0]
    assert same(C.apply(done, inverse_again)[0], tracks)


def test_corrections_set_the_sources_and_values():
    tracks = make_tracks()
    moved, _ = C.apply(tracks, C.MoveMarker(1, 3, 4, 10.25, 20.5))
    assert moved.px[1, 3, 4].tolist() == [10.25, 20.5]
    assert SOURCES[moved.source[1, 3, 4]] == "manual"
    missing, _ = C.apply(tracks, C.MarkMissing(None, (7,), 1))
    assert np.isnan(missing.px[:, 7, 1]).all() and (missing.source[:, 7, 1] == 3).all()
    gap, _ = C.apply(tracks, C.InterpolateGap(0, 2, 4, 5))
    for axis in (0, 1):   # linear between frames 3 and 6, as np.interp
        expected = np.interp([4, 5], [3, 6], tracks.px[0, [3, 6], 2, axis])
        np.testing.assert_allclose(gap.px[0, 4:6, 2, axis], expected, rtol=1e-12)
    assert {SOURCES[s] for s in gap.source[0, 4:6, 2]} == {"interpolated"}
    swapped, _ = C.apply(tracks, C.SwapLabels(0, tuple(range(6, N)), 0, 3))
    np.testing.assert_array_equal(swapped.px[0, 6:, 0], tracks.px[0, 6:, 3])
    np.testing.assert_array_equal(swapped.px[0, 6:, 3], tracks.px[0, 6:, 0])
    np.testing.assert_array_equal(swapped.px[1], tracks.px[1])


def test_bad_corrections_are_refused_with_the_value():
    tracks = make_tracks()
    with pytest.raises(FacelabError, match="99"):
        C.apply(tracks, C.MoveMarker(0, 99, 0, 1.0, 1.0))
    broken = dataclasses.replace(tracks, px=tracks.px.copy())
    broken.px[0, 3, 2] = np.nan
    with pytest.raises(FacelabError, match="must both have a position"):
        C.apply(broken, C.InterpolateGap(0, 2, 4, 5))


def test_log_replay_after_a_crash_gives_the_same_state(tmp_path):
    base = make_tracks(2)
    stem = tmp_path / "take01"
    log, tracks, dropped = C.open_log(stem, base)
    assert same(tracks, base) and dropped == 0
    edits = [C.MoveMarker(0, 2, 1, 5.5, 6.5), C.MarkMissing(1, (3, 4), 2),
             C.SwapLabels(None, (8, 9, 10), 0, 4)]
    inverses = []
    for c in edits:
        tracks, inverse = C.apply(tracks, c)
        log.append(c)
        inverses.append(inverse)
    tracks, _ = C.apply(tracks, inverses[-1])          # an undo
    log.append(inverses[-1], action="undo")
    # a crash in the middle of the next write: half a line on disk
    line = json.dumps({"seq": 4, "action": "do", "correction": C.to_json(edits[0])})
    with open(C.log_path(stem), "a", encoding="utf-8") as handle:
        handle.write(line[: len(line) // 2])
    log2, replayed, dropped = C.open_log(stem, base)
    assert same(replayed, tracks)
    assert dropped == len(line) // 2 and log2.n_entries == 4
    log2.append(edits[0])                              # the log is usable again
    assert same(C.open_log(stem, base)[1], C.apply(tracks, edits[0])[0])


def test_a_log_for_other_tracks_is_refused(tmp_path):
    C.open_log(tmp_path / "t", make_tracks(0))
    with pytest.raises(FacelabError, match="tracked again"):
        C.open_log(tmp_path / "t", make_tracks(5))


@pytest.mark.parametrize("header, message", [
    ({"format": "facelab-corrections/2"}, "version 2"),
    ({"format": "facelab-labels/1"}, "facelab-labels file, not facelab-corrections"),
    (["not", "an", "object"], "has no format key"),
])
def test_a_log_of_another_format_is_refused_naming_the_file(tmp_path, header, message):
    path = C.log_path(tmp_path / "t")
    C.open_log(tmp_path / "t", make_tracks(0))
    first = json.loads(path.read_text(encoding="utf-8").splitlines()[0])
    assert first["format"] == "facelab-corrections/1" and first["names"] == list(make_tracks(0).names)
    path.write_text(json.dumps(header) + "\n", encoding="utf-8")
    with pytest.raises(FacelabError, match=message) as info:
        C.open_log(tmp_path / "t", make_tracks(0))
    assert info.value.path == str(path) and info.value.field == "format"


def test_retrack_follows_the_true_markers_and_rejoins(demo_study):
    """Re-tracking from a frame of true positions follows the truth (an independent reference)."""
    from pipeline.formats.markers import read_markers

    truth = truth_tracks(demo_study, "take01")
    layout = read_markers(demo_study / "markers.toml")
    result = C.retrack(truth, layout, from_frame=5, last_frame=30, agree_frames=0)
    assert result.samples.frames == tuple(range(6, 31)) and result.last_frame == 30
    new, inverse = C.apply(truth, result)
    both = np.isfinite(new.px[:, 6:31]).all(axis=3) & np.isfinite(truth.px[:, 6:31]).all(axis=3)
    assert both.mean() > 0.8                          # measured 0.88 (the tracker drops half-hidden ones)
    error = np.linalg.norm(new.px[:, 6:31] - truth.px[:, 6:31], axis=3)[both]
    assert np.median(error) < 0.5 and np.percentile(error, 95) < 1.5
    assert same(C.apply(new, inverse)[0], truth)
    early = C.retrack(new, layout, from_frame=5, last_frame=30, agree_frames=3, agree_px=1e-6)
    assert early.last_frame == 8                       # identical to what is there: stops at once
