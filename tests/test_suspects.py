"""Suspect samples: the demo's occlusions, injected label swaps, jumps and low scores."""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.formats.markers import read_markers
from pipeline.tracking import corrections as C
from pipeline.tracking.suspects import find_suspects
from tests.fixtures.tracks import make_tracks, truth_tracks


def test_finds_the_markers_the_pen_hides_in_take02(demo_study):
    truth = truth_tracks(demo_study, "take02")
    hidden = {(c, m) for c, _, m in zip(*np.nonzero(~np.isfinite(truth.px).all(axis=3)))}
    assert hidden, "the demo's take02 should hide some markers"
    suspects = find_suspects(truth)
    found = {(s.camera, s.marker) for s in suspects if s.kind == "missing"}
    assert hidden <= found
    gaps = [s for s in suspects if s.kind == "missing"]
    for s in gaps:   # each run is reported at its first frame with its true extent
        assert not np.isfinite(truth.px[s.camera, s.frame:s.last_frame + 1, s.marker]).any()


def test_an_injected_label_swap_ranks_near_the_top(demo_study, rng):
    truth = truth_tracks(demo_study, "take01")
    layout = read_markers(demo_study / "markers.toml")
    colors = [m.color for m in layout.markers]
    for _ in range(3):
        a = int(rng.integers(len(colors)))
        partners = [b for b in range(len(colors)) if b != a and colors[b] == colors[a]
                    and np.isfinite(truth.px[0, :, [a, b]]).all()]
        if partners:
            break
    b = int(rng.choice(partners))
    k = int(rng.integers(10, truth.n_frames - 10))
    swapped, _ = C.apply(truth, C.SwapLabels(0, tuple(range(k, truth.n_frames)), a, b))
    suspects = find_suspects(swapped, colors=colors)
    rank = next(i for i, s in enumerate(suspects)
                if s.kind == "swap" and s.frame == k and {s.marker, s.other} == {a, b})
    assert rank < 10, (rank, suspects[:10])
    assert not [s for s in find_suspects(truth, colors=colors) if s.kind == "swap"]


def test_jumps_low_scores_and_reprojection_are_found_and_sorted(rng):
    tracks = make_tracks(3)
    n, m = tracks.n_frames, tracks.px.shape[2]
    smooth = np.cumsum(rng.normal(0, 0.3, (2, n, m, 2)), axis=1) + 100 + 40 * np.arange(m)[:, None]
    px = smooth.copy()
    px[1, 6:, 2] += 25.0                               # a jump of 25 px in frame 6, right camera
    score = np.full((2, n, m), 0.95)
    score[0, 3, 4] = 0.2
    source = np.zeros((2, n, m), np.uint8)
    tracks = dataclasses.replace(tracks, px=px, score=score, source=source)
    reproj = np.full((n, m), 0.3)
    reproj[8, 1] = 6.0
    suspects = find_suspects(tracks, reproj_px=reproj, colors=None)
    kinds = {(s.kind, s.frame, s.marker, s.camera) for s in suspects}
    assert ("jump", 6, 2, 1) in kinds
    assert ("low_score", 3, 4, 0) in kinds
    assert ("reprojection", 8, 1, -1) in kinds
    assert len(suspects) <= 5                          # no false alarms on smooth motion
    badness = [s.badness for s in suspects]
    assert badness == sorted(badness, reverse=True)
