"""The demo lab's stereo rig: a stereo camera pair and ChArUco views for calibrating it.

Four presets (:data:`RIG_PRESETS`). ``bumblebee``, the demo's default: the paper's camera
(section 2), two parallel 640×480 sensors 120 mm apart. ``converging``, the default until
issue #15: two 640×480 cameras about 200 mm apart along +x, each toed in by about 9.5° so that
both optical axes pass near the speaker's head 600 mm in front of the middle of the baseline,
with OpenCV lens distortion; the rays to a marker meet at about 19°. ``wide``: a 1280×720 pair
250 mm apart, toed in toward a head about 800 mm away. ``random``: every property drawn from
ranges (:class:`RigRanges`): baseline, focal length, toe-in, resolution, distortion; the head
distance is then chosen so that the face fills the pictures (:func:`head_distance_mm`).

Consumes a numpy random generator; produces

- :func:`true_rig`: the true :class:`~pipeline.formats.calibration.StereoCalibration`;
- :func:`rig_body_frame`: the frame centred between the cameras, looking where they look;
- :func:`pixel_rays`: the exact viewing ray of every (distorted) pixel of one camera;
- :func:`board_spec`, :func:`write_board_spec`: the ChArUco board (``board.toml``);
- :func:`render_board_views`: both cameras' images of the board at varied poses, rendered
  exactly through the true intrinsics and distortion (ray per pixel → board plane → texture).

Conventions (FORMATS.md §1): rig frame = left camera frame (x right, y down, z forward, mm);
``X_right = R · X_left + T``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np
import tomli_w

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.calibration import StereoCalibration

IMAGE_SIZE = (640, 480)          # (width, height), pixels
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def _rotation_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: The rig presets of :func:`true_rig`: the paper's camera, the converging pair, a wide
#: 1280×720 pair, and rigs drawn from :class:`RigRanges`.
RIG_PRESETS = ("bumblebee", "converging", "wide", "random")
#: The image sizes a ``random`` rig is drawn from, (width, height) px.
RESOLUTIONS = ((640, 480), (1280, 720))
#: Where the head sits (mm from the middle of the baseline) for the fixed presets.
PRESET_HEAD_DISTANCE_MM = {"bumblebee": 600.0, "converging": 600.0, "wide": 800.0}


@dataclass(frozen=True)
class RigRanges:
    """The ranges a ``random`` rig is drawn from (issue #15: a lab's rig can be any of these).

    Attributes
    ----------
    baseline_mm : (low, high), distance between the camera centres
    focal_px : (low, high), focal length of both cameras (each drawn within 1 % of a shared one)
    toe_in : (low, high), fraction of the toe-in that makes both optical axes meet at the
        head (0 = parallel cameras, 1 = fully converging)
    resolutions : image sizes (width, height) to pick from
    k1 : (low, high), radial distortion (negative = barrel)
    """
    baseline_mm: tuple[float, float] = (90.0, 250.0)
    focal_px: tuple[float, float] = (700.0, 1600.0)
    toe_in: tuple[float, float] = (0.0, 1.0)
    resolutions: tuple[tuple[int, int], ...] = RESOLUTIONS
    k1: tuple[float, float] = (-0.3, 0.0)


def true_rig(rng: np.random.Generator, preset: str = "converging", *,
             ranges: RigRanges | None = None):
    """A plausible stereo rig of the ``preset`` kind, randomised slightly by ``rng``.

    ``"bumblebee"``: the paper's camera (a Point Grey Bumblebee: two 640×480 sensors side by
    side, 120 mm apart, parallel optical axes): focal lengths of 860–880 px, principal points
    within a few pixels of the centre, mild barrel distortion (k1 ≈ −0.05…−0.15), a baseline of
    119.5–120.5 mm and axes parallel to within 0.1°.

    ``"converging"`` (the demo's default so far): both cameras are 640×480 with focal lengths
    of 800–850 px, principal points within a few pixels of the centre and barrel distortion
    (k1 ≈ −0.1…−0.25). The right camera sits 198–202 mm to the right of the left one; each is
    toed in by 8.5–10.5° (a vergence of 17–21°), so that the optical axes cross 540–670 mm in
    front of the middle of the baseline, where :func:`pipeline.demo.head_motion.base_pose` puts
    the head: it is imaged near the centre of both pictures, and stays well inside them turned
    by ±10° or moved by ±15 mm.

    ``"wide"``: two 1280×720 cameras with focal lengths of 1150–1250 px, 248–252 mm apart, each
    toed in so that the axes meet 760–840 mm in front of the baseline.

    ``"random"``: drawn from ``ranges`` (:class:`RigRanges`, default the issue's ranges); the
    toe-in aims the axes at a point :func:`head_distance_mm` away, scaled by the toe-in fraction.

    Parameters
    ----------
    rng : numpy.random.Generator
    preset : one of :data:`RIG_PRESETS`
    ranges : RigRanges, optional
        Only for ``"random"``.

    Returns
    -------
    StereoCalibration
        With ``rms_px=None`` (it is the truth, not an estimate) and ``board=""``.
    """

    if preset not in RIG_PRESETS:
        raise FacelabError(f"is {preset!r}; expected one of {', '.join(RIG_PRESETS)}", field="rig")
    if preset == "bumblebee":
        return _bumblebee(rng)
    if preset == "wide":
        cams = [_camera(rng, focal_px=(1150.0, 1250.0), aspect=0.002, centre_px=(8, 6),
                        k1=(-0.12, -0.04), k2=(0.0, 0.05), size=(1280, 720)) for _ in range(2)]
        baseline = rng.uniform(248.0, 252.0)
        aim = rng.uniform(760.0, 840.0)
        toe = np.arctan2(baseline / 2, aim) + rng.normal(0, np.radians(0.3), size=2)
        return _toed_in_pair(rng, cams, baseline, toe[0], toe[1], (1280, 720))
    if preset == "random":
        return _random_rig(rng, ranges or RigRanges())
    cams = [_camera(rng, focal_px=(805.0, 845.0), aspect=0.002, centre_px=(6, 5),
                    k1=(-0.25, -0.1), k2=(0.02, 0.12)) for _ in range(2)]
    baseline = rng.uniform(198.0, 202.0)
    toe_left, toe_right = rng.uniform(8.5, 10.5, size=2) * np.pi / 180.0
    return _toed_in_pair(rng, cams, baseline, toe_left, toe_right, IMAGE_SIZE)


def _toed_in_pair(rng: np.random.Generator, cams, baseline: float, toe_left: float,
                  toe_right: float, size: tuple[int, int]) -> StereoCalibration:
    """Two cameras ±``baseline``/2 along x of a body frame, each turned toward the centre line
    by its toe-in angle (rad), with a small random misalignment of the right one."""
    # Rig body frame: x along the baseline, cameras at ±baseline/2, each camera rotated about
    # its y axis toward the centre line (left camera turns right: +angle about y).
    R_left = _rotation_y(toe_left).T            # body -> left camera
    R_right = _rotation_y(-toe_right).T         # body -> right camera
    R_right = _rotation_y(rng.normal(0, 0.002)) @ cv2.Rodrigues(
        rng.normal(0, 0.002, size=3))[0] @ R_right
    c_left = np.array([-baseline / 2, 0.0, 0.0])
    c_right = np.array([baseline / 2, rng.normal(0, 0.3), rng.normal(0, 0.3)])
    R = R_right @ R_left.T
    T = R_right @ (c_left - c_right)            # X_r = R_r (X_b - c_r), X_b = R_l^T X_l + c_l
    return StereoCalibration(image_size=(int(size[0]), int(size[1])), K1=cams[0][0], D1=cams[0][1],
                             K2=cams[1][0], D2=cams[1][1], R=R, T_mm=T,
                             rms_px=None, board="")


def _random_rig(rng: np.random.Generator, ranges: RigRanges) -> StereoCalibration:
    """A rig of :class:`RigRanges`: parallel to fully converging, any baseline and lens."""
    size = ranges.resolutions[int(rng.integers(len(ranges.resolutions)))]
    f = rng.uniform(*ranges.focal_px)
    k1 = rng.uniform(*ranges.k1)
    cams = [_camera(rng, focal_px=(0.99 * f, 1.01 * f), aspect=0.002, centre_px=(6, 5),
                    k1=(k1 - 0.02, min(k1 + 0.02, 0.0)), k2=(0.0, 0.6 * abs(k1)), size=size)
            for _ in range(2)]
    baseline = rng.uniform(*ranges.baseline_mm)
    fraction = rng.uniform(*ranges.toe_in)
    aim = head_distance_mm(baseline, f, size)
    toe = fraction * np.arctan2(baseline / 2, aim) + rng.normal(0, np.radians(0.2), size=2)
    return _toed_in_pair(rng, cams, baseline, toe[0], toe[1], size)


#: The face as the cameras must see it whole: half its width and height with a margin, mm.
FACE_HALF_EXTENT_MM = (110.0, 130.0)


def head_distance_mm(baseline_mm: float, focal_px: float, image_size: tuple[int, int]) -> float:
    """How far in front of the rig a lab seats the speaker: the nearest distance (at least 450 mm)
    at which the face (:data:`FACE_HALF_EXTENT_MM` each side of its centre) fills at most the
    image, even for a parallel pair, whose cameras see the face off-centre by half the baseline.
    """
    w, h = image_size
    half_w, half_h = FACE_HALF_EXTENT_MM
    need_x = focal_px * (half_w + baseline_mm / 2) / (0.5 * w)
    need_y = focal_px * half_h / (0.5 * h)
    return float(max(450.0, need_x, need_y))


def board_distance_mm(preset: str, calibration) -> tuple[float, float]:
    """How far from the rig a technician holds the calibration board for a rig of ``preset``:
    400–800 mm for the demo's two 640×480 presets; around the head's distance otherwise (from
    0.9 to 1.4 times it: a long lens or a wide baseline sees the whole board only further away)."""
    if preset in ("bumblebee", "converging"):
        return 400.0, 800.0
    d = rig_head_distance_mm(preset, calibration)
    return 0.9 * d, 1.4 * d


def rig_head_distance_mm(preset: str, calibration) -> float:
    """Where the demo seats the head for a rig of ``preset`` (mm from the middle of the baseline):
    the fixed presets' distance, or :func:`head_distance_mm` for a drawn rig."""
    if preset in PRESET_HEAD_DISTANCE_MM:
        return PRESET_HEAD_DISTANCE_MM[preset]
    baseline = float(np.linalg.norm(np.asarray(calibration.T_mm, float)))
    focal = float(np.asarray(calibration.K1, float)[0, 0])
    return head_distance_mm(baseline, focal, tuple(calibration.image_size))


def _camera(rng: np.random.Generator, *, focal_px: tuple[float, float], aspect: float,
            centre_px: tuple[float, float], k1: tuple[float, float], k2: tuple[float, float],
            size: tuple[int, int] = IMAGE_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """One camera's K and D (OpenCV), drawn from the ranges given: focal length, the x/y focal
    ratio within 1 ± ``aspect``, the principal point within ± ``centre_px`` of the image centre,
    radial k1 and k2, tangential terms within ±2e-4, for an image of ``size`` (width, height)."""
    w, h = size
    f = rng.uniform(*focal_px)
    K = np.array([[f * rng.uniform(1 - aspect, 1 + aspect), 0.0,
                   w / 2 - 0.5 + rng.uniform(-centre_px[0], centre_px[0])],
                  [0.0, f, h / 2 - 0.5 + rng.uniform(-centre_px[1], centre_px[1])],
                  [0.0, 0.0, 1.0]])
    D = np.array([rng.uniform(*k1), rng.uniform(*k2),
                  rng.uniform(-2e-4, 2e-4), rng.uniform(-2e-4, 2e-4), 0.0])
    return K, D


def _bumblebee(rng: np.random.Generator) -> StereoCalibration:
    """The parallel 120 mm pair of :func:`true_rig`'s ``"bumblebee"`` preset."""
    w, h = IMAGE_SIZE
    cams = [_camera(rng, focal_px=(860.0, 880.0), aspect=0.001, centre_px=(4, 4),
                    k1=(-0.15, -0.05), k2=(0.0, 0.08)) for _ in range(2)]
    baseline = rng.uniform(119.5, 120.5)
    R = cv2.Rodrigues(rng.normal(0, np.radians(0.05), size=3))[0]
    T = -R @ np.array([baseline, rng.normal(0, 0.2), rng.normal(0, 0.2)])
    return StereoCalibration(image_size=(w, h), K1=cams[0][0], D1=cams[0][1],
                             K2=cams[1][0], D2=cams[1][1], R=R, T_mm=T, rms_px=None, board="")


def camera_poses(calibration) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rig-to-camera transforms ``X_cam = R_c X_rig + t_c`` of the left and right camera.

    Returns
    -------
    list of two (R (3, 3), t_mm (3,)) pairs
    """
    R = np.asarray(calibration.R, dtype=float)
    T = np.asarray(calibration.T_mm, dtype=float).reshape(3)
    return [(np.eye(3), np.zeros(3)), (R, T)]


def rig_body_frame(calibration) -> tuple[np.ndarray, np.ndarray]:
    """The rig's body frame: centred between the cameras, looking where they look.

    Origin midway between the two camera centres; x along the baseline (left → right camera);
    z forward, the mean of the two optical axes made orthogonal to the baseline; y = z × x
    (down). For a parallel rig this is the left camera's frame moved half the baseline along x.

    Returns
    -------
    R_body : (3, 3) float64
        Columns are the body axes in the rig (left camera) frame: ``X_rig = R_body X_body + o``.
    origin_mm : (3,) float64
        ``o``, the middle of the baseline in the rig frame, mm.
    """
    R = np.asarray(calibration.R, dtype=float)
    centre_right = -R.T @ np.asarray(calibration.T_mm, dtype=float).reshape(3)
    x = centre_right / np.linalg.norm(centre_right)
    forward = np.array([0.0, 0.0, 1.0]) + R.T @ np.array([0.0, 0.0, 1.0])
    z = forward - (forward @ x) * x
    z /= np.linalg.norm(z)
    return np.column_stack([x, np.cross(z, x), z]), 0.5 * centre_right


def pixel_rays(K: np.ndarray, D: np.ndarray, image_size: tuple[int, int], *,
               supersample: int = 1) -> np.ndarray:
    """Viewing ray of every pixel of a distorted camera image, in that camera's frame.

    Parameters
    ----------
    K : (3, 3) camera matrix
    D : (5,) OpenCV distortion ``k1 k2 p1 p2 k3``
    image_size : (width, height) in pixels
    supersample : int
        ``s`` samples per pixel and axis, at offsets ``(i + 0.5)/s − 0.5`` px from the pixel
        centre, so that an ``s×s`` area average gives the pixel.

    Returns
    -------
    (height·s, width·s, 2) float64 ndarray
        Normalised undistorted coordinates ``(x/z, y/z)`` of each sample's ray; the ray is
        ``(x, y, 1)`` from the camera centre. Inverse of ``cv2.projectPoints`` to ~1e-9 px.
    """
    if supersample < 1:
        raise FacelabError(f"supersample must be >= 1, got {supersample}", field="supersample")
    w, h = image_size
    s = supersample
    offsets = (np.arange(s) + 0.5) / s - 0.5
    xs = (np.arange(w)[:, None] + offsets[None, :]).reshape(-1)
    ys = (np.arange(h)[:, None] + offsets[None, :]).reshape(-1)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 1, 2)
    norm = cv2.undistortPoints(grid, np.asarray(K, float), np.asarray(D, float),
                               criteria=_UNDISTORT_CRITERIA)
    return norm.reshape(h * s, w * s, 2)


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco calibration board.

    ``squares_x × squares_y`` chessboard squares of ``square_mm``, ArUco markers of
    ``marker_mm`` from the OpenCV predefined dictionary ``dictionary`` (e.g. ``"DICT_5X5_100"``).
    """
    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "DICT_5X5_100"

    def opencv_board(self) -> cv2.aruco.CharucoBoard:
        """The matching ``cv2.aruco.CharucoBoard`` (board frame: x right, y down, z into it, mm)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm,
                                      self.marker_mm, dictionary)

    @property
    def size_mm(self) -> tuple[float, float]:
        return self.squares_x * self.square_mm, self.squares_y * self.square_mm

    def description(self) -> str:
        """``"charuco 7x5 30mm DICT_5X5_100"`` (the ``board`` string of calibration.yaml)."""
        return (f"charuco {self.squares_x}x{self.squares_y} {self.square_mm:g}mm "
                f"{self.dictionary}")


def board_spec() -> BoardSpec:
    """The demo lab's ChArUco board: 7×5 squares of 30 mm, 22 mm markers, DICT_5X5_100."""
    return BoardSpec()


def write_board_spec(path: str | os.PathLike, spec: BoardSpec | None = None) -> None:
    """Write ``board.toml`` (format ``facelab-board/1``) describing ``spec``, atomically."""

    spec = board_spec() if spec is None else spec
    table = {"format": "facelab-board/1", "kind": "charuco",
             "squares_x": spec.squares_x, "squares_y": spec.squares_y,
             "square_mm": float(spec.square_mm), "marker_mm": float(spec.marker_mm),
             "dictionary": spec.dictionary}
    write_text_atomic(path, tomli_w.dumps(table))


# ----------------------------------------------------------------------------- board views
_TEXTURE_PX_PER_MM = 8.0
_SUPERSAMPLE = 3
_BOARD_MARGIN_MM = 8.0           # white paper around the printed pattern


def _board_texture(spec: BoardSpec) -> np.ndarray:
    """Board image, float32 grey, ``_TEXTURE_PX_PER_MM`` px/mm, pattern plus a white margin."""
    w_mm, h_mm = spec.size_mm
    margin = int(round(_BOARD_MARGIN_MM * _TEXTURE_PX_PER_MM))
    size = (int(round(w_mm * _TEXTURE_PX_PER_MM)) + 2 * margin,
            int(round(h_mm * _TEXTURE_PX_PER_MM)) + 2 * margin)
    image = spec.opencv_board().generateImage(size, marginSize=margin, borderBits=1)
    return image.astype(np.float32)


def _random_board_pose(rng, spec: BoardSpec, poses, image_size, body, *, margin_px=12.0,
                       distance_mm: tuple[float, float] = (400.0, 800.0)):
    """A board pose (R_b, t_b) in the rig frame with the whole board inside both images.

    ``body`` is :func:`rig_body_frame`'s ``(R_body, origin_mm)``: the board faces the rig and
    its centre lies near the line where the cameras look."""
    R_body, origin = body
    w_mm, h_mm = spec.size_mm
    m = _BOARD_MARGIN_MM
    corners = np.array([[-m, -m, 0], [w_mm + m, -m, 0], [w_mm + m, h_mm + m, 0],
                        [-m, h_mm + m, 0]], float)
    centre = np.array([w_mm / 2, h_mm / 2, 0.0])
    w, h = image_size
    for _ in range(1000):
        tilt = rng.uniform(0.0, 35.0) * np.pi / 180
        axis_angle = rng.uniform(0, 2 * np.pi)
        axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
        spin = rng.uniform(-25, 25) * np.pi / 180
        R_b = R_body @ cv2.Rodrigues(axis * tilt)[0] @ cv2.Rodrigues(np.array([0, 0, spin]))[0]
        z = rng.uniform(*distance_mm)
        lateral = rng.uniform(-0.18, 0.18, size=2) * z
        target = origin + R_body @ np.array([lateral[0], lateral[1], z])
        t_b = target - R_b @ centre
        ok = True
        for (K, D), (R_c, t_c) in poses:
            pts = (corners @ R_b.T + t_b) @ R_c.T + t_c
            if np.any(pts[:, 2] <= 50):
                ok = False
                break
            px = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)[0].reshape(-1, 2)
            if (px.min() < margin_px or px[:, 0].max() > w - 1 - margin_px
                    or px[:, 1].max() > h - 1 - margin_px):
                ok = False
                break
        if ok:
            return R_b, t_b
    raise FacelabError("could not place the calibration board inside both images")


def _render_board(texture, rays, R_bc, t_bc, size_mm):
    """Supersampled exact render of the board (grey, 0–255 float32) seen along ``rays``.

    ``rays`` is a pair of float32 arrays (x/z, y/z); ``R_bc, t_bc`` map board coordinates to
    this camera's frame. Returns the sampled texture and a 0/1 mask of samples on the board.
    """
    rx, ry = rays
    n = R_bc[:, 2].astype(np.float32)                     # board normal in the camera frame
    t = t_bc.astype(np.float32)
    denom = rx * n[0] + ry * n[1] + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.float32(n @ t) / denom
    hx, hy, hz = rx * s - t[0], ry * s - t[1], s - t[2]   # hit point relative to board origin
    Rf = R_bc.astype(np.float32)
    u = hx * Rf[0, 0] + hy * Rf[1, 0] + hz * Rf[2, 0]     # board x, mm
    v = hx * Rf[0, 1] + hy * Rf[1, 1] + hz * Rf[2, 1]     # board y, mm
    m = np.float32(_BOARD_MARGIN_MM)
    inside = ((s > 0) & (u >= -m) & (v >= -m) & (u <= size_mm[0] + m)
              & (v <= size_mm[1] + m))
    ppmm = np.float32(_TEXTURE_PX_PER_MM)
    map_x = np.where(inside, (u + m) * ppmm - 0.5, -1e4).astype(np.float32)
    map_y = np.where(inside, (v + m) * ppmm - 0.5, -1e4).astype(np.float32)
    sampled = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
    return sampled, inside.astype(np.float32)


def render_board_views(calibration, *, n_views: int = 20, rng: np.random.Generator,
                       spec: BoardSpec | None = None, progress: ProgressFn | None = None,
                       cancel: CancelFn | None = None, distance_mm: tuple[float, float] = (400.0, 800.0)
                       ) -> list[tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]]:
    """Images of the ChArUco board at varied poses seen by both cameras of ``calibration``.

    Each view places the whole board inside both images (tilt up to 35°, in-plane turn up to
    25°, ``distance_mm`` away, 400–800 mm by default) and renders it exactly: every output pixel's ray (through the true
    distortion, 3×3 supersampled) is intersected with the board plane and the board texture
    (8 px/mm) is sampled there; then a lighting gradient, slight defocus blur and sensor noise
    are added. The background is a dim, mildly textured wall.

    Parameters
    ----------
    calibration : StereoCalibration
        The true rig.
    n_views : int
    rng : numpy.random.Generator
    spec : BoardSpec, optional
        Defaults to :func:`board_spec`.
    distance_mm : (near, far)
        How far in front of the rig the board is held (:func:`board_distance_mm` for a rig).

    Returns
    -------
    list of (left_bgr, right_bgr, (R_board, t_board_mm))
        ``(480, 640, 3)`` uint8 images; the pose maps board coordinates (OpenCV ChArUco board
        frame, mm) to the rig frame: ``X_rig = R_board X_board + t_board``.
    """

    if n_views < 1:
        raise FacelabError(f"n_views must be >= 1, got {n_views}", field="n_views")
    spec = board_spec() if spec is None else spec
    w, h = calibration.image_size
    intrinsics = [(np.asarray(calibration.K1, float), np.asarray(calibration.D1, float).ravel()),
                  (np.asarray(calibration.K2, float), np.asarray(calibration.D2, float).ravel())]
    poses = camera_poses(calibration)
    body = rig_body_frame(calibration)
    rays = []
    for K, D in intrinsics:
        r = pixel_rays(K, D, (w, h), supersample=_SUPERSAMPLE).astype(np.float32)
        rays.append((np.ascontiguousarray(r[..., 0]), np.ascontiguousarray(r[..., 1])))
    texture = _board_texture(spec)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    views = []
    for v in range(n_views):
        check_cancel(cancel)
        R_b, t_b = _random_board_pose(rng, spec, list(zip(intrinsics, poses)), (w, h), body,
                                      distance_mm=distance_mm)
        gain = rng.uniform(0.6, 1.0)
        grad = rng.normal(0, 0.25 / max(w, h), size=2)
        light = gain * (1 + grad[0] * (xx - w / 2) + grad[1] * (yy - h / 2))
        images = []
        for c in range(2):
            R_c, t_c = poses[c]
            sampled, inside = _render_board(texture, rays[c], R_c @ R_b, R_c @ t_b + t_c,
                                            spec.size_mm)
            wall = 70.0 + 15.0 * np.sin(xx / 37.0 + c) * np.cos(yy / 53.0)
            board = cv2.resize(sampled * inside, (w, h), interpolation=cv2.INTER_AREA)
            cover = cv2.resize(inside, (w, h), interpolation=cv2.INTER_AREA)
            grey = (board * (0.9 * light) + 12.0 * cover
                    + (1 - cover) * wall * light)
            grey = cv2.GaussianBlur(grey, (0, 0), rng.uniform(0.5, 0.9))
            bgr = np.repeat(grey[..., None], 3, axis=2) * np.array([0.97, 1.0, 1.02], np.float32)
            sigma = np.sqrt(1.5 ** 2 + 0.02 * np.clip(bgr, 0, None))
            bgr = bgr + rng.standard_normal(bgr.shape).astype(np.float32) * sigma
            images.append(np.clip(np.rint(bgr), 0, 255).astype(np.uint8))
        views.append((images[0], images[1], (R_b, t_b)))
        if progress is not None:
            progress((v + 1) / n_views, f"board view {v + 1} of {n_views}")
    return views
