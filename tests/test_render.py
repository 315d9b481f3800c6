"""The stereo renderer: exact sticker positions, visibility, stereo geometry and colours."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.demo import head_surface, rig
from pipeline.demo.head_motion import base_pose
from pipeline.demo.render import StereoRenderer
from pipeline.formats.markers import read_markers
from resources import resource_path
from tests.fixtures.seed import SEED

LAYOUT = resource_path("markers.toml")
# The head as the demo places it (head_motion.base_pose) in front of this module's rig, 60 mm
# higher and 20 mm farther: head frame -> rig frame, the face toward the cameras.
_RIG = rig.true_rig(np.random.default_rng(SEED))       # = the setup fixture's calibration
FACING, _T_BASE = base_pose(calibration=_RIG)
T_HEAD = _T_BASE + rig.rig_body_frame(_RIG)[0] @ np.array([0.0, -60.0, 20.0])


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(SEED)
    calibration = rig.true_rig(rng)
    layout = read_markers(LAYOUT)
    return calibration, layout, StereoRenderer(calibration, layout, rng=rng)


def _project(calibration, camera, X_rig):
    """Independent pinhole + OpenCV radial/tangential distortion, written out."""
    K, D = ((calibration.K1, calibration.D1), (calibration.K2, calibration.D2))[camera]
    X = X_rig if camera == 0 else X_rig @ calibration.R.T + calibration.T_mm
    x, y = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    k1, k2, p1, p2, k3 = np.ravel(D)
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def _rotation_taking(a, b):
    """The smallest rotation taking unit vector a to unit vector b."""
    axis = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(axis), a @ b)
    return cv2.Rodrigues(axis / max(np.linalg.norm(axis), 1e-12) * angle)[0]


def _hsv(image):
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV).astype(float)
    return hsv[..., 0] * 2.0, hsv[..., 1] / 255.0, hsv[..., 2] / 255.0


def _in_class(colour, hue, sat, val):
    lo, hi = colour.hue_deg
    in_hue = (hue >= lo) & (hue <= hi) if lo <= hi else (hue >= lo) | (hue <= hi)
    return in_hue & (sat >= colour.saturation_min) & (val >= 0.15)


def test_images_and_points_px_are_exact(setup, rng):
    calibration, layout, renderer = setup
    R_head = FACING @ cv2.Rodrigues(np.array([0.1, 0.3, -0.05]))[0]
    markers = layout.neutral_mm + rng.normal(0, 1.5, layout.neutral_mm.shape)
    pair = renderer.render(R_head, T_HEAD, markers, rng=rng)
    for image in (pair.left, pair.right):
        assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    assert pair.points_px.shape == (2, len(layout.markers), 2)
    assert pair.visible.shape == (2, len(layout.markers)) and pair.visible.dtype == bool
    X_rig = markers @ R_head.T + T_HEAD
    for camera in range(2):
        np.testing.assert_allclose(pair.points_px[camera], _project(calibration, camera, X_rig),
                                   atol=1e-6)
    assert pair.visible.mean() > 0.8


@pytest.mark.parametrize("name, where", [("forehead_mid", (-40.0, -30.0, 600.0)),
                                         ("cheek_left", (120.0, 60.0, 650.0)),
                                         ("lip_upper_mid", (10.0, 10.0, 580.0)),
                                         ("nose_bridge", (170.0, -110.0, 620.0))])
def test_fronto_parallel_sticker_centroid(setup, rng, name, where):
    calibration, layout, renderer = setup
    m = layout.index(name)
    neutral = layout.neutral_mm
    _, normal = head_surface.front_surface(neutral[m:m + 1, 0], neutral[m:m + 1, 1])
    P = np.array(where)
    R_head = _rotation_taking(FACING @ normal[0], -P / np.linalg.norm(P)) @ FACING
    t_head = P - R_head @ neutral[m]
    pair = renderer.render(R_head, t_head, neutral, rng=rng)
    assert pair.visible[0, m]
    u, v = pair.points_px[0, m]
    x0, y0 = int(round(u)) - 9, int(round(v)) - 9
    hue, sat, val = (c[y0:y0 + 19, x0:x0 + 19] for c in _hsv(pair.left))
    colour = layout.colors[layout.markers[m].color]
    mask = _in_class(colour, hue, sat, val)
    weight = np.where(mask, sat, 0.0)
    yy, xx = np.mgrid[0:19, 0:19]
    centroid = np.array([(weight * xx).sum(), (weight * yy).sum()]) / weight.sum() + [x0, y0]
    assert np.linalg.norm(centroid - pair.points_px[0, m]) < 0.15
    # A 3 mm sticker at this distance covers about pi (f r / z)^2 pixels (plus its blurred rim).
    radius_px = calibration.K1[0, 0] * 3.0 / np.linalg.norm(P)
    assert np.pi * (radius_px - 1) ** 2 < mask.sum() < np.pi * (radius_px + 1.5) ** 2


def test_back_facing_and_nose_hidden_markers_are_not_visible(setup, rng):
    calibration, layout, renderer = setup
    neutral = layout.neutral_mm
    wing_left, wing_right = layout.index("nose_wing_left"), layout.index("nose_wing_right")
    # Turned 100° to its left: the face's right half looks away from the cameras.
    R_away = FACING @ cv2.Rodrigues(np.array([0.0, np.radians(100), 0.0]))[0]
    pair = renderer.render(R_away, T_HEAD, neutral, rng=rng)
    _, normals = head_surface.front_surface(neutral[:, 0], neutral[:, 1])
    X = neutral @ R_away.T + T_HEAD
    back = np.einsum("ij,ij->i", normals @ R_away.T, -X) < 0
    assert back.sum() >= 5 and not pair.visible[0, back].any()
    # Turned 50°: the nose hides the far nose wing although it still faces the camera.
    for sign, far, near in ((1, wing_left, wing_right), (-1, wing_right, wing_left)):
        R_turn = FACING @ cv2.Rodrigues(np.array([0.0, sign * np.radians(50), 0.0]))[0]
        pair = renderer.render(R_turn, T_HEAD, neutral, rng=rng)
        X = neutral @ R_turn.T + T_HEAD
        facing = np.einsum("j,j->", normals[far] @ R_turn.T, -X[far]) > 0
        assert facing and not pair.visible[0, far] and pair.visible[0, near]


def test_rigid_markers_seen_by_both_cameras_as_the_head_turns(setup, rng):
    """Head-motion removal needs every rigid marker in both pictures: at the demo's base pose,
    turned ±10°, and nodding ±6° while moved ±15 mm sideways."""
    calibration, layout, renderer = setup
    R_base, t_base = base_pose(calibration=calibration)
    poses = [((0, 0, 0), (0, 0, 0)), ((0, 10, 0), (0, 0, 0)), ((0, -10, 0), (0, 0, 0)),
             ((6, 6, 0), (15, 0, 0)), ((-6, -6, 0), (-15, 0, 0)), ((6, -6, 4), (15, 10, 0))]
    for degrees, shift in poses:
        R_head = cv2.Rodrigues(np.radians(np.array(degrees, float)))[0] @ R_base
        pair = renderer.render(R_head, t_base + shift, layout.neutral_mm, rng=rng)
        hidden = [layout.markers[m].name for m in layout.rigid_indices
                  if not pair.visible[:, m].all()]
        assert not hidden, (degrees, shift, hidden)
        inside = (pair.points_px[:, layout.rigid_indices] > 20).all() and \
            (pair.points_px[:, layout.rigid_indices] < [620, 460]).all()
        assert inside


def test_occluder_hides_stickers_behind_it(setup, rng):
    calibration, layout, renderer = setup
    neutral = layout.neutral_mm
    m = layout.index("lip_upper_mid")
    pair0 = renderer.render(FACING, T_HEAD, neutral, rng=rng)
    X = neutral[m] @ FACING.T + T_HEAD
    on_ray = X * (1 - 80.0 / np.linalg.norm(X))           # 80 mm in front of the sticker
    pen = (on_ray - [40.0, 0, 0], on_ray + [40.0, 0, 0], 5.0)
    pair = renderer.render(FACING, T_HEAD, neutral, occluders=(pen,), rng=rng)
    assert pair0.visible[0, m] and not pair.visible[0, m]
    far = layout.index("forehead_mid")
    assert pair.visible[0, far]
    u, v = np.rint(pair.points_px[0, m]).astype(int)
    assert pair.left[v, u].astype(int).sum() < pair0.left[v, u].astype(int).sum()
    assert pair.left[v, u].max() < 90                     # dark pen drawn over the sticker


def test_right_camera_sees_the_shift_the_baseline_implies(setup, rng):
    calibration, layout, renderer = setup
    neutral = layout.neutral_mm
    empty = renderer.render(FACING, np.array([0.0, 0.0, -2000.0]), neutral, rng=rng)
    pair = renderer.render(FACING, T_HEAD, neutral, rng=rng)
    shifts = []
    for image, background in ((pair.left, empty.left), (pair.right, empty.right)):
        diff = np.abs(image.astype(int) - background.astype(int)).sum(axis=2) > 40
        diff = cv2.morphologyEx(diff.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        cols = np.flatnonzero(diff.any(axis=0))
        shifts.append((cols.min() + cols.max()) / 2.0)
    # Where the two cameras see the head's widest point (the HEAD ellipsoid's silhouette
    # centre at its depth) — an independent prediction from the rig's geometry.
    centre = np.array(head_surface.HEAD.centre_mm) @ FACING.T + T_HEAD
    predicted = [_project(calibration, c, centre[None])[0, 0] for c in range(2)]
    measured_disparity = shifts[0] - shifts[1]
    predicted_disparity = predicted[0] - predicted[1]
    # The toed-in cameras look at the head: its disparity is the baseline's (f·b/z ≈ 260 px)
    # less the vergence's (≈ f·tan 19°), a few tens of pixels either way.
    assert abs(predicted_disparity) < 60
    parallel = calibration.K1[0, 0] * np.linalg.norm(calibration.T_mm) / centre[2]
    assert abs(measured_disparity - parallel) > 150

    assert measured_disparity == pytest.approx(predicted_disparity, abs=4.0)
    # Triangulating the true image points gives back the rig positions (rig frame = left camera).
    K1, K2 = calibration.K1, calibration.K2
    undist = [cv2.undistortPoints(pair.points_px[c].reshape(-1, 1, 2), K, D, P=K,
                                  criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100,
                                            1e-12)).reshape(-1, 2)
              for c, (K, D) in enumerate(((K1, calibration.D1), (K2, calibration.D2)))]
    P1 = K1 @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K2 @ np.hstack([calibration.R, calibration.T_mm.reshape(3, 1)])
    X = cv2.triangulatePoints(P1, P2, undist[0].T, undist[1].T)
    np.testing.assert_allclose((X[:3] / X[3]).T, neutral @ FACING.T + T_HEAD, atol=1e-5)


def test_sticker_hues_in_class_and_face_and_surroundings_not(setup, rng):
    calibration, layout, renderer = setup
    neutral = layout.neutral_mm.copy()
    lower = ("lip_lower_mid", "lip_lower_left", "lip_lower_right", "lip_chin_mid", "chin",
             "chin_left", "chin_right", "jaw", "mouth_lower_left", "mouth_lower_right")
    for name in lower:                                       # jaw open: lips and opening drawn
        neutral[layout.index(name), 1] -= 8.0
    empty = renderer.render(FACING, np.array([0.0, 0.0, -2000.0]), neutral, rng=rng)
    R_head = FACING @ cv2.Rodrigues(np.array([0.0, 0.2, 0.0]))[0]
    pair = renderer.render(R_head, T_HEAD, neutral, rng=rng)
    _, normals = head_surface.front_surface(layout.neutral_mm[:, 0], layout.neutral_mm[:, 1])
    X = neutral @ R_head.T + T_HEAD
    centres = [np.zeros(3), -calibration.R.T @ calibration.T_mm]
    for image, background, pts, vis, centre in (
            (pair.left, empty.left, pair.points_px[0], pair.visible[0], centres[0]),
            (pair.right, empty.right, pair.points_px[1], pair.visible[1], centres[1])):
        hue, sat, val = _hsv(image)
        view = (centre - X) / np.linalg.norm(centre - X, axis=1, keepdims=True)
        frontal = np.einsum("ij,ij->i", normals @ R_head.T, view) > 0.5   # not seen edge-on
        for m in np.flatnonzero(vis & frontal):
            u, v = np.rint(pts[m]).astype(int)
            colour = layout.colors[layout.markers[m].color]
            assert _in_class(colour, hue[v, u], sat[v, u], val[v, u]), layout.markers[m].name
        face = np.abs(image.astype(int) - background.astype(int)).sum(axis=2) > 40
        face = cv2.morphologyEx(face.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        near_stickers = np.zeros_like(face)
        for u, v in pts:
            cv2.circle(near_stickers, (int(round(u)), int(round(v))), 9, 1, -1)
        surroundings = cv2.dilate(face, np.ones((81, 81), np.uint8)) & ~face.astype(bool)
        for region in (face.astype(bool) & ~near_stickers.astype(bool), surroundings.astype(bool)):
            assert region.sum() > 5000
            for colour in layout.colors.values():
                assert _in_class(colour, hue, sat, val)[region].mean() < 0.002


def test_noise_and_flicker_vary_per_frame(setup):
    calibration, layout, renderer = setup
    a = renderer.render(FACING, T_HEAD, layout.neutral_mm, rng=np.random.default_rng(1))
    b = renderer.render(FACING, T_HEAD, layout.neutral_mm, rng=np.random.default_rng(2))
    c = renderer.render(FACING, T_HEAD, layout.neutral_mm, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(a.left, c.left)
    difference = a.left.astype(float) - b.left.astype(float)
    assert 1.0 < difference.std() < 8.0
    assert abs(a.left.mean() / b.left.mean() - 1) < 0.045


def test_bad_inputs_are_refused(setup, rng):
    calibration, layout, renderer = setup
    with pytest.raises(FacelabError, match="markers_head_mm"):
        renderer.render(FACING, T_HEAD, layout.neutral_mm[:-1], rng=rng)
    with pytest.raises(FacelabError, match="R_head"):
        renderer.render(2 * FACING, T_HEAD, layout.neutral_mm, rng=rng)
    with pytest.raises(FacelabError, match="background"):
        StereoRenderer(calibration, layout, rng=rng, background="beach")
