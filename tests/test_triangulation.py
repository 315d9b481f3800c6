"""Stereo triangulation: known answers, OpenCV references, the Cramér–Rao bound, rejections."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.demo.rig import true_rig
from pipeline.formats.calibration import StereoCalibration
from pipeline.tracking.triangulation import (
    METHODS,
    correct_matches,
    fundamental_matrix,
    triangulate,
    undistort_pixels,
)


def _ideal_rig() -> StereoCalibration:
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    return StereoCalibration(image_size=(640, 480), K1=K, D1=np.zeros(5), K2=K.copy(),
                             D2=np.zeros(5), R=np.eye(3), T_mm=np.array([-120.0, 0.0, 0.0]))


def _project(cal, X):
    """Distorted pixels of rig-frame points X (P, 3) in both cameras, by cv2.projectPoints."""
    left = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cal.K1, cal.D1)[0].reshape(-1, 2)
    right = cv2.projectPoints(X, cv2.Rodrigues(cal.R)[0], cal.T_mm, cal.K2, cal.D2)[0].reshape(-1, 2)
    return left, right


def _face_points(rng, n):
    """Points in the volume a face occupies in front of the demo rig, mm."""
    return np.column_stack([rng.uniform(20, 180, n), rng.uniform(-110, 110, n),
                            rng.uniform(520, 680, n)])


@pytest.mark.parametrize("method", METHODS)
def test_ideal_cameras_are_exact(method):
    cal = _ideal_rig()
    X = np.array([[0.0, 0.0, 600.0], [50.0, -30.0, 550.0], [-20.0, 40.0, 700.0]])
    # Pinhole by hand: u = f x / z + c; the right camera sits at +120 mm on x.
    left = 800.0 * X[:, :2] / X[:, 2:] + [320.0, 240.0]
    right = 800.0 * (X[:, :2] - [120.0, 0.0]) / X[:, 2:] + [320.0, 240.0]
    result = triangulate(cal, left[None], right[None], method=method)
    np.testing.assert_allclose(result.positions_mm[0], X, atol=1e-9)
    assert result.valid.all()
    np.testing.assert_allclose(result.reproj_px, 0.0, atol=1e-9)
    np.testing.assert_allclose(result.epipolar_px, 0.0, atol=1e-9)


def test_demo_rig_noiseless_round_trip_through_distortion(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 500)
    left, right = _project(cal, X)
    result = triangulate(cal, left.reshape(50, 10, 2), right.reshape(50, 10, 2))
    np.testing.assert_allclose(result.positions_mm.reshape(-1, 3), X, atol=1e-6)
    assert result.valid.all() and np.nanmax(result.reproj_px) < 1e-6


def _crlb_rms_mm(cal, X, sigma_px):
    """RMS 3-D error the Cramér–Rao bound predicts, from OpenCV's projection Jacobians.

    d(pixel)/d(point) is d(pixel)/d(tvec) (left: rvec = 0) and d(pixel)/d(tvec) · R (right).
    """
    rvec2 = cv2.Rodrigues(cal.R)[0]
    total = 0.0
    for x in X:
        J_l = cv2.projectPoints(x[None], np.zeros(3), np.zeros(3), cal.K1, cal.D1)[1][:, 3:6]
        J_r = cv2.projectPoints(x[None], rvec2, cal.T_mm, cal.K2, cal.D2)[1][:, 3:6] @ cal.R
        J = np.vstack([J_l, J_r])
        total += np.trace(np.linalg.inv(J.T @ J)) * sigma_px ** 2
    return float(np.sqrt(total / len(X)))


def test_noisy_demo_rig_meets_the_cramer_rao_bound(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 3000)
    left, right = _project(cal, X)
    sigma = 0.1
    noisy_l = left + rng.normal(0.0, sigma, left.shape)
    noisy_r = right + rng.normal(0.0, sigma, right.shape)
    bound = _crlb_rms_mm(cal, X[:300], sigma)
    rms = {}
    for method in METHODS:
        result = triangulate(cal, noisy_l[:, None], noisy_r[:, None], method=method)
        assert result.valid.all()
        rms[method] = float(np.sqrt(np.mean(np.sum((result.positions_mm[:, 0] - X) ** 2, 1))))
    # Measured (seed 20240229): about 0.55 mm for every method; the bound is the same.
    assert 0.9 * bound < rms["optimal"] < 1.1 * bound
    assert rms["optimal"] <= rms["dlt"] * 1.01 and rms["optimal"] <= rms["midpoint"] * 1.01
    assert rms["optimal"] < 0.7


def test_correct_matches_agrees_with_opencv(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 200)
    left, right = _project(cal, X)
    ul = undistort_pixels(left + rng.normal(0, 0.5, left.shape), cal.K1, cal.D1)
    ur = undistort_pixels(right + rng.normal(0, 0.5, right.shape), cal.K2, cal.D2)
    F = fundamental_matrix(cal)
    ours_l, ours_r = correct_matches(F, ul, ur)
    cv_l, cv_r = cv2.correctMatches(F, ul.reshape(1, -1, 2), ur.reshape(1, -1, 2))
    np.testing.assert_allclose(ours_l, cv_l.reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(ours_r, cv_r.reshape(-1, 2), atol=1e-6)


def test_undistortion_inverts_opencv_projection(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 100)
    left, _ = _project(cal, X)
    pinhole = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cal.K1, np.zeros(5))[0].reshape(-1, 2)
    np.testing.assert_allclose(undistort_pixels(left, cal.K1, cal.D1), pinhole, atol=1e-6)


def test_epipolar_distance_matches_the_projected_viewing_ray(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 20)
    left, right = _project(cal, X)
    offsets = rng.uniform(-5, 5, 20)
    # The epipolar line of a left point is the image of its viewing ray in the right camera:
    # project two points of the ray (pinhole, undistorted) and measure the perpendicular offset.
    ul = undistort_pixels(left, cal.K1, cal.D1)
    rays = np.column_stack([ul, np.ones(20)]) @ np.linalg.inv(cal.K1).T
    a = cv2.projectPoints(rays * 300.0, cv2.Rodrigues(cal.R)[0], cal.T_mm, cal.K2, None)[0].reshape(-1, 2)
    b = cv2.projectPoints(rays * 900.0, cv2.Rodrigues(cal.R)[0], cal.T_mm, cal.K2, None)[0].reshape(-1, 2)
    direction = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    normal = np.column_stack([-direction[:, 1], direction[:, 0]])
    ur = undistort_pixels(right, cal.K2, cal.D2) + offsets[:, None] * normal
    moved_right = cv2.projectPoints(
        np.column_stack([ur, np.ones(20)]) @ np.linalg.inv(cal.K2).T, np.zeros(3), np.zeros(3),
        cal.K2, cal.D2)[0].reshape(-1, 2)
    result = triangulate(cal, left[:, None], moved_right[:, None], max_epipolar_px=100.0,
                         max_reproj_px=100.0)
    np.testing.assert_allclose(result.epipolar_px[:, 0], np.abs(offsets), atol=1e-5)
    # The optimal method splits the epipolar error between the cameras: RMS reprojection = d / 2
    # in undistorted pixels; barrel distortion shrinks distances in the image by up to ~8 %.
    np.testing.assert_allclose(result.reproj_px[:, 0], np.abs(offsets) / 2, rtol=0.08, atol=1e-4)


def test_wrong_correspondence_is_rejected_not_placed(rng):
    cal = true_rig(rng)
    X = np.array([[40.0, -60.0, 600.0], [60.0, 30.0, 590.0], [20.0, 80.0, 610.0]])
    left, right = _project(cal, X)
    swapped = right[[1, 0, 2]]                         # markers 0 and 1 swapped in the right view
    result = triangulate(cal, left[None], swapped[None])
    assert result.valid[0].tolist() == [False, False, True]
    assert np.isnan(result.positions_mm[0, :2]).all()
    np.testing.assert_allclose(result.positions_mm[0, 2], X[2], atol=1e-6)
    assert (result.epipolar_px[0, :2] > 50).all()
    assert result.rejected[0].tolist() == [True, True, False]


def test_reprojection_threshold_rejects_on_its_own(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 2)
    left, right = _project(cal, X)
    right = right + np.array([[0.0, 0.0], [0.0, 4.0]])        # 4 px off the line: reproj ≈ 2 px
    result = triangulate(cal, left[None], right[None], max_epipolar_px=10.0)
    assert result.valid[0].tolist() == [True, False]
    assert 1.5 < result.reproj_px[0, 1] < 2.5
    loose = triangulate(cal, left[None], right[None], max_epipolar_px=10.0, max_reproj_px=3.0)
    assert loose.valid[0].all()


def test_missing_samples_and_points_behind_the_camera(rng):
    cal = _ideal_rig()
    left = np.array([[[320.0, 240.0], [np.nan, np.nan], [330.0, 240.0]]])
    right = np.array([[[160.0, 240.0], [300.0, 240.0], [350.0, 240.0]]])
    result = triangulate(cal, left, right)
    # Marker 0 at 600 mm; marker 1 unseen on the left; marker 2 has negative disparity (behind).
    np.testing.assert_allclose(result.positions_mm[0, 0], [0.0, 0.0, 600.0], atol=1e-9)
    assert result.valid[0].tolist() == [True, False, False]
    assert np.isnan(result.reproj_px[0, 1]) and np.isnan(result.epipolar_px[0, 1])
    assert np.isnan(result.positions_mm[0, 1:]).all()
    assert result.rejected[0].tolist() == [False, False, True]


def test_shapes_of_a_whole_take_and_empty_input(rng):
    cal = true_rig(rng)
    X = _face_points(rng, 300 * 33)
    left, right = _project(cal, X)
    result = triangulate(cal, left.reshape(300, 33, 2), right.reshape(300, 33, 2))
    assert result.positions_mm.shape == (300, 33, 3) and result.valid.shape == (300, 33)
    empty = triangulate(cal, np.full((4, 2, 2), np.nan), np.full((4, 2, 2), np.nan))
    assert empty.positions_mm.shape == (4, 2, 3) and not empty.valid.any()


@pytest.mark.parametrize("kwargs, match", [
    ({"right_px": np.zeros((2, 3, 2))}, "same"),
    ({"left_px": np.full((2, 2, 2), np.inf)}, "infinite"),
    ({"method": "magic"}, "method"),
    ({"max_epipolar_px": 0.0}, "threshold"),
])
def test_bad_input_is_refused(kwargs, match):
    args = {"left_px": np.zeros((2, 2, 2)), "right_px": np.zeros((2, 2, 2))}
    args.update(kwargs)
    with pytest.raises(FacelabError, match=match):
        triangulate(_ideal_rig(), **args)
