"""Pose-guided re-acquisition: what the rigid head and the stereo rig know, put back into the tracks.

Consumes the per-camera NCC tracks of a stereo take (:class:`pipeline.tracking.stereo_tracker.TrackResult`),
the two videos, the rig calibration and the marker layout; produces a :class:`TrackResult` of the same
shape in which

- samples that disagree with the head pose are removed: a rigid marker whose triangulated position is
  off the rigid fit of the others, or a sample seen by one camera only that lies away from where the
  pose puts the marker (a tracker that jumped onto another sticker);
- samples the per-camera tracker lost (a head turn, an occluder, blur) are searched for again, in
  every frame of the gap, around the marker's predicted image position: the head pose of that frame
  (fitted to the rigid markers, or to all visible ones while the rigid ones are hidden) applied to
  the marker's position in the head (fixed for a rigid marker; for the others a regression on the
  nearest non-rigid markers seen in that frame, else interpolated in time across the gap),
  projected into each camera through the lens model, searched within a radius scaled to the
  marker's distance; two rounds, the second from the first one's finds;
- a blob found there is kept only when it is the marker's colour, its area is within
  ``area_tolerance`` of the largest the marker showed nearby in time (an occluder only takes
  area), no other marker of its colour holds it or is predicted nearer, and the two cameras'
  samples triangulate within the epipolar and reprojection limits to a point near the predicted
  head position. Otherwise the sample stays missing: never a wrong position.

The positions of found samples are the same estimator as the tracker's (membership-weighted centroid
of the thresholded blob; the coverage centroid for rigid markers), so a re-acquired sample is as
precise as a tracked one. Their score is :data:`REACQUIRED_SCORE`. Only the frames with a gap to
search (or near one) are decoded a second time: sought where they are few
(:class:`pipeline.core.video_frames.VideoFrames`), read in order where they are many.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.ndimage import maximum_filter1d

from pipeline.core.errors import CancelFn, check_cancel
from pipeline.core.video_frames import FrameStream, VideoFrames
from pipeline.formats.markers import MarkerLayout
from pipeline.tracking.camera_tracker import (
    blob_centroids,
    class_images,
    coverage_centroids,
    membership_luts,
)
from pipeline.tracking.head_motion_removal import rigid_fit
from pipeline.tracking.params import TrackingParams
from pipeline.tracking.stereo_tracker import TrackResult
from pipeline.tracking.triangulation import triangulate

#: NCC-score field of a re-acquired sample (no template was matched: it passed the pose checks).
REACQUIRED_SCORE = 0.75


@dataclass(frozen=True)
class ReacquisitionParams:
    """Limits of :func:`reacquire` (pixels and millimetres as named).

    Attributes
    ----------
    rigid_residual_mm : a rigid marker farther than this from the rigid fit of the others is removed.
    lone_sample_px : a sample without a partner in the other camera farther than this from its
        predicted position is removed.
    search_px : a blob is searched for within this of the predicted position, or within
        ``search_mm`` seen at the marker's distance where that is more (a long lens, a near face).
    search_mm : see ``search_px``; a non-rigid marker's found blob may lie this far from the
        prediction (the pose predicts where the head is, not what the mouth does).
    accept_rigid_px : largest distance of a rigid marker's found blob from the prediction.
    accept_rigid_mm, accept_mm : largest distance of a re-acquired sample's 3-D position (in the head)
        from the prediction.
    max_reproj_px : largest RMS reprojection error of a re-acquired sample.
    rounds : searches, each from the pose and predictions that the previous one's finds improve
        (a hidden lip marker is predicted from its neighbours, found again in the same turn).
    area_tolerance : a found blob's area may fall short of (or exceed) the marker's unhidden area
        by this fraction; tighter than the tracker's, since a blob half hidden by an occluder has a
        biased centroid.
    """
    rigid_residual_mm: float = 1.0
    lone_sample_px: float = 6.0
    search_px: int = 10
    search_mm: float = 5.0
    accept_rigid_px: float = 3.0
    accept_rigid_mm: float = 1.0
    accept_mm: float = 2.0
    max_reproj_px: float = 1.0
    area_tolerance: float = 0.2
    rounds: int = 2


# ------------------------------------------------------------------------------ the head pose

def _robust_pose(ref: np.ndarray, cur: np.ndarray, usable: np.ndarray, limit_mm: float):
    """Per-frame rigid fit ``cur ≈ R ref + t`` (N, K, 3), dropping points off by > ``limit_mm``.

    Returns R (N, 3, 3), t (N, 3) (NaN where fewer than 3 points remain) and the points kept (N, K).
    """
    keep = usable & np.isfinite(cur).all(axis=2) & np.isfinite(ref).all(axis=-1)
    for _ in range(3):
        R, t, _ = rigid_fit(ref, cur, weights=keep.astype(float))
        resid = np.linalg.norm(np.einsum("nij,nkj->nki", R, np.broadcast_to(ref, cur.shape))
                               + t[:, None] - cur, axis=2)
        with np.errstate(invalid="ignore"):
            worst = np.where(keep, resid, -1.0).max(axis=1)
        drop = keep & (resid == worst[:, None]) & (worst[:, None] > limit_mm)
        if not drop.any():
            break
        keep &= ~drop
    return R, t, keep


def _interp_time(values: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(N, D) ``values`` with NaN rows filled by linear interpolation in time (ends held)."""
    out = values.copy()
    ok = np.isfinite(values).all(axis=1)
    if ok.sum() == 0:
        return out
    for d in range(values.shape[1]):
        out[:, d] = np.interp(frames, frames[ok], values[ok, d])
    return out


#: Markers whose head-frame positions predict a hidden non-rigid marker's (linear regression).
PREDICTORS = 6
#: Frames a regression needs to be fitted on.
MIN_TRAINING_FRAMES = 30


def _guess_head(head: np.ndarray, known: np.ndarray, rigid: np.ndarray) -> np.ndarray:
    """(N, M, 3) head-frame positions where measured, elsewhere predicted.

    A rigid marker's is fixed. A non-rigid marker's position in a gap is a ridge regression on the
    positions of the :data:`PREDICTORS` nearest non-rigid markers measured there (speech moves the
    face in few ways, mostly left-right alike: the lips and cheeks seen in a turn tell where the
    hidden side's are), fitted on the frames where all are measured; where that cannot be done it
    is interpolated in time between the gap's ends.
    """
    n, m = known.shape
    frames = np.arange(n, dtype=float)
    guess = np.stack([_interp_time(head[:, k], frames) for k in range(m)], axis=1)
    centre = np.array([np.nanmedian(head[:, k], axis=0) if known[:, k].any() else np.full(3, np.nan)
                       for k in range(m)])
    movers = np.flatnonzero(~rigid & np.isfinite(centre).all(axis=1))
    for j in movers.tolist():
        gap = ~known[:, j]
        if not gap.any():
            continue
        others = movers[(movers != j) & (known[gap][:, movers].mean(axis=0) >= 0.9)]
        if others.size == 0:
            continue
        near = others[np.argsort(np.linalg.norm(centre[others] - centre[j], axis=1))[:PREDICTORS]]
        seen = known[:, near].all(axis=1)
        train = seen & known[:, j]
        if train.sum() < MIN_TRAINING_FRAMES:
            continue
        x = head[:, near].reshape(n, -1) - centre[near].reshape(-1)
        design = np.hstack([np.ones((n, 1)), x])
        ridge = 1.0 * np.eye(design.shape[1])
        ridge[0, 0] = 0.0
        a = design[train]
        coef = np.linalg.solve(a.T @ a + ridge, a.T @ head[train, j])
        use = gap & seen
        guess[use, j] = design[use] @ coef
    return guess


@dataclass(frozen=True)
class _Prediction:
    R: np.ndarray            # (N, 3, 3) head pose (from the start frame's rig positions)
    t: np.ndarray            # (N, 3)
    head_mm: np.ndarray      # (N, M, 3) each marker's predicted position in the start frame's head
    known: np.ndarray        # (N, M) measured (not predicted) head position
    px: np.ndarray           # (2, N, M, 2) predicted distorted pixels
    px_per_mm: np.ndarray    # (2, N, M) image scale at the predicted position (focal length / depth)


def _predict(left: np.ndarray, right: np.ndarray, calibration, rigid: np.ndarray, start: int,
             p: ReacquisitionParams) -> _Prediction | None:
    """Head pose per frame and every marker's predicted position; None when nothing fixes it."""
    tri = triangulate(calibration, left, right)
    pos = tri.positions_mm
    n, m = pos.shape[:2]
    ref = pos[start]
    if np.isfinite(ref[rigid]).all(axis=1).sum() < 3:
        return None
    R, t, keep = _robust_pose(ref[rigid], pos[:, rigid], np.ones((n, int(rigid.sum())), bool),
                              p.rigid_residual_mm)
    head = np.einsum("nji,nkj->nki", R, pos - t[:, None])          # Rᵀ (p − t)
    known = np.isfinite(head).all(axis=2)
    known[:, rigid] &= keep
    head = np.where(known[..., None], head, np.nan)
    frames = np.arange(n, dtype=float)
    guess = _guess_head(head, known, rigid)
    # Frames without three rigid markers: fit the pose to every visible marker's guessed position.
    missing = ~np.isfinite(R).all(axis=(1, 2))
    if missing.any():
        R2, t2, _ = _robust_pose(guess[missing], pos[missing], np.ones((int(missing.sum()), m), bool),
                                 p.accept_mm)
        R[missing], t[missing] = R2, t2
    rvec = _interp_time(np.array([cv2.Rodrigues(r)[0].ravel() if np.isfinite(r).all()
                                  else np.full(3, np.nan) for r in R]), frames)
    t = _interp_time(t, frames)
    R = np.array([cv2.Rodrigues(v)[0] if np.isfinite(v).all() else np.full((3, 3), np.nan)
                  for v in rvec])
    guess[:, rigid] = np.nanmedian(head[:, rigid], axis=0)
    predicted_rig = np.einsum("nij,nkj->nki", R, guess) + t[:, None]
    px = np.stack([_project(calibration, predicted_rig, camera) for camera in (0, 1)])
    right_rig = predicted_rig @ np.asarray(calibration.R, float).T \
        + np.asarray(calibration.T_mm, float).reshape(3)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.stack([float(np.asarray(calibration.K1)[0, 0]) / predicted_rig[..., 2],
                          float(np.asarray(calibration.K2)[0, 0]) / right_rig[..., 2]])
    return _Prediction(R=R, t=t, head_mm=guess, known=known, px=px,
                       px_per_mm=np.nan_to_num(scale, nan=0.0))


def _project(calibration, points_mm: np.ndarray, camera: int) -> np.ndarray:
    """(N, M, 2) distorted pixels of rig-frame points (N, M, 3) in camera 0 (left) or 1."""
    shape = points_mm.shape[:2]
    flat = points_mm.reshape(-1, 3)
    out = np.full((flat.shape[0], 2), np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if camera == 0:
        rvec, tvec, K, D = np.zeros(3), np.zeros(3), calibration.K1, calibration.D1
    else:
        rvec = np.asarray(cv2.Rodrigues(np.asarray(calibration.R, float))[0], float).ravel()
        tvec, K, D = np.asarray(calibration.T_mm, float).reshape(3), calibration.K2, calibration.D2
    if ok.any():
        proj = cv2.projectPoints(flat[ok].reshape(-1, 1, 3), rvec, tvec.reshape(3, 1),
                                 np.asarray(K, float), np.asarray(D, float).ravel())[0]
        out[ok] = proj.reshape(-1, 2)
    return out.reshape(*shape, 2)


# ------------------------------------------------------------------------------ the search

def _find_blob(frame: np.ndarray, centre: np.ndarray, luts, params: TrackingParams, radius: int,
               refine: bool):
    """The blob of one colour nearest to ``centre`` (x, y) within ``radius``: (x, y, area).

    NaN and 0 when there is none. The centroid is the tracker's (membership-weighted, coverage
    refined where ``refine``).
    """
    h, w = frame.shape[:2]
    q = params.centroid_radius_px + 3
    cx, cy = int(round(float(centre[0]))), int(round(float(centre[1])))
    x0, y0 = max(cx - radius - q, 0), max(cy - radius - q, 0)
    x1, y1 = min(cx + radius + q + 1, w), min(cy + radius + q + 1, h)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return np.nan, np.nan, 0.0
    roi = frame[y0:y1, x0:x1]
    member = class_images(roi, [luts], 0.0)[0][0]
    mask = (member > params.membership_threshold).astype(np.uint8)
    n, _, stats, centres = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.nan, np.nan, 0.0
    d = np.linalg.norm(centres[1:] + (x0, y0) - centre, axis=1)
    best = int(np.argmin(d))
    if d[best] > radius or stats[best + 1, cv2.CC_STAT_AREA] < 3:
        return np.nan, np.nan, 0.0
    pad = params.centroid_radius_px + 1
    stack = np.pad(member, pad)[None]
    start = np.rint(centres[best + 1]).astype(np.intp)
    x, y, area = blob_centroids(stack, pad, np.zeros(1, np.intp), start[:1], start[1:],
                                params.centroid_radius_px, params.membership_threshold)
    if refine and np.isfinite(x[0]):
        xc, yc = coverage_centroids(roi, x, y, area)
        if np.isfinite(xc[0]) and np.hypot(xc[0] - x[0], yc[0] - y[0]) <= 0.5:
            x, y = xc, yc
    return float(x[0]) + x0, float(y[0]) + y0, float(area[0])


def _blob_area(frame: np.ndarray, at: np.ndarray, luts, params: TrackingParams) -> float:
    """Area (summed membership above the threshold) of the blob at a tracked position."""
    return _find_blob(frame, at, luts, params, 2, False)[2]


#: Tracked samples whose area is measured as the reference: every this many frames, and the
#: samples next to a gap.
AREA_EVERY = 6
#: The reference area of a searched sample: the largest measured within this many frames.
AREA_WINDOW = 45


def _area_samples(need: np.ndarray, have: np.ndarray) -> np.ndarray:
    """(N, M) tracked samples whose area is measured: next to a gap, and a sparse grid near one."""
    edge = np.zeros(have.shape, bool)
    edge[1:] |= need[:-1]
    edge[:-1] |= need[1:]
    near_gap = maximum_filter1d(need.astype(np.uint8), size=2 * AREA_WINDOW + 1, axis=0) > 0
    edge[::AREA_EVERY] |= near_gap[::AREA_EVERY]
    return edge & have


def _search(paths, need: np.ndarray, have: np.ndarray, positions: np.ndarray, predicted: np.ndarray,
            radius: np.ndarray, layout: MarkerLayout, params: TrackingParams, cancel):
    """Decode both videos once; blobs found at ``need`` (2, N, M) within ``radius`` (2, N, M) px
    of ``predicted`` and areas of tracked samples near the gaps.

    Returns found (2, N, M, 2) positions, their areas (2, N, M) and the edge areas (2, N, M), NaN
    where not measured.
    """
    names = list(layout.colors)
    luts = [membership_luts(layout.colors[c], params) for c in names]
    cls = [names.index(marker.color) for marker in layout.markers]
    rigid = np.zeros(len(cls), bool)
    rigid[layout.rigid_indices] = True
    refine = rigid if params.coverage_rigid_only else np.ones(len(cls), bool)
    found = np.full(need.shape + (2,), np.nan)
    areas = np.full(need.shape, np.nan)
    edge_areas = np.full(need.shape, np.nan)
    edges = np.stack([_area_samples(need[c], have[c]) for c in range(2)])
    busy = (need | edges).any(axis=2)
    for camera in range(2):
        todo = np.flatnonzero(busy[camera])
        frames = _frames(paths[camera], todo)
        try:
            for k, frame in zip(todo.tolist(), frames):
                check_cancel(cancel)
                for m in np.flatnonzero(edges[camera, k]).tolist():
                    edge_areas[camera, k, m] = _blob_area(frame, positions[camera, k, m], luts[cls[m]],
                                                          params)
                for m in np.flatnonzero(need[camera, k]).tolist():
                    x, y, a = _find_blob(frame, predicted[camera, k, m], luts[cls[m]], params,
                                         int(np.ceil(radius[camera, k, m])), bool(refine[m]))
                    found[camera, k, m], areas[camera, k, m] = (x, y), a
        finally:
            frames.close()
    return found, areas, edge_areas


#: Below this share of a take's frames to search, they are sought (seeks); above, read in order.
SEEK_BELOW = 0.1


def _frames(path, wanted: np.ndarray):
    """The frames ``wanted`` (ascending indices) of a video, exactly, in order (a generator)."""
    if wanted.size == 0:
        return
    if wanted.size < SEEK_BELOW * (int(wanted[-1]) + 1):
        video = VideoFrames(path)
        try:
            for k in wanted.tolist():
                yield video.read(k)
        finally:
            video.close()
        return
    stream = FrameStream(path)
    try:
        want = set(wanted.tolist())
        for k in range(int(wanted[-1]) + 1):
            if k not in want:
                if not stream.skip():
                    return
                continue
            frame = stream.read()
            if frame is None:
                return
            yield frame
    finally:
        stream.close()


def _area_ok(areas: np.ndarray, edge_areas: np.ndarray, tolerance: float, slack_px: float
             ) -> np.ndarray:
    """(N, M) found areas within the tracker's tolerance of the marker's unhidden area.

    The reference is the largest area measured (tracked or found) within :data:`AREA_WINDOW`
    frames: a head turn changes a sticker's area slowly, an occluder only takes from it.
    """
    pool = np.fmax(np.nan_to_num(areas, nan=-1.0), np.nan_to_num(edge_areas, nan=-1.0))
    ref = maximum_filter1d(pool, size=2 * AREA_WINDOW + 1, axis=0, mode="nearest")
    allowed = np.maximum(tolerance * ref, slack_px)
    with np.errstate(invalid="ignore"):
        return (ref > 0) & (np.abs(areas - ref) <= allowed)


def _unclaimed(found: np.ndarray, positions: np.ndarray, predicted: np.ndarray, cls: np.ndarray,
               min_separation_px: float) -> np.ndarray:
    """(N, M) found blobs that no other marker of the same colour holds or is predicted nearer to."""
    n, m = found.shape[:2]
    ok = np.isfinite(found).all(axis=2)
    same = cls[:, None] == cls[None, :]
    np.fill_diagonal(same, False)
    for k, j in zip(*np.nonzero(ok)):
        others = same[j]
        if not others.any():
            continue
        held = positions[k, others]
        d_held = np.linalg.norm(held - found[k, j], axis=1)
        d_pred = np.linalg.norm(predicted[k, others] - found[k, j], axis=1)
        own = np.linalg.norm(predicted[k, j] - found[k, j])
        if np.any(d_held < min_separation_px) or np.any(d_pred < own):
            ok[k, j] = False
    return ok


# ------------------------------------------------------------------------------ the whole take

def reacquire(result: TrackResult, left_video, right_video, calibration, layout: MarkerLayout, *,
              params: TrackingParams = TrackingParams(),
              reacquisition: ReacquisitionParams = ReacquisitionParams(), start_frame: int = 0,
              cancel: CancelFn | None = None) -> TrackResult:
    """Remove samples that contradict the head pose and find lost ones again (module docstring).

    Parameters
    ----------
    result
        The per-camera tracks, (N, M, 2) px per camera.
    left_video, right_video
        The take's videos (decoded again only when there is a gap to search).
    calibration, layout
        The rig (:class:`pipeline.formats.calibration.StereoCalibration`) and the marker layout.
    params, reacquisition
        The tracker's parameters (colour membership, centroids, area tolerance) and the limits of
        :class:`ReacquisitionParams`.
    start_frame
        The labelled frame: the head pose is measured from it.
    cancel
        ``cancel() -> bool``.

    Returns
    -------
    TrackResult
        The same shape; removed samples NaN and lost, found ones with score :data:`REACQUIRED_SCORE`.
    """
    for _ in range(reacquisition.rounds):
        found_before = sum(int(np.isfinite(a).all(axis=2).sum()) for a in (result.left_px, result.right_px))
        result = _reacquire_once(result, left_video, right_video, calibration, layout, params,
                                 reacquisition, start_frame, cancel)
        found = sum(int(np.isfinite(a).all(axis=2).sum()) for a in (result.left_px, result.right_px))
        if found <= found_before:
            break
    return result


def _reacquire_once(result: TrackResult, left_video, right_video, calibration, layout: MarkerLayout,
                    params: TrackingParams, p: ReacquisitionParams, start_frame: int,
                    cancel: CancelFn | None) -> TrackResult:
    """One round of :func:`reacquire`."""
    rigid = np.zeros(len(layout.markers), bool)
    rigid[layout.rigid_indices] = True
    px = np.stack([result.left_px, result.right_px]).copy()
    pred = _predict(px[0], px[1], calibration, rigid, start_frame, p)
    if pred is None:
        return result
    have = np.isfinite(px).all(axis=3)
    both = have.all(axis=0)
    # A rigid marker off the others' rigid fit: neither camera's sample is trusted.
    bad_rigid = both & ~pred.known & rigid[None]
    # A sample the other camera does not confirm, away from where the pose puts the marker.
    with np.errstate(invalid="ignore"):
        far = np.linalg.norm(px - pred.px, axis=3) > p.lone_sample_px
    lone = have & ~both[None] & far
    removed = lone | bad_rigid[None]
    px[removed] = np.nan
    have &= ~removed
    need = ~have & np.isfinite(pred.px).all(axis=3)
    cls_names = list(layout.colors)
    cls = np.array([cls_names.index(marker.color) for marker in layout.markers])
    radius = np.clip(p.search_mm * pred.px_per_mm, p.search_px, 4 * p.search_px)
    found, areas, edge_areas = _search((left_video, right_video), need, have, px, pred.px, radius,
                                       layout, params, cancel)
    limit = np.where(rigid, p.accept_rigid_px, radius)
    with np.errstate(invalid="ignore"):
        accept = need & (np.linalg.norm(found - pred.px, axis=3) <= limit)
    areas = np.where(accept, areas, np.nan)
    for camera in range(2):
        accept[camera] &= _area_ok(areas[camera], edge_areas[camera], p.area_tolerance,
                                   params.area_slack_px)
        accept[camera] &= _unclaimed(found[camera], px[camera], pred.px[camera], cls,
                                     params.min_separation_px)
    candidate = np.where(accept[..., None], found, px)
    accept &= _consistent(candidate, accept, calibration, pred, rigid, p)
    px = np.where(accept[..., None], found, px)
    scores = np.stack([result.score_left, result.score_right])
    scores = np.where(accept, REACQUIRED_SCORE, scores)
    lost = ~np.isfinite(px).all(axis=3)
    return replace(result, left_px=px[0], right_px=px[1], score_left=scores[0],
                   score_right=scores[1], lost_left=lost[0], lost_right=lost[1])


def _consistent(candidate: np.ndarray, accept: np.ndarray, calibration, pred: _Prediction,
                rigid: np.ndarray, p: ReacquisitionParams) -> np.ndarray:
    """(2, N, M) found samples whose stereo pair triangulates near the predicted head position."""
    tri = triangulate(calibration, candidate[0], candidate[1], max_reproj_px=p.max_reproj_px)
    head = np.einsum("nji,nkj->nki", pred.R, tri.positions_mm - pred.t[:, None])
    with np.errstate(invalid="ignore"):
        near = np.linalg.norm(head - pred.head_mm, axis=2) <= np.where(rigid, p.accept_rigid_mm,
                                                                        p.accept_mm)
    return accept & (tri.valid & near)[None]
