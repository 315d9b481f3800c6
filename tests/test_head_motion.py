"""The demo lab's head pose (pipeline/demo/head_motion.py)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.errors import FacelabError
from pipeline.demo.head_motion import HeadPose, base_pose, simulate_head_pose


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(4242)


def test_base_pose_faces_the_rig():
    r, t = base_pose(distance_mm=600.0, baseline_mm=120.0)
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0])
    np.testing.assert_allclose(r @ [0, 1, 0], [0, -1, 0])
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1])
    assert np.isclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(t, [60.0, 0.0, 600.0])
    # A nose tip 30 mm in front of the origin is 570 mm from the rig plane.
    assert np.isclose((r @ [0, 0, 30.0] + t)[2], 570.0)


def test_base_pose_is_centred_between_toed_in_cameras():
    """With a rig's calibration the head sits on the perpendicular bisector of the baseline,
    ``distance_mm`` from its middle, and faces both cameras at the same angle."""
    from pipeline.demo.rig import true_rig

    calibration = true_rig(np.random.default_rng(17))
    r, t = base_pose(distance_mm=600.0, calibration=calibration)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r), 1.0)
    centres = np.array([np.zeros(3), -calibration.R.T @ calibration.T_mm])
    to_cameras = centres - t
    distances = np.linalg.norm(to_cameras, axis=1)
    assert distances[0] == pytest.approx(distances[1], rel=1e-9)
    assert np.linalg.norm(t - centres.mean(axis=0)) == pytest.approx(600.0)
    # The face (head +z) looks at the middle of the baseline; head +x points left -> right camera.
    face = r @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(face, -(t - centres.mean(axis=0)) / 600.0, atol=1e-12)
    facing = np.degrees(np.arccos(to_cameras @ face / distances))
    assert facing[0] == pytest.approx(facing[1], abs=1e-9) and 9.0 < facing[0] < 10.0
    assert (r @ [1.0, 0.0, 0.0]) @ (centres[1] - centres[0]) > 0.99 * np.linalg.norm(centres[1])
    # The simulated pose carries that base and starts from it when still.
    pose = simulate_head_pose(np.arange(0, 1, 1 / 30), rng=np.random.default_rng(2),
                              amplitude=0.0, calibration=calibration)
    R, tr = pose.matrices()
    np.testing.assert_allclose(R, np.broadcast_to(r, R.shape), atol=1e-12)
    np.testing.assert_allclose(tr, np.broadcast_to(t, tr.shape), atol=1e-9)


def test_still_head_is_the_base_pose(rng):
    t = np.arange(0, 2, 1 / 30)
    pose = simulate_head_pose(t, rng=rng, amplitude=0.0)
    r, tr = pose.matrices()
    r0, t0 = base_pose()
    np.testing.assert_allclose(r, np.broadcast_to(r0, r.shape), atol=1e-12)
    np.testing.assert_allclose(tr, np.broadcast_to(t0, tr.shape), atol=1e-9)


def test_matrices_match_scipy_and_the_docstring(rng):
    t = np.arange(0, 5, 1 / 30)
    pose = simulate_head_pose(t, rng=rng)
    r, tr = pose.matrices()
    r0, _ = base_pose()
    k = 77
    expected = Rotation.from_rotvec(pose.rotvec[k]).as_matrix() @ r0
    np.testing.assert_allclose(r[k], expected, atol=1e-12)
    np.testing.assert_allclose(np.einsum("tij,tkj->tik", r, r), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-12)
    x_head = np.array([10.0, -50.0, 20.0])
    np.testing.assert_allclose(r[k] @ x_head + tr[k], expected @ x_head + pose.translation_mm[k])


def test_limits_and_smoothness_over_a_long_take(rng):
    t = np.arange(0, 120, 1 / 30)
    words = np.column_stack([np.arange(1, 119, 0.6), np.arange(1, 119, 0.6) + 0.4])
    emph = rng.uniform(0.8, 1.4, len(words))
    pose = simulate_head_pose(t, rng=rng, word_times=words, word_emphasis=emph)
    assert isinstance(pose, HeadPose) and pose.rotvec.shape == (t.size, 3)
    deg = np.rad2deg(pose.rotvec)
    assert np.abs(deg).max() <= 6.0 and np.abs(deg).max() > 0.5
    offset = pose.translation_mm - base_pose()[1]
    assert np.abs(offset).max() <= 15.0 and np.abs(offset).max() > 1.0
    # Smooth: frame-to-frame steps are small (a head, not a jittering point).
    assert np.abs(np.diff(deg, axis=0)).max() < 0.3
    assert np.abs(np.diff(offset, axis=0)).max() < 1.5
    # Mostly slow: most of the rotation variance is below 1 Hz.
    spec = np.abs(np.fft.rfft(deg - deg.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(t.size, 1 / 30)
    assert spec[f < 1.0].sum() / spec.sum() > 0.9


def test_emphasised_words_nod(rng):
    t = np.arange(0, 6, 1 / 30)
    words = np.array([[1.0, 1.4], [3.0, 3.4], [5.0, 5.4]])
    quiet = simulate_head_pose(t, rng=np.random.default_rng(1), word_times=words,
                               word_emphasis=[1.0, 1.0, 1.0])
    nod = simulate_head_pose(t, rng=np.random.default_rng(1), word_times=words,
                             word_emphasis=[1.0, 1.4, 1.0])
    diff = np.rad2deg(nod.rotvec[:, 0] - quiet.rotvec[:, 0])
    assert np.abs(diff[np.abs(t - 3.25) < 0.2]).max() > 1.0
    assert np.abs(diff[t < 2.0]).max() < 0.2


def test_seed_and_input_checks():
    t = np.arange(0, 3, 1 / 30)
    a = simulate_head_pose(t, rng=np.random.default_rng(3))
    b = simulate_head_pose(t, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a.rotvec, b.rotvec)
    np.testing.assert_array_equal(a.translation_mm, b.translation_mm)
    with pytest.raises(FacelabError, match="amplitude"):
        simulate_head_pose(t, rng=np.random.default_rng(0), amplitude=-1.0)
    with pytest.raises(FacelabError, match="word_emphasis"):
        simulate_head_pose(t, rng=np.random.default_rng(0), word_times=[[0.5, 1.0]],
                           word_emphasis=[1.0, 1.2])
