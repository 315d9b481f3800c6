"""Automatic labeling of the marker candidates of a stereo frame pair (paper, section 2).

Consumes the :class:`~pipeline.tracking.detection.Candidates` of the left and right image, the rig's
:class:`~pipeline.formats.calibration.StereoCalibration` and the
:class:`~pipeline.formats.markers.MarkerLayout` (colours and approximate neutral head-frame
positions); produces :class:`Labeling`: each layout marker's pixel position in both cameras
(NaN where it could not be labeled), a confidence per marker, the names of the markers left
unlabeled, and the head pose that was found.

Method, after the paper's "marker configuration" labeling:

1. stereo pairs: left and right candidates of the same colour whose undistorted positions
   (``cv2.undistortPoints``) satisfy the epipolar constraint of the calibration (R, T) within
   ``epipolar_px``, triangulated (``cv2.triangulatePoints``) and kept when in front of both
   cameras within ``depth_mm``; ambiguous pairs (ghosts) are kept too;
2. fit of the layout's neutral 3-D configuration to the pairs: starting poses of a face looking
   into the rig (head +x → rig +x, +y → −y, +z → −z, rotated by a small grid of ±10° turns,
   placed at the pairs' median), then alternating a gated same-colour assignment
   (``scipy.optimize.linear_sum_assignment``, shrinking gate) and a weighted similarity fit
   (Arun et al.'s SVD method with the reflection guard, plus a scale, since neutral positions are
   approximate); rigid markers weigh more than speech markers, whose speech displacement is
   down-weighted by a Tukey weight on their residual;
3. each 2-D candidate is used at most once; confidence from the assignment margin (distance to
   the best versus the second-best candidate and versus the nearest rival marker) and the fit
   residual; below ``confidence_min`` a marker stays unlabeled;
4. markers seen in one camera only: labeled there when the projection of their fitted position
   (moved by the mean displacement of labeled neighbours) lands on an unused candidate of their
   colour, with a lower confidence.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from pipeline.core.errors import FacelabError
from pipeline.formats.calibration import StereoCalibration
from pipeline.formats.markers import MarkerLayout
from pipeline.tracking.detection import Candidates

_FACING = np.diag([1.0, -1.0, -1.0])          # head frame -> rig frame, face toward the rig
_BIG = 1e12
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10)


@dataclass(frozen=True)
class LabelingParams:
    """Parameters of automatic labeling (mm in the rig frame, px in the images).

    Attributes
    ----------
    epipolar_px : largest distance of a stereo pair from each other's epipolar line, px.
    depth_mm : (near, far) accepted depth of a triangulated pair in both cameras, mm.
    gates_mm : assignment gates of the successive fit iterations, mm; the last is the final gate
        of speech markers.
    rigid_gate_mm : final gate of rigid markers, mm.
    speech_weight : weight of a speech marker in the pose fit (a rigid marker weighs 1).
    scale_range : (lo, hi) accepted scale of the layout (its neutral positions are approximate);
        (1, 1) fits a rigid motion.
    init_turn_deg : starting poses turn the face by 0 and ± this about each axis, degrees.
    sigma_mm : residual at which confidence drops to exp(-1/2) (speech, rigid markers), mm.
    single_view_gate_px : largest distance of a one-camera label from its projection, px.
    single_view_factor : confidence factor of a marker labeled in one camera only.
    confidence_min : markers below this confidence are left unlabeled.
    """
    epipolar_px: float = 3.0
    depth_mm: tuple[float, float] = (150.0, 3000.0)
    gates_mm: tuple[float, ...] = (40.0, 25.0, 16.0, 12.0, 12.0)
    rigid_gate_mm: float = 8.0
    speech_weight: float = 0.25
    scale_range: tuple[float, float] = (0.85, 1.15)
    init_turn_deg: float = 10.0
    sigma_mm: tuple[float, float] = (7.0, 4.0)
    single_view_gate_px: float = 12.0
    single_view_factor: float = 0.6
    confidence_min: float = 0.3


@dataclass(frozen=True)
class Labeling:
    """Labeled markers of one stereo frame pair.

    Attributes
    ----------
    left_px, right_px : (M, 2) float64 distorted pixel positions of the layout's markers (layout
        order) in the left and right image; NaN where unlabeled.
    confidence : (M,) float64 in 0–1 (0 for an unlabeled marker).
    unlabeled : names of the markers left unlabeled in at least one camera, layout order.
    R_head : (3, 3) head-frame -> rig-frame rotation found, ``X_rig = scale·R_head X_head + t_head``.
    t_head_mm : (3,) mm.
    scale : layout scale of the fit (1 for a rigid fit).
    residual_mm : RMS 3-D distance of the labeled rigid markers from their fitted positions, mm
        (NaN when fewer than three rigid markers were labeled in both cameras).
    distance_mm : (M,) 3-D distance of each stereo-labeled marker from its fitted neutral
        position, mm (its speech displacement plus error); NaN otherwise.
    left_index, right_index : (M,) int index of the candidate each marker took, -1 for none.
    """
    left_px: np.ndarray
    right_px: np.ndarray
    confidence: np.ndarray
    unlabeled: tuple[str, ...]
    R_head: np.ndarray
    t_head_mm: np.ndarray
    scale: float
    residual_mm: float
    distance_mm: np.ndarray
    left_index: np.ndarray
    right_index: np.ndarray

    @property
    def t_head(self) -> np.ndarray:
        """Alias of ``t_head_mm``."""
        return self.t_head_mm

    @property
    def labeled(self) -> np.ndarray:
        """(2, M) bool: labeled in the left (row 0) and right (row 1) camera."""
        return np.stack([np.isfinite(self.left_px).all(axis=1), np.isfinite(self.right_px).all(axis=1)])


@dataclass(frozen=True)
class _Pairs:
    left: np.ndarray          # (P,) left candidate index
    right: np.ndarray         # (P,) right candidate index
    X_mm: np.ndarray          # (P, 3) rig frame
    color: np.ndarray         # (P,) str


def _undistort(xy: np.ndarray, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    if len(xy) == 0:
        return np.zeros((0, 2))
    return cv2.undistortPoints(np.asarray(xy, float).reshape(-1, 1, 2), K, D, P=K,
                               criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)


def _fundamental(cal: StereoCalibration) -> np.ndarray:
    t = np.asarray(cal.T_mm, float).reshape(3)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(cal.K2).T @ tx @ cal.R @ np.linalg.inv(cal.K1)


def stereo_pairs(left: Candidates, right: Candidates, calibration: StereoCalibration, *,
                 params: LabelingParams = LabelingParams()) -> _Pairs:
    """All same-colour left/right candidate pairs consistent with the epipolar geometry.

    Returns the candidate indices (P,), the triangulated rig-frame points (P, 3) mm and colours.
    """
    ul = _undistort(left.xy_px, calibration.K1, calibration.D1)
    ur = _undistort(right.xy_px, calibration.K2, calibration.D2)
    F = _fundamental(calibration)
    hl = np.column_stack([ul, np.ones(len(ul))])
    hr = np.column_stack([ur, np.ones(len(ur))])
    lines_r = hl @ F.T                                   # (L, 3) lines in the right image
    lines_l = hr @ F                                     # (R, 3) lines in the left image
    d_r = np.abs(lines_r @ hr.T) / np.hypot(lines_r[:, :1], lines_r[:, 1:2])
    d_l = (np.abs(lines_l @ hl.T) / np.hypot(lines_l[:, :1], lines_l[:, 1:2])).T
    ok = (np.maximum(d_r, d_l) <= params.epipolar_px) & (left.color[:, None] == right.color[None, :])
    li, ri = np.nonzero(ok)
    if li.size == 0:
        return _Pairs(li, ri, np.zeros((0, 3)), np.zeros(0, dtype=str))
    P1, P2 = calibration.projection_matrices()
    Xh = cv2.triangulatePoints(P1, P2, ul[li].T.astype(float), ur[ri].T.astype(float))
    X = (Xh[:3] / Xh[3]).T
    z2 = X @ np.asarray(calibration.R)[2] + np.asarray(calibration.T_mm).reshape(3)[2]
    near, far = params.depth_mm
    keep = (X[:, 2] >= near) & (X[:, 2] <= far) & (z2 >= near) & (z2 <= far) & np.isfinite(X).all(1)
    return _Pairs(li[keep], ri[keep], X[keep], left.color[li[keep]])


def fit_similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray, *,
                   scale_range: tuple[float, float] = (1.0, 1.0)):
    """Weighted least-squares ``target ≈ s R source + t`` (Arun et al. / Umeyama, reflection guard).

    Parameters
    ----------
    source, target : (N, 3), N ≥ 3
    weights : (N,) ≥ 0
    scale_range : the scale is clipped to this range; (1, 1) gives Arun's rigid fit.

    Returns
    -------
    R (3, 3), t (3,), s float
    """
    w = np.asarray(weights, float) / np.sum(weights)
    mu_a, mu_b = w @ source, w @ target
    a, b = source - mu_a, target - mu_b
    H = (a * w[:, None]).T @ b
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    Dm = np.diag([1.0, 1.0, d])
    R = Vt.T @ Dm @ U.T
    var_a = float(w @ (a * a).sum(axis=1))
    s = float(np.trace(np.diag(S) @ Dm) / var_a) if var_a > 0 else 1.0
    s = float(np.clip(s, *scale_range))
    return R, mu_b - s * R @ mu_a, s


def _assign(pred: np.ndarray, pairs: _Pairs, same: np.ndarray, gate: np.ndarray):
    """Gated one-to-one assignment of markers (M) to pairs (P); -1 = none. Returns (idx, dist)."""
    M = len(pred)
    dist = np.linalg.norm(pred[:, None] - pairs.X_mm[None], axis=2)
    cost = np.where(same & (dist <= gate[:, None]), dist ** 2, _BIG)
    cost = np.hstack([cost, np.where(np.eye(M, dtype=bool), gate[:, None] ** 2, _BIG)])
    rows, cols = linear_sum_assignment(cost)
    idx = np.full(M, -1)
    real = cols < len(pairs.X_mm)
    idx[rows[real]] = cols[real]
    d = np.where(idx >= 0, dist[np.arange(M), np.maximum(idx, 0)], np.nan)
    return idx, d, dist


def _fit_from(R, t, s, neutral, pairs, same, rigid, params):
    """Iterate assignment and fit from one starting pose; return (R, t, s, idx, score)."""
    base_w = np.where(rigid, 1.0, params.speech_weight)
    final_gate = np.where(rigid, params.rigid_gate_mm, params.gates_mm[-1])
    idx = np.full(len(neutral), -1)
    for g in params.gates_mm:
        gate = np.where(rigid, max(g, params.rigid_gate_mm) if g > params.gates_mm[-1]
                        else params.rigid_gate_mm, g)
        pred = s * neutral @ R.T + t
        idx, d, _ = _assign(pred, pairs, same, gate)
        ok = idx >= 0
        if ok.sum() < 3:
            break
        w = base_w[ok] * (1 - np.minimum(d[ok] / gate[ok], 1) ** 2) ** 2 + 1e-9
        R, t, s = fit_similarity(neutral[ok], pairs.X_mm[idx[ok]], w, scale_range=params.scale_range)
    pred = s * neutral @ R.T + t
    idx, d, _ = _assign(pred, pairs, same, final_gate)
    ok = idx >= 0
    score = float(np.sum(base_w[ok] * (1 - (d[ok] / final_gate[ok]) ** 2)))
    return R, t, s, idx, score


def _initial_rotations(turn_deg: float) -> list[np.ndarray]:
    a = np.radians(turn_deg)
    out = []
    for rx, ry, rz in itertools.product((0.0, -a, a), repeat=3):
        out.append(cv2.Rodrigues(np.array([rx, ry, rz]))[0] @ _FACING)
    return out


def _check(left, right, calibration, layout) -> None:
    for name, c in (("left", left), ("right", right)):
        if not isinstance(c, Candidates):
            raise FacelabError(f"must be Candidates, got {type(c).__name__}", field=name)
        unknown = sorted(set(c.color.tolist()) - set(layout.colors))
        if unknown:
            raise FacelabError(f"has candidates of colour(s) {unknown} that the layout does not "
                               f"define", field=name)
    if not isinstance(calibration, StereoCalibration):
        raise FacelabError(f"must be a StereoCalibration, got {type(calibration).__name__}",
                           field="calibration")


def _margins(idx: np.ndarray, dist: np.ndarray, same: np.ndarray) -> np.ndarray:
    """(M,) 1 − best / second-best distance, over rival pairs and rival markers of the colour."""
    out = np.zeros(len(idx))
    masked = np.where(same, dist, np.inf)
    for m in np.flatnonzero(idx >= 0):
        p = idx[m]
        second = min(np.delete(masked[m], p).min(initial=np.inf),
                     np.delete(masked[:, p], m).min(initial=np.inf))
        out[m] = 1.0 - dist[m, p] / second if np.isfinite(second) and second > 0 else 1.0
    return np.clip(out, 0.0, 1.0)


def label_markers(left: Candidates, right: Candidates, calibration: StereoCalibration,
                  layout: MarkerLayout, *, params: LabelingParams = LabelingParams()) -> Labeling:
    """Label the left and right candidates of a stereo frame pair with the layout's markers.

    Parameters
    ----------
    left, right : candidates of the left and right image (:func:`pipeline.tracking.detection.detect_candidates`).
    calibration : the stereo rig.
    layout : marker colours and neutral head-frame positions (mm).
    params : thresholds.

    Returns
    -------
    Labeling
        When no head pose can be found (fewer than three stereo pairs fit) every marker is
        unlabeled and the pose is NaN.
    """
    _check(left, right, calibration, layout)
    neutral = layout.neutral_mm
    M = len(neutral)
    colors = np.array([m.color for m in layout.markers])
    rigid = np.zeros(M, bool)
    rigid[layout.rigid_indices] = True
    pairs = stereo_pairs(left, right, calibration, params=params)
    same = colors[:, None] == pairs.color[None, :]
    best = None
    if len(pairs.X_mm) >= 3:
        centre = np.median(pairs.X_mm, axis=0)
        for R0 in _initial_rotations(params.init_turn_deg):
            t0 = centre - R0 @ np.median(neutral, axis=0)
            result = _fit_from(R0, t0, 1.0, neutral, pairs, same, rigid, params)
            if best is None or result[4] > best[4]:
                best = result
    if best is None or (best[3] >= 0).sum() < 3:
        nan2 = np.full((M, 2), np.nan)
        return Labeling(nan2, nan2.copy(), np.zeros(M), layout.names, np.full((3, 3), np.nan),
                        np.full(3, np.nan), float("nan"), float("nan"), np.full(M, np.nan),
                        np.full(M, -1), np.full(M, -1))
    R, t, s, idx, _ = best
    final_gate = np.where(rigid, params.rigid_gate_mm, params.gates_mm[-1])
    idx, d, dist = _assign(s * neutral @ R.T + t, pairs, same, final_gate)
    idx = _unique_candidates(idx, d, pairs)
    sigma = np.where(rigid, params.sigma_mm[1], params.sigma_mm[0])
    d = np.where(idx >= 0, dist[np.arange(M), np.maximum(idx, 0)], np.nan)
    conf = _margins(idx, dist, same) * np.exp(-0.5 * (np.nan_to_num(d, nan=np.inf) / sigma) ** 2)
    idx = np.where(conf >= params.confidence_min, idx, -1)
    conf = np.where(idx >= 0, conf, 0.0)
    ok = idx >= 0
    use = ok & rigid if (ok & rigid).sum() >= 3 else ok   # final fit: rigid markers if enough
    if use.sum() >= 3:
        w = np.exp(-0.5 * (d[use] / sigma[use]) ** 2) + 1e-9
        R, t, s = fit_similarity(neutral[use], pairs.X_mm[idx[use]], w,
                                 scale_range=params.scale_range)
    li = np.where(ok, pairs.left[np.maximum(idx, 0)], -1)
    ri = np.where(ok, pairs.right[np.maximum(idx, 0)], -1)
    fitted = s * neutral @ R.T + t
    observed = np.where(ok[:, None], pairs.X_mm[np.maximum(idx, 0)], np.nan)
    distance = np.linalg.norm(observed - fitted, axis=1)
    li, ri, conf = _single_view(li, ri, conf, observed - fitted, fitted, left, right, calibration,
                                neutral, colors, sigma, params)
    rig_ok = rigid & ok
    residual = float(np.sqrt(np.mean(distance[rig_ok] ** 2))) if rig_ok.sum() >= 3 else float("nan")
    left_px = np.where((li >= 0)[:, None], left.xy_px[np.maximum(li, 0)] if len(left) else np.nan, np.nan)
    right_px = np.where((ri >= 0)[:, None], right.xy_px[np.maximum(ri, 0)] if len(right) else np.nan,
                        np.nan)
    unlabeled = tuple(n for n, a, b in zip(layout.names, li, ri) if a < 0 or b < 0)
    return Labeling(left_px=left_px, right_px=right_px, confidence=conf, unlabeled=unlabeled,
                    R_head=R, t_head_mm=t, scale=float(s), residual_mm=residual,
                    distance_mm=distance, left_index=li, right_index=ri)


def _unique_candidates(idx: np.ndarray, d: np.ndarray, pairs: _Pairs) -> np.ndarray:
    """Drop assignments that reuse a left or right candidate already taken by a closer marker."""
    out = idx.copy()
    used_l, used_r = set(), set()
    for m in np.argsort(np.nan_to_num(d, nan=np.inf)):
        if idx[m] < 0:
            continue
        a, b = int(pairs.left[idx[m]]), int(pairs.right[idx[m]])
        if a in used_l or b in used_r:
            out[m] = -1
            continue
        used_l.add(a)
        used_r.add(b)
    return out


def _project(X: np.ndarray, calibration: StereoCalibration, camera: int) -> np.ndarray:
    rvec: np.ndarray                                   # the camera's rotation vector, rad
    if camera == 0:
        rvec, tvec, K, D = np.zeros(3), np.zeros(3), calibration.K1, calibration.D1
    else:
        rvec, tvec = cv2.Rodrigues(np.asarray(calibration.R, float))[0], np.asarray(calibration.T_mm, float)
        K, D = calibration.K2, calibration.D2
    return cv2.projectPoints(X.reshape(-1, 1, 3), rvec, tvec, K, D)[0].reshape(-1, 2)


def _single_view(li, ri, conf, displacement, fitted, left, right, calibration, neutral, colors,
                 sigma, params):
    """Label markers missing in one camera from the projection of their fitted position."""
    li, ri, conf = li.copy(), ri.copy(), conf.copy()
    have = np.isfinite(displacement).all(axis=1)
    predicted = fitted.copy()
    if have.any():                                   # follow the labeled neighbours' motion
        d2 = ((neutral[:, None] - neutral[None, have]) ** 2).sum(-1)
        w = np.exp(-d2 / (2 * 20.0 ** 2))
        w_sum = w.sum(axis=1, keepdims=True)
        shift = (w @ displacement[have]) / np.maximum(w_sum, 1e-12)
        predicted = fitted + np.where(w_sum > 0.3, shift, 0.0)
    for camera, (index, _other, cands) in enumerate(((li, ri, left), (ri, li, right))):
        missing = np.flatnonzero(index < 0)
        if missing.size == 0 or len(cands) == 0:
            continue
        proj = _project(predicted, calibration, camera)
        free = np.ones(len(cands), bool)
        free[index[index >= 0]] = False
        for m in missing:
            choice = np.flatnonzero(free & (cands.color == colors[m]))
            if choice.size == 0:
                continue
            dd = np.linalg.norm(cands.xy_px[choice] - proj[m], axis=1)
            k = int(dd.argmin())
            if dd[k] > params.single_view_gate_px:
                continue
            rival_markers = np.flatnonzero((colors == colors[m]) & (np.arange(len(colors)) != m))
            rival = min(np.delete(dd, k).min(initial=np.inf),
                        np.linalg.norm(proj[rival_markers] - cands.xy_px[choice[k]], axis=1)
                        .min(initial=np.inf))
            margin = 1.0 - dd[k] / rival if np.isfinite(rival) and rival > 0 else 1.0
            c = params.single_view_factor * max(margin, 0.0) * np.exp(
                -0.5 * (dd[k] / params.single_view_gate_px * 2) ** 2)
            if c < params.confidence_min * params.single_view_factor:
                continue
            index[m] = choice[k]
            free[choice[k]] = False
            conf[m] = max(conf[m], c)
    return li, ri, conf
