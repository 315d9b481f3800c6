"""The demo rig: plausible truth, exact per-pixel rays, and a ChArUco calibration that recovers it."""
from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.demo import rig
from pipeline.demo.build import build_demo
from pipeline.demo.head_motion import base_pose
from tests.fixtures.seed import SEED


@pytest.fixture(scope="module")
def calibration():
    return rig.true_rig(np.random.default_rng(SEED))


@pytest.fixture(scope="module")
def views(calibration):
    return rig.render_board_views(calibration, n_views=20, rng=np.random.default_rng(SEED + 1))


def test_true_rig_is_plausible(calibration):
    assert calibration.image_size == (640, 480)
    for K, D in ((calibration.K1, calibration.D1), (calibration.K2, calibration.D2)):
        assert 800 <= K[0, 0] <= 850 and 800 <= K[1, 1] <= 850
        assert abs(K[0, 2] - 319.5) < 10 and abs(K[1, 2] - 239.5) < 10
        assert -0.25 <= D[0] <= -0.1 and abs(D[1]) < 0.2 and np.all(np.abs(D[2:4]) < 1e-3)
        assert D[4] == 0
    assert calibration.K1[0, 0] != calibration.K2[0, 0]
    np.testing.assert_allclose(calibration.R @ calibration.R.T, np.eye(3), atol=1e-12)
    assert 198 <= np.linalg.norm(calibration.T_mm) <= 202
    centre_right = -calibration.R.T @ calibration.T_mm          # in the left camera frame
    assert centre_right[0] > 0.97 * np.linalg.norm(centre_right)  # baseline along +x
    # Toe-in: the optical axes converge in front of the rig (8.5–10.5° each → 17–21° together).
    axis_right = calibration.R.T @ np.array([0.0, 0.0, 1.0])
    vergence = np.degrees(np.arccos(axis_right[2]))
    assert 17.0 <= vergence <= 21.0
    # The axes (nearly) cross about 600 mm in front of the middle of the baseline: closest
    # points of the lines s·(0, 0, 1) and c_r + u·a_r, by least squares.
    A = np.column_stack([[0.0, 0.0, 1.0], -axis_right])
    (s, u), *_ = np.linalg.lstsq(A, centre_right, rcond=None)
    p_left, p_right = np.array([0.0, 0.0, s]), centre_right + u * axis_right
    assert np.linalg.norm(p_left - p_right) < 5.0
    cross = 0.5 * (p_left + p_right) - 0.5 * centre_right
    assert 530 < np.linalg.norm(cross) < 680
    assert abs(cross @ centre_right) < 0.03 * np.linalg.norm(cross) * np.linalg.norm(centre_right)
    # The demo's head (base_pose) is seen by both cameras' rays at 15–25°, near both axes.
    head = base_pose(calibration=calibration)[1]
    to_left, to_right = -head, centre_right - head
    meet = np.degrees(np.arccos(to_left @ to_right / np.linalg.norm(to_left)
                                / np.linalg.norm(to_right)))
    assert 15.0 <= meet <= 25.0
    for centre, axis in ((np.zeros(3), np.array([0.0, 0.0, 1.0])), (centre_right, axis_right)):
        off_axis = np.degrees(np.arccos((head - centre) @ axis / np.linalg.norm(head - centre)))
        assert off_axis < 1.5
    other = rig.true_rig(np.random.default_rng(SEED + 7))
    assert not np.allclose(other.K1, calibration.K1)


def test_rig_body_frame_is_centred_between_the_cameras(calibration):
    R_body, origin = rig.rig_body_frame(calibration)
    np.testing.assert_allclose(R_body.T @ R_body, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R_body), 1.0)
    centres = np.array([np.zeros(3), -calibration.R.T @ calibration.T_mm])
    body = (centres - origin) @ R_body                           # camera centres, body frame
    half = 0.5 * np.linalg.norm(calibration.T_mm)
    np.testing.assert_allclose(body, [[-half, 0, 0], [half, 0, 0]], atol=1e-9)
    # z: forward, between the two optical axes (each toed in by 8.5–10.5°); y still down.
    axes = np.array([[0.0, 0.0, 1.0], calibration.R.T @ np.array([0.0, 0.0, 1.0])])
    angles = np.degrees(np.arccos(axes @ R_body[:, 2]))
    vergence = np.degrees(np.arccos(axes[0] @ axes[1]))
    assert np.all((8.0 < angles) & (angles < 11.0)) and abs(angles.sum() - vergence) < 0.2
    assert R_body[1, 1] > 0.99


def test_pixel_rays_invert_projection(calibration):
    rays = rig.pixel_rays(calibration.K1, calibration.D1, (640, 480), supersample=2)
    assert rays.shape == (960, 1280, 2)
    pick = np.random.default_rng(SEED).integers(0, [960, 1280], size=(500, 2))
    pts = np.concatenate([rays[pick[:, 0], pick[:, 1]], np.ones((500, 1))], axis=1)
    px = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), calibration.K1, calibration.D1)[0]
    expected = (pick[:, ::-1] + 0.5) / 2 - 0.5                    # sub-sample positions, px
    np.testing.assert_allclose(px.reshape(-1, 2), expected, atol=1e-6)


def test_board_spec_round_trip(tmp_path):
    spec = rig.board_spec()
    board = spec.opencv_board()
    assert board.getChessboardSize() == (7, 5)
    assert spec.description() == "charuco 7x5 30mm DICT_5X5_100"
    path = tmp_path / "board.toml"
    rig.write_board_spec(path)
    table = tomllib.loads(path.read_text(encoding="utf-8"))
    assert table == {"format": "facelab-board/1", "kind": "charuco", "squares_x": 7,
                     "squares_y": 5, "square_mm": 30.0, "marker_mm": 22.0,
                     "dictionary": "DICT_5X5_100"}
    assert [p.name for p in tmp_path.iterdir()] == ["board.toml"]    # no temporary left over


def _detect(views, board):
    detector = cv2.aruco.CharucoDetector(board)
    found = []
    for left, right, _pose in views:
        per_camera = []
        for image in (left, right):
            assert image.shape == (480, 640, 3) and image.dtype == np.uint8
            corners, ids, _, _ = detector.detectBoard(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
            per_camera.append((corners.reshape(-1, 2), ids.ravel()))
        found.append(per_camera)
    return found


def test_rendered_corners_match_true_projection(calibration, views):
    """The rendering is exact: detected corners lie where the true pose projects them."""
    board = rig.board_spec().opencv_board()
    found = _detect(views, board)
    intrinsics = [(calibration.K1, calibration.D1), (calibration.K2, calibration.D2)]
    errors = []
    for (_, _, (R_b, t_b)), per_camera in zip(views, found):
        for (K, D), (R_c, t_c), (corners, ids) in zip(intrinsics, rig.camera_poses(calibration),
                                                      per_camera):
            assert len(ids) == 24                                   # the whole board in view
            obj = board.getChessboardCorners()[ids]
            cam = (obj @ R_b.T + t_b) @ R_c.T + t_c
            px = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), K, D)[0].reshape(-1, 2)
            errors.append(np.linalg.norm(px - corners, axis=1))
    errors = np.concatenate(errors)
    assert np.sqrt(np.mean(errors ** 2)) < 0.15 and errors.max() < 0.6


def test_calibration_recovers_the_rig(calibration, views):
    board = rig.board_spec().opencv_board()
    found = _detect(views, board)
    estimates = []
    for c in range(2):
        obj, img = [], []
        for per_camera in found:
            corners, ids = per_camera[c]
            o, i = board.matchImagePoints(corners, ids)
            obj.append(o.reshape(-1, 3).astype(np.float32))
            img.append(i.reshape(-1, 2).astype(np.float32))
        rms, K, D, _, _ = cv2.calibrateCamera(obj, img, (640, 480), None, None)
        assert rms <= 0.3
        estimates.append((K, D))
    for (K, _), K_true in zip(estimates, (calibration.K1, calibration.K2)):
        np.testing.assert_allclose([K[0, 0], K[1, 1]], [K_true[0, 0], K_true[1, 1]], rtol=0.01)
    obj, left, right = [], [], []
    for (cl, il), (cr, ir) in found:
        common = np.intersect1d(il, ir)
        obj.append(board.getChessboardCorners()[common].astype(np.float32))
        left.append(cl[[list(il).index(k) for k in common]].astype(np.float32))
        right.append(cr[[list(ir).index(k) for k in common]].astype(np.float32))
    rms, *_, R, T, _, _ = cv2.stereoCalibrate(
        obj, left, right, estimates[0][0], estimates[0][1], estimates[1][0], estimates[1][1],
        (640, 480), flags=cv2.CALIB_FIX_INTRINSIC)
    assert rms <= 0.3
    baseline = np.linalg.norm(calibration.T_mm)
    assert abs(np.linalg.norm(T) - baseline) <= 0.005 * baseline
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(R @ calibration.R.T)[0]))
    assert angle < 0.25                                           # degrees


def test_bumblebee_preset_is_the_papers_parallel_120_mm_camera():
    for k in range(5):
        cal = rig.true_rig(np.random.default_rng([SEED, k]), "bumblebee")
        assert cal.image_size == (640, 480)
        assert 119.5 <= np.linalg.norm(cal.T_mm) <= 120.6
        angle_deg = np.degrees(np.linalg.norm(cv2.Rodrigues(cal.R)[0]))
        assert angle_deg < 0.3                                   # parallel axes
        centre_right = -cal.R.T @ cal.T_mm                      # right camera in the left frame
        assert centre_right[0] > 119.0 and abs(centre_right[1]) < 1.5 and abs(centre_right[2]) < 1.5
        for K in (cal.K1, cal.K2):
            assert 855 <= K[0, 0] <= 885 and 855 <= K[1, 1] <= 885


def test_an_unknown_rig_preset_is_refused_naming_the_field():
    with pytest.raises(FacelabError, match="'fisheye'; expected one of bumblebee, converging, wide, "
                                           "random") as info:
        rig.true_rig(np.random.default_rng(SEED), "fisheye")
    assert info.value.field == "rig"
    with pytest.raises(FacelabError) as info:
        build_demo("/nonexistent-never-created", rig="fisheye")
    assert info.value.field == "rig.preset"
    assert not Path("/nonexistent-never-created").exists()


def test_wide_preset_is_a_converging_1280x720_pair_250_mm_apart():
    for k in range(4):
        cal = rig.true_rig(np.random.default_rng([SEED, k]), "wide")
        assert cal.image_size == (1280, 720)
        assert 247.0 <= np.linalg.norm(cal.T_mm) <= 253.0
        vergence = np.degrees(np.linalg.norm(cv2.Rodrigues(cal.R)[0]))
        # both axes aimed at a point 760-840 mm away: 2 * atan(125 / 800) ~ 17.8 degrees
        assert 15.5 <= vergence <= 20.0
        assert rig.rig_head_distance_mm("wide", cal) == 800.0


def test_random_rigs_keep_to_their_ranges_and_seat_the_face_inside_both_pictures():
    ranges = rig.RigRanges()
    seen = set()
    for k in range(12):
        cal = rig.true_rig(np.random.default_rng([SEED, 50, k]), "random", ranges=ranges)
        seen.add(cal.image_size)
        baseline = np.linalg.norm(cal.T_mm)
        assert ranges.baseline_mm[0] - 1 <= baseline <= ranges.baseline_mm[1] + 1
        assert 0.98 * ranges.focal_px[0] <= cal.K1[0, 0] <= 1.02 * ranges.focal_px[1]
        assert ranges.k1[0] - 0.03 <= cal.D1[0] <= 0.0
        # the face's extent at the chosen distance projects inside both images (the head is
        # centred where the rig looks: pipeline.demo.head_motion.base_pose)
        distance = rig.rig_head_distance_mm("random", cal)
        R_body, origin = rig.rig_body_frame(cal)
        hx, hy = rig.FACE_HALF_EXTENT_MM
        corners = np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        points = origin + distance * R_body[:, 2] + corners @ R_body.T
        w, h = cal.image_size
        for (K, D), (R, t) in zip(((cal.K1, cal.D1), (cal.K2, cal.D2)), rig.camera_poses(cal)):
            px = cv2.projectPoints(points @ R.T + t, np.zeros(3), np.zeros(3), K, D)[0].reshape(-1, 2)
            assert (px[:, 0] > -0.02 * w).all() and (px[:, 0] < 1.02 * w).all(), (k, px)
            assert (px[:, 1] > -0.02 * h).all() and (px[:, 1] < 1.02 * h).all(), (k, px)
    assert seen == set(rig.RESOLUTIONS)


def test_the_board_can_be_placed_in_front_of_every_kind_of_rig():
    """A long lens or a wide baseline sees the whole board only further away than 400-800 mm."""
    for preset, k in (("wide", 0), ("random", 1), ("random", 2), ("random", 3)):
        cal = rig.true_rig(np.random.default_rng([SEED, 70, k]), preset)
        near, far = rig.board_distance_mm(preset, cal)
        assert near < rig.rig_head_distance_mm(preset, cal) < far
        (left, right, (R_b, t_b)), = rig.render_board_views(
            cal, n_views=1, rng=np.random.default_rng(k), distance_mm=(near, far))
        assert left.shape == (cal.image_size[1], cal.image_size[0], 3) and right.shape == left.shape
        R_body, origin = rig.rig_body_frame(cal)
        assert near - 200 <= (t_b - origin) @ R_body[:, 2] <= far + 200
    assert rig.board_distance_mm("bumblebee", None) == (400.0, 800.0)
