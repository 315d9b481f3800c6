"""Head-motion removal: Arun's rigid fit against scipy and analytic cases; removal on inline truth.

The truth is generated here, not read from a demo study: the layout's neutral positions, small
random displacements of the speech markers, and head poses from the demo lab's
``simulate_head_pose``, composed as ``X_rig = R X_head + t``.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.errors import FacelabError
from pipeline.demo.head_motion import simulate_head_pose
from pipeline.formats.markers import read_markers
from pipeline.tracking.head_motion_removal import (
    HEAD_POSE_HEADER,
    read_head_pose_csv,
    remove_head_motion,
    rigid_fit,
    write_head_pose_csv,
)
from resources import resource_path


@pytest.fixture(scope="module")
def layout():
    return read_markers(resource_path("markers.toml"))


def _angle(R_a, R_b):
    """Angle of R_a R_bᵀ, rad, per frame."""
    return Rotation.from_matrix(np.einsum("...ij,...kj->...ik", R_a, R_b)).magnitude()


def _truth(layout, rng, n_frames=300, *, extra_turn=None):
    """Head-frame positions (N, M, 3), head pose R (N, 3, 3), t (N, 3) and rig positions."""
    neutral = layout.neutral_mm - layout.neutral_mm[layout.rigid_indices].mean(axis=0)
    head = np.repeat(neutral[None], n_frames, axis=0)
    speech = layout.speech_indices
    head[1:, speech] += rng.normal(0.0, 1.5, (n_frames - 1, speech.size, 3))
    pose = simulate_head_pose(np.arange(n_frames) / 30.0, rng=rng)
    R, t = pose.matrices()
    if extra_turn is not None:                       # a head that does not face the rig squarely
        R = Rotation.from_rotvec(extra_turn).as_matrix() @ R
    rig = np.einsum("nij,nmj->nmi", R, head) + t[:, None]
    return head, R, t, rig


# ------------------------------------------------------------------------------- rigid_fit
def test_rigid_fit_recovers_a_random_motion(rng):
    reference = rng.normal(0.0, 40.0, (6, 3))
    R_true = Rotation.random(random_state=rng).as_matrix()
    t_true = rng.normal(0.0, 100.0, 3)
    R, t, rms = rigid_fit(reference, reference @ R_true.T + t_true)
    np.testing.assert_allclose(R, R_true, atol=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9)
    assert rms < 1e-9


def test_rigid_fit_batch_matches_frame_by_frame(rng):
    reference = rng.normal(0.0, 40.0, (5, 3))
    R_true = Rotation.random(20, random_state=rng).as_matrix()
    current = np.einsum("nij,kj->nki", R_true, reference) + rng.normal(0, 1.0, (20, 5, 3))
    R, t, rms = rigid_fit(reference, current)
    for f in range(20):
        R_f, t_f, rms_f = rigid_fit(reference, current[f])
        np.testing.assert_allclose(R[f], R_f, atol=1e-12)
        np.testing.assert_allclose(t[f], t_f, atol=1e-9)
        np.testing.assert_allclose(rms[f], rms_f, atol=1e-12)


def test_reflection_guard_on_coplanar_points(rng):
    naive_reflections = 0
    for _ in range(20):
        reference = np.column_stack([rng.normal(0.0, 30.0, (5, 2)), np.zeros(5)])
        R_true = Rotation.random(random_state=rng).as_matrix()
        current = reference @ R_true.T
        a, b = reference - reference.mean(0), current - current.mean(0)
        U, _, Vt = np.linalg.svd(a.T @ b)
        naive_reflections += np.linalg.det(Vt.T @ U.T) < 0      # Arun's plain SVD would fail
        R, _, rms = rigid_fit(reference, current)
        np.testing.assert_allclose(R, R_true, atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0) and rms < 1e-9
    assert naive_reflections > 0


def test_reflection_guard_gives_the_best_rotation_for_mirrored_noisy_points(rng):
    reference = rng.normal(0.0, 30.0, (6, 3))
    mirrored = reference * [1.0, 1.0, -1.0] + rng.normal(0.0, 2.0, (6, 3))
    R, t, rms = rigid_fit(reference, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)
    best, _ = Rotation.align_vectors(mirrored - mirrored.mean(0), reference - reference.mean(0))
    np.testing.assert_allclose(R, best.as_matrix(), atol=1e-9)
    expected = np.sqrt(np.mean(np.sum((reference @ R.T + t - mirrored) ** 2, 1)))
    assert rms == pytest.approx(expected)


def test_weights_match_scipy(rng):
    reference = rng.normal(0.0, 30.0, (7, 3))
    R_true = Rotation.random(random_state=rng).as_matrix()
    current = reference @ R_true.T + rng.normal(0.0, 1.0, (7, 3))
    w = rng.uniform(0.2, 2.0, 7)
    R, t, _ = rigid_fit(reference, current, weights=w)
    c_ref, c_cur = w @ reference / w.sum(), w @ current / w.sum()
    best, _ = Rotation.align_vectors(current - c_cur, reference - c_ref, weights=w)
    np.testing.assert_allclose(R, best.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(t, c_cur - R @ c_ref, atol=1e-9)


def test_missing_markers_are_ignored_and_too_few_give_nan(rng):
    reference = rng.normal(0.0, 30.0, (5, 3))
    R_true = Rotation.random(random_state=rng).as_matrix()
    current = reference @ R_true.T + [10.0, 20.0, 30.0] + rng.normal(0, 0.5, (5, 3))
    one_missing = current.copy()
    one_missing[2] = np.nan
    R, t, rms = rigid_fit(reference, one_missing)
    keep = [0, 1, 3, 4]
    R_rest, t_rest, rms_rest = rigid_fit(reference[keep], current[keep])
    np.testing.assert_allclose(R, R_rest, atol=1e-12)
    np.testing.assert_allclose(t, t_rest, atol=1e-9)
    assert rms == pytest.approx(rms_rest)
    two_left = current.copy()
    two_left[2:] = np.nan
    assert np.isnan(rigid_fit(reference, two_left)[0]).all()
    on_a_line = np.outer(np.arange(4.0), [1.0, 2.0, 3.0])
    assert np.isnan(rigid_fit(on_a_line, on_a_line + 5.0)[2])


def test_rigid_fit_refuses_bad_shapes():
    with pytest.raises(FacelabError, match="shapes"):
        rigid_fit(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(FacelabError, match="weights"):
        rigid_fit(np.zeros((4, 3)), np.zeros((4, 3)), weights=-np.ones(4))


# ------------------------------------------------------------------------ remove_head_motion
@pytest.mark.parametrize("extra_turn", [None, [0.05, 0.45, -0.1]])
def test_removal_recovers_the_truth_exactly(layout, rng, extra_turn):
    head, R, t, rig = _truth(layout, rng, extra_turn=extra_turn)
    result = remove_head_motion(rig, layout.rigid_indices, layout_neutral_mm=layout.neutral_mm)
    np.testing.assert_allclose(result.positions_head_mm, head, atol=1e-6)
    R_est, t_est = result.matrices()
    assert _angle(R_est, R).max() < 1e-6
    np.testing.assert_allclose(t_est, t, atol=1e-6)
    assert np.nanmax(result.residual_mm) < 1e-6
    # Eq. 1 itself: the rigid markers of frame f are R_f r_i + T_f with r_i from frame 0.
    R_eq1 = R_est @ np.swapaxes(R_est[:1], 1, 2)
    np.testing.assert_allclose(result.positions_head, result.positions_head_mm)
    assert np.allclose(np.linalg.det(R_eq1), 1.0)


def test_without_a_layout_a_face_looking_into_the_rig_is_assumed(layout, rng):
    head, R, t, rig = _truth(layout, rng, n_frames=60)
    # Undo frame 0's turn so the neutral frame faces the rig squarely (head axes = diag(1,-1,-1)).
    fix = np.diag([1.0, -1.0, -1.0]) @ R[0].T
    R = np.einsum("ij,njk->nik", fix, R)
    rig = np.einsum("nij,nmj->nmi", R, head) + t[:, None]
    result = remove_head_motion(rig, layout.rigid_indices)
    np.testing.assert_allclose(result.positions_head_mm, head, atol=1e-6)
    np.testing.assert_allclose(result.head_axes, np.diag([1.0, -1.0, -1.0]))


def test_missing_rigid_markers_are_worked_around(layout, rng):
    head, R, t, rig = _truth(layout, rng, n_frames=40)
    rigid = layout.rigid_indices
    rig = rig.copy()
    rig[5, rigid[0]] = np.nan                  # one rigid marker lost: fit on the others
    rig[9, rigid[:len(rigid) - 2]] = np.nan    # only two left: the frame has no pose
    result = remove_head_motion(rig, rigid, layout_neutral_mm=layout.neutral_mm)
    good = np.arange(40) != 9
    seen = np.isfinite(rig[good]).all(axis=2)
    np.testing.assert_allclose(result.positions_head_mm[good][seen], head[good][seen], atol=1e-6)
    assert np.isnan(result.positions_head_mm[9]).all() and np.isnan(result.rotvec[9]).all()
    assert np.isnan(result.positions_head_mm[5, rigid[0]]).all()


def test_a_rigid_marker_missing_in_the_neutral_frame(layout, rng):
    head, R, t, rig = _truth(layout, rng, n_frames=20)
    rigid = layout.rigid_indices
    rig = rig.copy()
    rig[0, rigid[-1]] = np.nan
    result = remove_head_motion(rig, rigid, layout_neutral_mm=layout.neutral_mm)
    # The origin is now the centroid of the rigid markers seen in the neutral frame.
    offset = head[0, rigid[:-1]].mean(axis=0)
    seen = np.isfinite(rig).all(axis=2)
    np.testing.assert_allclose(result.positions_head_mm[seen], (head - offset)[seen], atol=1e-6)
    assert _angle(result.matrices()[0], R).max() < 1e-6


def test_a_rigid_marker_tracked_wrongly_is_dropped(layout, rng):
    head, R, t, rig = _truth(layout, rng, n_frames=30)
    rig = rig.copy()
    rig[12, layout.rigid_indices[1]] += [6.0, -4.0, 3.0]       # a bad track on the forehead
    result = remove_head_motion(rig, layout.rigid_indices, layout_neutral_mm=layout.neutral_mm)
    speech = layout.speech_indices
    np.testing.assert_allclose(result.positions_head_mm[12, speech], head[12, speech], atol=1e-6)
    kept = remove_head_motion(rig, layout.rigid_indices, layout_neutral_mm=layout.neutral_mm,
                              max_marker_residual_mm=None)
    assert np.abs(kept.positions_head_mm[12, speech] - head[12, speech]).max() > 1.0


def _predicted_errors(layout, sigma):
    """First-order RMS rotation error (rad) and per-speech-marker head-frame RMS error (mm).

    With isotropic noise σ on the rigid markers (offsets a_i from their centroid), a frame's
    rotation error has covariance C = σ² (Σ |a_i|² I − a_i a_iᵀ)⁻¹ and its origin error σ²/K per
    axis. The neutral frame's own noise cancels to first order: it tilts the head axes fitted
    to the layout exactly as much as it tilts the reference the frames are fitted to. A marker
    at offset a gets σ² per axis of its own, σ²/K from the origin and |a|² tr C − aᵀ C a from the
    rotation.
    """
    neutral = layout.neutral_mm - layout.neutral_mm[layout.rigid_indices].mean(axis=0)
    a = neutral[layout.rigid_indices]
    C = sigma ** 2 * np.linalg.inv(sum(ai @ ai * np.eye(3) - np.outer(ai, ai) for ai in a))
    b = neutral[layout.speech_indices]
    mse = (3 * sigma ** 2 + 3 * sigma ** 2 / len(a)
           + np.einsum("mi,mi->m", b, b) * np.trace(C) - np.einsum("mi,ij,mj->m", b, C, b))
    return float(np.sqrt(np.trace(C))), float(np.sqrt(mse.mean()))


def test_noisy_removal_matches_the_first_order_prediction(layout, rng):
    """0.3 mm noise per coordinate on every rig point: the measured rotation and head-frame
    errors are the first-order prediction for the layout's rigid markers (with the first
    four-marker layout: 0.60° and 1.09 mm; a single frame's rotation cannot be fixed better)."""
    sigma = 0.3
    head, R, t, rig = _truth(layout, rng, n_frames=2000)
    noisy = rig + rng.normal(0.0, sigma, rig.shape)
    result = remove_head_motion(noisy, layout.rigid_indices, layout_neutral_mm=layout.neutral_mm)
    R_est, _ = result.matrices()
    rot_rms = float(np.sqrt(np.mean(_angle(R_est, R) ** 2)))
    speech = layout.speech_indices
    err = result.positions_head_mm[:, speech] - head[:, speech]
    pos_rms = float(np.sqrt(np.mean(np.sum(err ** 2, axis=2))))
    rot_pred, pos_pred = _predicted_errors(layout, sigma)
    assert 0.9 * rot_pred < rot_rms < 1.1 * rot_pred
    assert 0.9 * pos_pred < pos_rms < 1.1 * pos_pred
    # Residual of a 6-parameter fit of K points: σ² (3K − 6) / K per point from each frame's
    # noise, plus the non-rigid part of the neutral frame's noise (one draw, shared by all).
    k = len(layout.rigid_indices)
    _, _, reference_part = rigid_fit(rig[0, layout.rigid_indices], noisy[0, layout.rigid_indices])
    expected = np.sqrt(sigma ** 2 * (3 * k - 6) / k + reference_part ** 2)
    assert np.sqrt(np.nanmean(result.residual_mm ** 2)) == pytest.approx(expected, rel=0.05)


def test_removal_refuses_bad_input(layout, rng):
    _, _, _, rig = _truth(layout, rng, n_frames=5)
    with pytest.raises(FacelabError, match="rigid"):
        remove_head_motion(rig, [0, 1])
    with pytest.raises(FacelabError, match="neutral_frame"):
        remove_head_motion(rig, layout.rigid_indices, neutral_frame=5)
    hidden = rig.copy()
    hidden[0, layout.rigid_indices[:-2]] = np.nan
    with pytest.raises(FacelabError, match="reference"):
        remove_head_motion(hidden, layout.rigid_indices)
    with pytest.raises(FacelabError, match="layout"):
        remove_head_motion(rig, layout.rigid_indices, layout_neutral_mm=np.zeros((3, 3)))


def test_head_pose_csv_round_trip(layout, rng, tmp_path):
    _, _, _, rig = _truth(layout, rng, n_frames=20)
    rig[3, layout.rigid_indices[:-2]] = np.nan
    result = remove_head_motion(rig, layout.rigid_indices, layout_neutral_mm=layout.neutral_mm)
    path = tmp_path / "take.head_pose.csv"
    write_head_pose_csv(path, result)
    assert path.read_text(encoding="utf-8").splitlines()[0] == ",".join(HEAD_POSE_HEADER)
    rotvec, translation, residual = read_head_pose_csv(path)
    np.testing.assert_array_equal(rotvec, result.rotvec)
    np.testing.assert_array_equal(translation, result.translation_mm)
    np.testing.assert_array_equal(residual, result.residual_mm)
    assert np.isnan(rotvec[3]).all()
    assert [p.name for p in tmp_path.iterdir()] == ["take.head_pose.csv"]   # no temporary left


def test_head_pose_csv_reader_names_the_bad_line(tmp_path):
    path = tmp_path / "pose.csv"
    path.write_text(",".join(HEAD_POSE_HEADER) + "\n0,0,0,0,1,2,3,0.1\n2,0,0,0,1,2,3,0.1\n",
                    encoding="utf-8")
    with pytest.raises(FacelabError, match="line 3"):
        read_head_pose_csv(path)
    path.write_text(",".join(HEAD_POSE_HEADER) + "\n0,x,0,0,1,2,3,0.1\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="rvec_x"):
        read_head_pose_csv(path)


def test_pose_smoothing_keeps_head_motion_and_averages_noise(layout, rng):
    head, R, t, rig = _truth(layout, rng, n_frames=600)
    clean = remove_head_motion(rig, layout.rigid_indices, layout_neutral_mm=layout.neutral_mm,
                               smooth_frames=9)
    bias = np.degrees(np.sqrt(np.mean(_angle(clean.matrices()[0], R) ** 2)))
    assert bias < 0.04                     # the head's real motion (tremor aside) passes
    noisy = rig + rng.normal(0.0, 0.2, rig.shape)
    errors = {}
    for window in (0, 9):
        result = remove_head_motion(noisy, layout.rigid_indices, smooth_frames=window,
                                    layout_neutral_mm=layout.neutral_mm)
        errors[window] = float(np.sqrt(np.mean(_angle(result.matrices()[0], R) ** 2)))
    assert errors[9] < 0.6 * errors[0]
    with pytest.raises(FacelabError, match="smooth_frames"):
        remove_head_motion(rig, layout.rigid_indices, smooth_frames=4)
