"""Stereo calibration: accuracy against the demo rig's truth, the quality gate, bad input, the CLI.

The references are independent of the code under test: the true rig of
:func:`pipeline.demo.rig.true_rig` (board views rendered exactly through its intrinsics and
distortion), and, for the plain chessboard, views rendered here by ray casting every pixel's
exact viewing ray (:func:`pipeline.demo.rig.pixel_rays`) onto an analytic chessboard plane.
"""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from app.cli import main as cli_main
from pipeline.capture import stereo_calibration as C
from pipeline.core.errors import CancelledError, FacelabError
from pipeline.demo import rig
from pipeline.formats.calibration import read_calibration
from tests.fixtures.seed import SEED

N_VIEWS = 12


def _errors(estimate, truth) -> dict[str, float]:
    """Relative baseline and focal errors, and the rotation error in degrees."""
    focal = [estimate.K1[0, 0] / truth.K1[0, 0], estimate.K1[1, 1] / truth.K1[1, 1],
             estimate.K2[0, 0] / truth.K2[0, 0], estimate.K2[1, 1] / truth.K2[1, 1]]
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(estimate.R @ truth.R.T)[0]))
    return {"baseline": abs(estimate.baseline_mm / truth.baseline_mm - 1),
            "focal": float(np.max(np.abs(np.array(focal) - 1))), "angle_deg": float(angle)}


def _write_views(folder, pairs, *, board_toml=True):
    folder.mkdir(parents=True, exist_ok=True)
    for k, (left, right) in enumerate(pairs):
        assert cv2.imwrite(str(folder / f"left_{k:03d}.png"), left)
        assert cv2.imwrite(str(folder / f"right_{k:03d}.png"), right)
    if board_toml:
        rig.write_board_spec(folder / "board.toml")
    return folder


@pytest.fixture(scope="module")
def truth():
    return rig.true_rig(np.random.default_rng([SEED, 31]))


@pytest.fixture(scope="module")
def charuco_views(truth):
    views = rig.render_board_views(truth, n_views=N_VIEWS, rng=np.random.default_rng([SEED, 32]))
    return [(left, right) for left, right, _ in views], [pose for _, _, pose in views]


@pytest.fixture(scope="module")
def charuco_dir(charuco_views, tmp_path_factory):
    return _write_views(tmp_path_factory.mktemp("board"), charuco_views[0])


@pytest.fixture
def views_copy(charuco_dir, tmp_path):
    return shutil.copytree(charuco_dir, tmp_path / "board")


# ----------------------------------------------------------------------------- accuracy
def test_charuco_folder_recovers_the_true_rig(charuco_dir, truth, tmp_path):
    result = C.calibrate_stereo(charuco_dir)
    report = json.loads(C.write_report(result, tmp_path / "report.json").read_text(encoding="utf-8"))
    assert report == result.report() and report["format"] == "facelab-calibration-report/1"
    cal = result.calibration
    err = _errors(cal, truth)
    assert err["baseline"] <= 0.005 and err["focal"] <= 0.01 and err["angle_deg"] < 0.2
    assert cal.rms_px <= 0.3
    assert cal.board == rig.board_spec().description()
    assert result.views.names == tuple(f"{k:03d}" for k in range(N_VIEWS))
    assert result.views.rms_px.shape == (N_VIEWS, 3) and np.all(result.views.rms_px <= 0.3)
    assert np.all(result.views.n_corners == 24) and result.skipped == () and result.warnings == ()
    # The overall stereo RMS is the point-weighted mean of the per-view ones (equal counts here).
    np.testing.assert_allclose(np.sqrt(np.mean(result.views.rms_px[:, 2] ** 2)), cal.rms_px,
                               rtol=1e-3)
    rep = result.repeatability
    assert set(rep.halves[0]) | set(rep.halves[1]) == set(result.views.names)
    assert not set(rep.halves[0]) & set(rep.halves[1])
    assert rep.baseline_spread_mm <= 0.005 * truth.baseline_mm
    for half in range(2):
        assert abs(rep.baseline_mm[half] / truth.baseline_mm - 1) <= 0.005
        np.testing.assert_allclose(rep.focal_px[half], [truth.K1[0, 0], truth.K1[1, 1],
                                                       truth.K2[0, 0], truth.K2[1, 1]], rtol=0.01)


def test_triangulated_corners_land_on_the_true_board(charuco_dir, charuco_views):
    """The end use: corners triangulated through the estimate lie where the true board was."""
    cal = C.calibrate_stereo(charuco_dir).calibration
    board = C.as_board(rig.board_spec())
    P1, P2 = cal.projection_matrices()
    errors, depths = [], []
    for (left, right), (R_b, t_b) in zip(*charuco_views):
        a, b = C.detect_corners(left, board), C.detect_corners(right, board)
        ids, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
        pa = cv2.undistortPoints(a.image_px[ia].reshape(-1, 1, 2), cal.K1, cal.D1, P=cal.K1)
        pb = cv2.undistortPoints(b.image_px[ib].reshape(-1, 1, 2), cal.K2, cal.D2, P=cal.K2)
        X = cv2.triangulatePoints(P1, P2, pa.reshape(-1, 2).T, pb.reshape(-1, 2).T)
        X = (X[:3] / X[3]).T
        true = board.corner_points_mm()[ids].astype(float) @ R_b.T + t_b
        errors.append(np.linalg.norm(X - true, axis=1))
        depths.append(true[:, 2])
    errors, depths = np.concatenate(errors), np.concatenate(depths)
    # Depth scales with the focal length (Z = f·B/d): a 0.3 % focal error is 2 mm at 600 mm.
    assert np.sqrt(np.mean((errors / depths) ** 2)) < 0.005


def test_in_memory_pairs_give_the_folder_result(charuco_dir, charuco_views):
    pairs = [(cv2.imread(str(charuco_dir / f"left_{k:03d}.png")),
              cv2.imread(str(charuco_dir / f"right_{k:03d}.png"))) for k in range(N_VIEWS)]
    from_folder = C.calibrate_stereo(charuco_dir).calibration
    in_memory = C.calibrate_stereo_images(pairs, rig.board_spec()).calibration
    for key in ("K1", "D1", "K2", "D2", "R", "T_mm"):
        np.testing.assert_allclose(getattr(in_memory, key), getattr(from_folder, key), rtol=1e-9,
                                   atol=1e-12)
    grey = [(cv2.cvtColor(a, cv2.COLOR_BGR2GRAY), cv2.cvtColor(b, cv2.COLOR_BGR2GRAY))
            for a, b in charuco_views[0]]
    assert C.calibrate_stereo_images(grey, "charuco 7x5 30mm 22mm DICT_5X5_100").calibration.rms_px <= 0.3


def test_detected_corners_match_the_true_projection(charuco_views, truth):
    (left, _), (R_b, t_b) = charuco_views[0][0], charuco_views[1][0]
    board = C.as_board(rig.board_spec())
    corners = C.detect_corners(left, board)
    expected = cv2.projectPoints(corners.board_mm.astype(float) @ R_b.T + t_b, np.zeros(3),
                                 np.zeros(3), truth.K1, truth.D1)[0].reshape(-1, 2)
    assert len(corners.ids) == 24
    assert np.sqrt(np.mean(np.sum((corners.image_px - expected) ** 2, axis=1))) < 0.2


# ----------------------------------------------------------------------------- chessboard
def _render_chessboard(rays, R_bc, t_bc, spec, rng):
    """Grey image of a chessboard (30 mm squares, 8 mm white margin) by casting supersampled rays."""
    s = 3
    rx, ry = rays[..., 0], rays[..., 1]
    n = R_bc[:, 2]
    depth = (n @ t_bc) / (rx * n[0] + ry * n[1] + n[2])
    hit = np.stack([rx * depth, ry * depth, depth], axis=-1) - t_bc
    u, v = hit @ R_bc[:, 0], hit @ R_bc[:, 1]                       # board coordinates, mm
    w_mm, h_mm = spec.size_mm
    margin = 8.0
    paper = (u >= -margin) & (v >= -margin) & (u <= w_mm + margin) & (v <= h_mm + margin)
    pattern = (u >= 0) & (v >= 0) & (u < w_mm) & (v < h_mm)
    black = pattern & ((np.floor(u / spec.square_mm) + np.floor(v / spec.square_mm)) % 2 == 0)
    grey = np.where(paper, np.where(black, 25.0, 225.0), 70.0)
    h, w = grey.shape[0] // s, grey.shape[1] // s
    grey = grey.reshape(h, s, w, s).mean(axis=(1, 3))
    grey = cv2.GaussianBlur(grey, (0, 0), 0.7) + rng.normal(0, 1.5, size=(h, w))
    return np.clip(np.rint(grey), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def chessboard_views(truth, charuco_views):
    """The charuco views' board poses, rendered as a plain 7×5 chessboard."""
    spec = rig.board_spec()
    rng = np.random.default_rng([SEED, 33])
    rays = [rig.pixel_rays(K, D, truth.image_size, supersample=3)
            for K, D in ((truth.K1, truth.D1), (truth.K2, truth.D2))]
    pairs = []
    for R_b, t_b in charuco_views[1][:10]:
        pair = []
        for c, (R_c, t_c) in enumerate(rig.camera_poses(truth)):
            pair.append(_render_chessboard(rays[c], R_c @ R_b, R_c @ t_b + t_c, spec, rng))
        pairs.append(tuple(pair))
    return pairs


def test_chessboard_recovers_the_true_rig(chessboard_views, truth):
    result = C.calibrate_stereo_images(chessboard_views, "chessboard 7x5 30mm")
    err = _errors(result.calibration, truth)
    assert result.calibration.board == "chessboard 7x5 30mm"
    assert err["baseline"] <= 0.005 and err["focal"] <= 0.01 and err["angle_deg"] < 0.2
    assert result.calibration.rms_px <= 0.3 and np.all(result.views.n_corners == 24)


def test_chessboard_right_corners_are_matched_to_the_left_whatever_their_order(chessboard_views):
    board = C.parse_board("chessboard 7x5 30mm")
    left, right = (C.detect_corners(image, board) for image in chessboard_views[0])
    grid = right.image_px.reshape(4, 6, 2)
    for ordering in C._grid_orderings(grid):
        shuffled = C.Corners(ids=right.ids, image_px=ordering.reshape(-1, 2), board_mm=right.board_mm)
        np.testing.assert_array_equal(C._match_order(left, shuffled, board).image_px, right.image_px)
    # Left and right corners correspond: their vertical offsets are small and alike (epipolar).
    dy = right.image_px[:, 1] - left.image_px[:, 1]
    assert np.ptp(dy) < 15


def test_chessboard_detection_on_an_opencv_drawn_board():
    board = C.parse_board("chessboard 9x6 25mm")
    image = np.full((400, 520), 255, np.uint8)
    for j in range(6):
        for i in range(9):
            if (i + j) % 2 == 0:
                image[40 + 50 * j:90 + 50 * j, 35 + 50 * i:85 + 50 * i] = 0
    corners = C.detect_corners(image, board)
    jj, ii = np.mgrid[1:6, 1:9]
    expected = np.stack([35 + 50 * ii.ravel() - 0.5, 40 + 50 * jj.ravel() - 0.5], axis=1)
    np.testing.assert_allclose(corners.image_px, expected, atol=0.1)
    np.testing.assert_allclose(corners.board_mm[:, :2], np.stack([ii.ravel(), jj.ravel()], 1) * 25.0)


# ----------------------------------------------------------------------------- the quality gate
def test_three_views_are_refused(charuco_views):
    with pytest.raises(FacelabError, match=r"3 usable view\(s\) \(000, 001, 002\); at least 8"):
        C.calibrate_stereo_images(charuco_views[0][:3], rig.board_spec())


def test_a_mismatched_pair_is_refused_and_named_then_dropped(charuco_views, truth):
    pairs = list(charuco_views[0])
    pairs[4] = (pairs[4][0], pairs[7][1])                     # right image from another moment
    with pytest.raises(FacelabError) as info:
        C.calibrate_stereo_images(pairs, rig.board_spec())
    message = str(info.value)
    assert "worst views: 004 (" in message and "--drop 004" in message
    result = C.calibrate_stereo_images(pairs, rig.board_spec(), drop=["4"])
    assert "004" not in result.views.names and ("004", "dropped") in result.skipped
    assert _errors(result.calibration, truth)["baseline"] <= 0.005


def test_rms_above_the_limit_is_refused(charuco_views):
    with pytest.raises(FacelabError, match=r"above the limit of 0.01 px; worst views: \d{3} \("):
        C.calibrate_stereo_images(charuco_views[0], rig.board_spec(), max_rms_px=0.01)


def test_a_view_without_the_board_is_left_out_with_a_warning(charuco_views, rng):
    pairs = list(charuco_views[0])
    noise = rng.integers(0, 256, size=pairs[2][1].shape, dtype=np.uint8)
    pairs[2] = (pairs[2][0], noise)
    result = C.calibrate_stereo_images(pairs, rig.board_spec())
    assert result.skipped == (("002", "board not found in the right image"),)
    assert any("002" in w for w in result.warnings) and len(result.views.names) == N_VIEWS - 1
    with pytest.raises(FacelabError, match="7 usable"):
        C.calibrate_stereo_images(pairs[:8], rig.board_spec())


def test_too_few_views_for_the_half_split_is_a_warning(charuco_views):
    result = C.calibrate_stereo_images(charuco_views[0][:6], rig.board_spec(), min_views=5)
    assert result.repeatability is None and any("repeatability" in w for w in result.warnings)


# ----------------------------------------------------------------------------- bad input
def test_bad_folders(tmp_path, views_copy):
    with pytest.raises(FacelabError, match="folder not found"):
        C.calibrate_stereo(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FacelabError, match="holds no calibration images"):
        C.calibrate_stereo(tmp_path / "empty")
    (views_copy / "right_005.png").unlink()
    with pytest.raises(FacelabError, match=r"12 left and 11 right .* left_005.png has no right_005.png"):
        C.calibrate_stereo(views_copy)


def test_unreadable_image_and_missing_board(views_copy):
    data = (views_copy / "left_003.png").read_bytes()
    (views_copy / "left_003.png").write_bytes(data[: len(data) // 3])
    with pytest.raises(FacelabError, match="left_003.png: cannot be read as an image"):
        C.calibrate_stereo(views_copy)
    (views_copy / "board.toml").unlink()
    with pytest.raises(FacelabError, match="board.toml: board description not found"):
        C.calibrate_stereo(views_copy)


def test_bad_options(charuco_views, charuco_dir):
    pairs = charuco_views[0]
    with pytest.raises(FacelabError, match="max_rms_px"):
        C.calibrate_stereo_images(pairs, rig.board_spec(), max_rms_px=0.0)
    with pytest.raises(FacelabError, match="'099' is not a view"):
        C.calibrate_stereo(charuco_dir, drop=["099"])
    with pytest.raises(FacelabError, match="not a board description"):
        C.calibrate_stereo_images(pairs, "charuco seven by five")
    small = [(a[:240, :320], b) for a, b in pairs]
    with pytest.raises(FacelabError, match="view 000: the right image is 640×480 px"):
        C.calibrate_stereo_images(small, rig.board_spec())


def test_board_toml_round_trip_and_refusals(tmp_path):
    path = tmp_path / "board.toml"
    rig.write_board_spec(path)
    board = C.read_board(path)
    spec = rig.board_spec()
    assert board == C.as_board(spec) and board.description() == spec.description()
    np.testing.assert_allclose(board.corner_points_mm(), spec.opencv_board().getChessboardCorners())
    assert C.parse_board(board.description() + " ").squares_x == 7
    path.write_text('format = "facelab-board/2"\nkind = "charuco"\n', encoding="utf-8")
    with pytest.raises(FacelabError, match="version 2"):
        C.read_board(path)
    path.write_text('format = "facelab-board/1"\nkind = "chessboard"\nsquares_x = 7\n'
                    'squares_y = 5\nsquare_mm = "30"\n', encoding="utf-8")
    with pytest.raises(FacelabError, match="square_mm: is '30'; expected float"):
        C.read_board(path)
    path.write_text('format = "facelab-board/1"\nkind = "checkers"\nsquares_x = 7\n'
                    'squares_y = 5\nsquare_mm = 30.0\n', encoding="utf-8")
    with pytest.raises(FacelabError, match="kind: is 'checkers'"):
        C.read_board(path)


# ----------------------------------------------------------------------------- progress, cancel
def test_progress_and_cancel(charuco_views):
    seen = []
    C.calibrate_stereo_images(charuco_views[0][:8], rig.board_spec(),
                              progress=lambda f, m: seen.append(f))
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) >= 8
    calls = []
    with pytest.raises(CancelledError):
        C.calibrate_stereo_images(charuco_views[0], rig.board_spec(),
                                  cancel=lambda: calls.append(1) or len(calls) > 3)
    assert len(calls) == 4


# ----------------------------------------------------------------------------- the command line
def test_cli_writes_the_calibration_and_the_report(charuco_dir, truth, tmp_path, capsys):
    out, report = tmp_path / "rig" / "calibration.yaml", tmp_path / "report.json"
    assert cli_main(["calibrate", str(charuco_dir), "--out", str(out), "--report", str(report)]) == 0
    printed = capsys.readouterr().out
    for text in ("view", "000", f"{N_VIEWS - 1:03d}", "overall stereo RMS", "baseline",
                 "focal lengths", "half-split spread"):
        assert text in printed
    cal = read_calibration(out)
    assert _errors(cal, truth)["baseline"] <= 0.005 and cal.rms_px <= 0.3
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("format").string() == "facelab-calibration/1"
    assert fs.getNode("board").string() == "charuco 7x5 30mm DICT_5X5_100"
    np.testing.assert_allclose(fs.getNode("T").mat().ravel(), cal.T_mm)
    fs.release()
    data = json.loads(report.read_text(encoding="utf-8"))
    assert data["rms_px"] == pytest.approx(cal.rms_px) and len(data["views"]) == N_VIEWS
    halves = data["repeatability"]                   # the half-split check, as the CLI printed it
    assert halves["baseline_spread_mm"] == pytest.approx(abs(halves["baseline_mm"][0] - halves["baseline_mm"][1]))
    assert halves["baseline_spread_mm"] <= 0.005 * truth.baseline_mm


def test_cli_errors_leave_no_output(views_copy, tmp_path, capsys):
    out = tmp_path / "out" / "calibration.yaml"
    argv = ["calibrate", str(views_copy), "--out", str(out), "--report", str(tmp_path / "r.json")]
    assert cli_main(argv + ["--max-rms", "0.01"]) == 2
    assert "worst views" in capsys.readouterr().err
    assert cli_main(["calibrate", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "calibration image folder not found" in capsys.readouterr().err
    (views_copy / "left_000.png").unlink()
    assert cli_main(argv) == 2
    assert "right_000.png has no left_000.png" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "r.json").exists()
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
