"""Automatic labeling from the marker configuration, against the demo renderer's truth.

References: the renderer's exact sticker centres and visibility, the true head pose it drew,
``cv2.projectPoints`` of known 3-D points (stereo pairs) and analytic similarity transforms.
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.demo import head_surface
from pipeline.formats.markers import Marker
from pipeline.tracking.auto_labeling import LabelingParams, fit_similarity, label_markers, stereo_pairs
from pipeline.tracking.detection import Candidates, detect_candidates
from tests.fixtures.scenes import make_scene, seen_whole
from tests.fixtures.seed import SEED


@pytest.fixture(scope="module")
def scene():
    return make_scene(SEED + 23, 4)


def _label(scene, pair, layout=None):
    layout = scene.layout if layout is None else layout
    left = detect_candidates(pair.left, layout)
    right = detect_candidates(pair.right, layout)
    return label_markers(left, right, scene.calibration, layout), left, right


def _check_labels(labeling, pair, n_markers, *, whole):
    """Every label is nearer to its own sticker than to any other and within 1 px of it where
    the sticker is seen whole (``whole`` (2, M) bool), within its radius (4 px) otherwise (a
    partly hidden sticker); every sticker seen whole is labeled."""
    for camera, got in enumerate((labeling.left_px, labeling.right_px)):
        got = got[:n_markers]
        truth = pair.points_px[camera]
        labeled = np.isfinite(got).all(axis=1)
        dist = np.linalg.norm(got[labeled, None] - truth[None], axis=2)
        own = np.flatnonzero(labeled)
        assert (dist.argmin(axis=1) == own).all()
        d_own = dist[np.arange(len(own)), own]
        assert d_own[whole[camera, own]].max() < 1.0 and d_own.max() < 4.0
        assert (labeled | ~whole[camera]).all(), np.flatnonzero(whole[camera] & ~labeled)


def _rotation_deg(Ra, Rb) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(Ra @ Rb.T)[0])))


def test_every_marker_labeled_correctly_and_pose_found(scene, rng):
    for k, (R, t, markers) in enumerate(scene.poses):
        pair = scene.renderer.render(R, t, markers, rng=rng)
        labeling, _, _ = _label(scene, pair)
        whole = seen_whole(scene, k, pair)
        _check_labels(labeling, pair, len(scene.layout.markers), whole=whole)
        both = whole.all(axis=0)
        assert (labeling.confidence[both] > 0.5).all()
        assert not set(labeling.unlabeled) & {scene.layout.names[m] for m in np.flatnonzero(both)}
        assert set(labeling.unlabeled) >= {scene.layout.names[m]
                                           for m in np.flatnonzero(~pair.visible.all(axis=0))}
        # The head pose (an initial estimate for tracking): the renderer's, from 4 rigid markers.
        assert _rotation_deg(labeling.R_head, R) < 1.0
        assert np.linalg.norm(labeling.t_head_mm - t) < 2.0
        assert labeling.scale == pytest.approx(1.0, abs=0.01)
        assert labeling.residual_mm < 0.5
        assert np.nanmax(labeling.distance_mm) < 12.0


def test_occluded_marker_is_unlabeled_in_that_camera(scene, rng):
    R, t, markers = scene.poses[1]
    m = scene.layout.index("lip_upper_mid")
    X = R @ markers[m] + t
    on_ray = X * (1 - 80.0 / np.linalg.norm(X))              # 80 mm in front, left camera's ray
    pen = (on_ray - [0.0, 30.0, 0.0], on_ray + [0.0, 30.0, 0.0], 4.0)
    pair = scene.renderer.render(R, t, markers, occluders=(pen,), rng=np.random.default_rng(3))
    clear = scene.renderer.render(R, t, markers, rng=np.random.default_rng(3))   # same noise
    assert not pair.visible[0, m] and pair.visible[1, m]
    # Stickers the pen does not touch at all (identical pixels around them) must stay exact.
    whole = seen_whole(scene, 1, pair)
    for camera, (a, b) in enumerate(((pair.left, clear.left), (pair.right, clear.right))):
        changed = cv2.dilate((a != b).any(axis=2).astype(np.uint8), np.ones((17, 17), np.uint8))
        u, v = np.clip(np.rint(pair.points_px[camera]).astype(int), 0, [639, 479]).T
        whole[camera] &= changed[v, u] == 0
    assert whole.sum() > 25
    labeling, _, _ = _label(scene, pair)
    _check_labels(labeling, pair, len(scene.layout.markers), whole=whole)
    assert np.isnan(labeling.left_px[m]).all()
    assert "lip_upper_mid" in labeling.unlabeled
    assert labeling.labeled[1, m]                            # found in the camera that sees it
    assert 0 < labeling.confidence[m] <= LabelingParams().single_view_factor


def _with_extra_markers(layout, n=5):
    """The layout plus ``n`` markers where the face has no sticker (≥ 14 mm from any)."""
    rng = np.random.default_rng(SEED + 5)
    extra, neutral = [], layout.neutral_mm
    while len(extra) < n:
        x, y = rng.uniform(-55, 55), rng.uniform(-125, 20)
        z, _ = head_surface.front_surface(np.array([x]), np.array([y]))
        p = np.array([x, y, z[0]])
        taken = np.vstack([neutral] + [e.neutral_mm for e in extra])
        if np.isfinite(p).all() and np.linalg.norm(taken - p, axis=1).min() > 14:
            extra.append(Marker(f"extra_{len(extra)}", ("blue", "green")[len(extra) % 2], False,
                                "", p))
    return replace(layout, markers=layout.markers + tuple(extra))


def test_layout_with_markers_that_are_not_there(scene, rng):
    layout = _with_extra_markers(scene.layout)
    R, t, markers = scene.poses[2]
    pair = scene.renderer.render(R, t, markers, rng=rng)
    labeling, _, _ = _label(scene, pair, layout)
    n = len(scene.layout.markers)
    _check_labels(labeling, pair, n, whole=seen_whole(scene, 2, pair))
    assert not np.isfinite(labeling.left_px[n:]).any()
    assert not np.isfinite(labeling.right_px[n:]).any()
    assert {f"extra_{i}" for i in range(5)} <= set(labeling.unlabeled)
    assert (labeling.confidence[n:] == 0).all()


def test_stereo_pairs_triangulate_true_points(scene, rng):
    R, t, markers = scene.poses[0]
    X = markers @ R.T + t
    cal = scene.calibration
    colours = np.array([mk.color for mk in scene.layout.markers])
    uv = [cv2.projectPoints(X, np.zeros(3), np.zeros(3), cal.K1, cal.D1)[0].reshape(-1, 2),
          cv2.projectPoints(X, cv2.Rodrigues(cal.R)[0], cal.T_mm, cal.K2, cal.D2)[0].reshape(-1, 2)]
    order = rng.permutation(len(X))                          # the right list in another order
    left = Candidates(uv[0], colours, np.full(len(X), 50.0), np.full(len(X), 10.0))
    right = Candidates(uv[1][order], colours[order], np.full(len(X), 50.0), np.full(len(X), 10.0))
    pairs = stereo_pairs(left, right, cal)
    true = [(i, int(np.flatnonzero(order == i)[0])) for i in range(len(X))]
    found = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(pairs.left, pairs.right))}
    for i, j in true:
        assert (i, j) in found
        np.testing.assert_allclose(pairs.X_mm[found[(i, j)]], X[i], atol=1e-4)
    assert (pairs.color == colours[pairs.left]).all()


def test_fit_similarity_known_transform_and_reflection_guard(rng):
    A = rng.normal(0, 50, (12, 3))
    R = cv2.Rodrigues(rng.normal(0, 0.5, 3))[0]
    t, s = rng.normal(0, 100, 3), 1.07
    B = s * A @ R.T + t
    R_fit, t_fit, s_fit = fit_similarity(A, B, np.ones(12), scale_range=(0.5, 2.0))
    np.testing.assert_allclose(R_fit, R, atol=1e-10)
    np.testing.assert_allclose(t_fit, t, atol=1e-8)
    assert s_fit == pytest.approx(s, rel=1e-10)
    R_rigid, _, s_rigid = fit_similarity(A, B, np.ones(12))
    assert s_rigid == 1.0 and np.allclose(R_rigid, R, atol=1e-10)
    # Mirrored data: the best proper rotation, never a reflection.
    mirrored = A * [-1.0, 1.0, 1.0]
    R_m, _, _ = fit_similarity(A, mirrored, np.ones(12))
    assert np.linalg.det(R_m) == pytest.approx(1.0)


def test_nothing_seen_gives_all_unlabeled(scene):
    empty = Candidates.empty()
    labeling = label_markers(empty, empty, scene.calibration, scene.layout)
    assert labeling.unlabeled == scene.layout.names
    assert np.isnan(labeling.left_px).all() and np.isnan(labeling.R_head).all()
    assert (labeling.confidence == 0).all()


def test_bad_inputs_are_refused(scene):
    empty = Candidates.empty()
    with pytest.raises(FacelabError, match="left"):
        label_markers(np.zeros((3, 2)), empty, scene.calibration, scene.layout)
    red = Candidates(np.zeros((1, 2)), np.array(["red"]), np.ones(1), np.ones(1))
    with pytest.raises(FacelabError, match="red"):
        label_markers(empty, red, scene.calibration, scene.layout)
    with pytest.raises(FacelabError, match="calibration"):
        label_markers(empty, empty, None, scene.layout)
    assert LabelingParams().confidence_min > 0
