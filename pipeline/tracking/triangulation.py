"""Stereo triangulation of tracked markers (paper, section 2: "3D coordinates … reconstructed
from stereo").

Consumes a :class:`~pipeline.formats.calibration.StereoCalibration` and the 2-D tracks of both
cameras, ``(N, M, 2)`` pixel positions (OpenCV convention, distorted image; NaN = missing), as
``pipeline/tracking/stereo_tracker.py`` produces them. Produces :class:`Triangulated`: ``(N, M, 3)`` rig-frame
positions (left camera frame: x right, y down, z forward, mm), the RMS reprojection error of
both cameras per sample (through the lens distortion), the distance of the right point from the
epipolar line of the left one (undistorted pixels), and which samples passed the checks.

A sample whose correspondence fails the epipolar check (> ``max_epipolar_px``), whose
reprojection error is too large (> ``max_reproj_px``) or which lies behind a camera becomes NaN
and is flagged invalid: never a wrong position. Its errors are still reported.

Methods (``method=``):

- ``"optimal"`` (default): the optimal correction of the undistorted pixels onto the epipolar
  constraint (Hartley & Sturm's problem, as ``cv2.correctMatches`` solves it; here by
  Lindstrom's vectorised niter2), the maximum-likelihood estimate under isotropic pixel noise,
  then the exact intersection of the corrected rays;
- ``"dlt"``: the linear DLT on the undistorted pixels alone (``cv2.triangulatePoints``);
- ``"midpoint"``: the midpoint of the shortest segment between the two viewing rays.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.core.errors import FacelabError

METHODS = ("optimal", "dlt", "midpoint")
#: Default thresholds: epipolar distance and RMS reprojection error, pixels.
MAX_EPIPOLAR_PX = 2.0
MAX_REPROJ_PX = 1.5
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10)


@dataclass(frozen=True)
class Triangulated:
    """Triangulated marker positions.

    Attributes
    ----------
    positions_mm : (N, M, 3) rig-frame positions (left camera: x right, y down, z forward), mm;
        NaN where missing in either camera or rejected.
    reproj_px : (N, M) RMS over both cameras of the reprojection error (with distortion), px;
        NaN where missing in either camera.
    epipolar_px : (N, M) distance of the undistorted right point from the epipolar line of the
        undistorted left point, px (right image); NaN where missing.
    valid : (N, M) True where ``positions_mm`` holds a position that passed every check.
    """
    positions_mm: np.ndarray
    reproj_px: np.ndarray
    epipolar_px: np.ndarray
    valid: np.ndarray

    @property
    def rejected(self) -> np.ndarray:
        """(N, M) True where both cameras saw the marker but a check refused the sample."""
        return np.isfinite(self.reproj_px) & ~self.valid


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_matrix(calibration) -> np.ndarray:
    """(3, 3) fundamental matrix of the undistorted pixels: ``x_rightᵀ F x_left = 0``.

    ``F = K2⁻ᵀ [T]ₓ R K1⁻¹`` with ``X_right = R X_left + T`` (FORMATS.md §1), scaled to unit
    Frobenius norm.
    """
    K1, K2 = (np.asarray(k, dtype=float) for k in (calibration.K1, calibration.K2))
    E = _cross_matrix(np.asarray(calibration.T_mm, dtype=float).reshape(3)) @ np.asarray(
        calibration.R, dtype=float)
    F = np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)
    return F / np.linalg.norm(F)


def undistort_pixels(pixels: np.ndarray, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Undistorted pixel positions of distorted ones (``cv2.undistortPoints`` with ``P = K``).

    Parameters
    ----------
    pixels : (P, 2) distorted pixel positions, finite
    K : (3, 3) camera matrix
    D : (5,) distortion ``k1 k2 p1 p2 k3``

    Returns
    -------
    (P, 2) pixel positions an ideal pinhole camera ``K`` would see, px.
    """
    if pixels.shape[0] == 0:
        return np.zeros((0, 2))
    K = np.asarray(K, dtype=float)
    out = cv2.undistortPoints(pixels.reshape(-1, 1, 2).astype(np.float64), K,
                              np.asarray(D, dtype=float).ravel(), P=K,
                              criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.hstack([points, np.ones((points.shape[0], 1))])


def epipolar_distance_px(F: np.ndarray, left_px: np.ndarray, right_px: np.ndarray) -> np.ndarray:
    """(P,) distance of each undistorted right point from the epipolar line ``F x_left``, px."""
    lines = _homogeneous(left_px) @ F.T                       # (P, 3) lines in the right image
    return np.abs(np.sum(lines * _homogeneous(right_px), axis=1)) / np.hypot(lines[:, 0], lines[:, 1])


def correct_matches(F: np.ndarray, left_px: np.ndarray, right_px: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Optimal correction of point pairs onto the epipolar constraint (Lindstrom's niter2).

    Finds the pair closest to ``(left_px, right_px)`` in the sum of squared pixel distances
    with ``x_rightᵀ F x_left = 0``: the same problem ``cv2.correctMatches`` (Hartley & Sturm)
    solves, by P. Lindstrom's two-step closed-form iteration ("Triangulation made easy",
    CVPR 2010), vectorised.

    Parameters
    ----------
    F : (3, 3) fundamental matrix of undistorted pixels
    left_px, right_px : (P, 2) undistorted pixel positions

    Returns
    -------
    (left (P, 2), right (P, 2)) corrected pixel positions.
    """
    F2 = F[:2, :2]
    xl, xr = _homogeneous(left_px), _homogeneous(right_px)
    n_r = (xl @ F.T)[:, :2]                    # S F x_left: gradient of the constraint in x_right
    n_l = (xr @ F)[:, :2]                      # S Fᵀ x_right: gradient in x_left
    a = np.einsum("pi,ij,pj->p", n_r, F2, n_l)
    b = 0.5 * (np.sum(n_r ** 2, 1) + np.sum(n_l ** 2, 1))
    c = np.sum(xr * (xl @ F.T), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = c / (b + np.sqrt(np.maximum(b * b - a * c, 0.0)))
        d_r, d_l = lam[:, None] * n_r, lam[:, None] * n_l
        n_r = n_r - d_l @ F2.T
        n_l = n_l - d_r @ F2
        d_r = (np.sum(d_r * n_r, 1) / np.sum(n_r ** 2, 1))[:, None] * n_r
        d_l = (np.sum(d_l * n_l, 1) / np.sum(n_l ** 2, 1))[:, None] * n_l
    out_l, out_r = left_px - d_l, right_px - d_r
    bad = ~(np.isfinite(out_l).all(axis=1) & np.isfinite(out_r).all(axis=1))
    out_l[bad], out_r[bad] = left_px[bad], right_px[bad]    # already on the constraint (c = 0)
    return out_l, out_r


def _dlt(P1, P2, left_px, right_px) -> np.ndarray:
    X = cv2.triangulatePoints(P1, P2, left_px.T.astype(np.float64), right_px.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (X[:3] / X[3]).T


def _midpoint(calibration, left_px, right_px) -> np.ndarray:
    """Midpoint of the common perpendicular of the two viewing rays, rig frame, mm."""
    R = np.asarray(calibration.R, dtype=float)
    T = np.asarray(calibration.T_mm, dtype=float).reshape(3)
    d1 = _homogeneous(left_px) @ np.linalg.inv(np.asarray(calibration.K1, float)).T
    d2 = (_homogeneous(right_px) @ np.linalg.inv(np.asarray(calibration.K2, float)).T) @ R
    c2 = -R.T @ T                                             # right optical centre, rig frame
    # Minimise |s d1 - (c2 + u d2)|: 2×2 normal equations per point.
    a, b, c = np.sum(d1 * d1, 1), np.sum(d1 * d2, 1), np.sum(d2 * d2, 1)
    e, f = d1 @ c2, d2 @ c2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = a * c - b * b
        s = (e * c - b * f) / den
        u = (b * e - a * f) / den
    return 0.5 * (s[:, None] * d1 + c2 + u[:, None] * d2)


def _reprojection_px(calibration, X, left_px, right_px) -> np.ndarray:
    """(P,) RMS over both cameras of the distance between the projection of X and the pixels."""
    rvec2 = cv2.Rodrigues(np.asarray(calibration.R, dtype=float))[0]
    errors = []
    for rvec, tvec, K, D, seen in ((np.zeros(3), np.zeros(3), calibration.K1, calibration.D1, left_px),
                                   (rvec2, np.asarray(calibration.T_mm, float), calibration.K2,
                                    calibration.D2, right_px)):
        proj = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, tvec.reshape(3, 1),
                                 np.asarray(K, float), np.asarray(D, float).ravel())[0]
        errors.append(np.sum((proj.reshape(-1, 2) - seen) ** 2, axis=1))
    return np.sqrt(0.5 * (errors[0] + errors[1]))


def _check_inputs(calibration, left_px, right_px, method, max_epipolar_px, max_reproj_px):
    for name in ("K1", "K2", "D1", "D2", "R", "T_mm"):
        if not hasattr(calibration, name):
            raise FacelabError(f"calibration is a {type(calibration).__name__}, not a "
                               f"StereoCalibration (no {name})", field="calibration")
    left = np.asarray(left_px, dtype=float)
    right = np.asarray(right_px, dtype=float)
    if left.ndim != 3 or left.shape[2] != 2 or left.shape != right.shape:
        raise FacelabError(f"left and right pixel tracks have shapes {left.shape} and "
                           f"{right.shape}; expected the same (N, M, 2)", field="left_px, right_px")
    if np.any(np.isinf(left)) or np.any(np.isinf(right)):
        raise FacelabError("pixel tracks contain infinite values (use NaN for missing)",
                           field="left_px, right_px")
    if method not in METHODS:
        raise FacelabError(f"method is {method!r}; expected one of {', '.join(METHODS)}",
                           field="method")
    for name, value in (("max_epipolar_px", max_epipolar_px), ("max_reproj_px", max_reproj_px)):
        if not (np.isfinite(value) and value > 0):
            raise FacelabError(f"is {value!r}; expected a threshold > 0 px", field=name)
    return left, right


def triangulate(calibration, left_px: np.ndarray, right_px: np.ndarray, *,
                method: str = "optimal", max_epipolar_px: float = MAX_EPIPOLAR_PX,
                max_reproj_px: float = MAX_REPROJ_PX) -> Triangulated:
    """Triangulate the 2-D tracks of both cameras into rig-frame 3-D positions.

    Pixels are undistorted (``cv2.undistortPoints`` with ``P = K``), checked against the
    epipolar geometry, triangulated with ``P1 = K1 [I | 0]``, ``P2 = K2 [R | T]`` and
    reprojected through the full camera model (with distortion). All samples are processed at
    once (vectorised).

    Parameters
    ----------
    calibration : StereoCalibration
        The rig (FORMATS.md §1): ``X_right = R X_left + T``, mm.
    left_px, right_px : (N, M, 2) float
        Distorted pixel positions of M markers in N frame pairs; NaN = missing.
    method : {"optimal", "dlt", "midpoint"}
        Triangulation method (see the module docstring).
    max_epipolar_px : float
        A sample whose right point lies farther than this from the epipolar line of the left
        point is a wrong correspondence and is rejected, px.
    max_reproj_px : float
        A sample whose RMS reprojection error over both cameras exceeds this is rejected, px.

    Returns
    -------
    Triangulated
    """
    left, right = _check_inputs(calibration, left_px, right_px, method, max_epipolar_px,
                                max_reproj_px)
    shape = left.shape[:2]
    flat_l, flat_r = left.reshape(-1, 2), right.reshape(-1, 2)
    seen = np.isfinite(flat_l).all(axis=1) & np.isfinite(flat_r).all(axis=1)
    pl, pr = flat_l[seen], flat_r[seen]
    ul = undistort_pixels(pl, calibration.K1, calibration.D1)
    ur = undistort_pixels(pr, calibration.K2, calibration.D2)
    epipolar = epipolar_distance_px(fundamental_matrix(calibration), ul, ur)
    X = _triangulate_undistorted(calibration, ul, ur, method)
    reproj = _reprojection_px(calibration, X, pl, pr) if len(X) else np.zeros(0)
    R = np.asarray(calibration.R, dtype=float)
    z_right = X @ R[2] + float(np.asarray(calibration.T_mm, float).reshape(3)[2])
    ok = (np.isfinite(X).all(axis=1) & (X[:, 2] > 0) & (z_right > 0)
          & (epipolar <= max_epipolar_px) & (reproj <= max_reproj_px))
    positions = np.full((flat_l.shape[0], 3), np.nan)
    positions[np.flatnonzero(seen)[ok]] = X[ok]
    out_reproj = np.full(flat_l.shape[0], np.nan)
    out_epi = np.full(flat_l.shape[0], np.nan)
    out_reproj[seen], out_epi[seen] = reproj, epipolar
    valid = np.zeros(flat_l.shape[0], dtype=bool)
    valid[np.flatnonzero(seen)[ok]] = True
    return Triangulated(positions_mm=positions.reshape(*shape, 3),
                        reproj_px=out_reproj.reshape(shape), epipolar_px=out_epi.reshape(shape),
                        valid=valid.reshape(shape))


def _triangulate_undistorted(calibration, ul: np.ndarray, ur: np.ndarray, method: str) -> np.ndarray:
    """(P, 3) rig-frame points from undistorted pixel pairs (P, 2), by ``method``."""
    if ul.shape[0] == 0:
        return np.zeros((0, 3))
    if method == "midpoint":
        return _midpoint(calibration, ul, ur)
    if method == "optimal":
        ul, ur = correct_matches(fundamental_matrix(calibration), ul, ur)
        return _midpoint(calibration, ul, ur)      # the corrected rays meet: exact intersection
    P1 = np.asarray(calibration.K1, float) @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.asarray(calibration.K2, float) @ np.hstack(
        [np.asarray(calibration.R, float), np.asarray(calibration.T_mm, float).reshape(3, 1)])
    return _dlt(P1, P2, ul, ur)
