"""Head-motion removal: per-frame rigid fit of the rigid markers, and the inverse of eq. 1.

Paper, section 2: the rigid markers move with the head only, so in frame f their positions
``p_i = R r_i + T`` (eq. 1) with ``r_i`` their positions in the neutral reference frame. R and
T are found by Arun, Huang & Blostein's SVD method (least squares, with the reflection guard)
and every marker is mapped back by the inverse transformation.

Consumes rig-frame marker positions ``(N, M, 3)`` (left camera: x right, y down, z forward,
mm; NaN = missing), e.g. :attr:`pipeline.tracking.triangulation.Triangulated.positions_mm`, the rigid
markers' indices and optionally the layout's neutral positions (``markers.toml``, head frame).
Produces :class:`HeadMotionResult`: positions in the head frame of FORMATS.md (MPEG-4: +x
toward the face's own left, +y up, +z out of the face; origin = centroid of the rigid markers
in the neutral frame) and the head pose per frame, which :func:`write_head_pose_csv` writes
(``frame,rvec_x,rvec_y,rvec_z,t_x_mm,t_y_mm,t_z_mm,residual_mm``) and
:func:`read_head_pose_csv` reads.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike

import numpy as np
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.common import csv_text, read_csv_rows

HEAD_POSE_HEADER = ["frame", "rvec_x", "rvec_y", "rvec_z", "t_x_mm", "t_y_mm", "t_z_mm",
                    "residual_mm"]
MIN_RIGID = 3
#: Head axes in the rig frame for a face looking squarely into the rig (no layout given):
#: head +x = rig +x, head +y = rig −y, head +z = rig −z.
FACING_RIG = np.diag([1.0, -1.0, -1.0])


def rigid_fit(reference: np.ndarray, current: np.ndarray, *, weights: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares rigid motion ``current ≈ R @ reference + t`` (Arun et al. 1987; eq. 1).

    The SVD of the weighted cross-covariance ``H = Σ w (r − r̄)(p − p̄)ᵀ = U S Vᵀ`` gives
    ``R = V Uᵀ``; when ``det(V Uᵀ) < 0`` (coplanar points, or noise on a near-degenerate set)
    the singular vector of the smallest singular value is flipped, ``R = V diag(1, 1, −1) Uᵀ``,
    which is the best proper rotation. Vectorised over frames.

    Parameters
    ----------
    reference : (K, 3) or (N, K, 3) reference positions ``r_i``, mm
    current : (K, 3) or (N, K, 3) current positions ``p_i``, mm
    weights : (K,) or (N, K), optional
        Non-negative weight per point (default 1). A point that is NaN in either set gets
        weight 0: the fit uses the rest.

    Returns
    -------
    R : (3, 3) or (N, 3, 3) rotation matrices
    t : (3,) or (N, 3) translations, mm
    rms_mm : () or (N,) weighted RMS distance of ``R r + t`` from ``p`` over the points used, mm.
        All NaN for a frame with fewer than three usable points, or with points on a line.
    """
    ref = np.asarray(reference, dtype=float)
    cur = np.asarray(current, dtype=float)
    single = ref.ndim == 2 and cur.ndim == 2
    if ref.shape[-1:] != (3,) or cur.shape[-1:] != (3,) or ref.ndim not in (2, 3) \
            or cur.ndim not in (2, 3) or ref.shape[-2] != cur.shape[-2]:
        raise FacelabError(f"reference and current have shapes {ref.shape} and {cur.shape}; "
                           f"expected (K, 3) or (N, K, 3) with the same K",
                           field="reference, current")
    ref, cur = np.broadcast_arrays(ref if ref.ndim == 3 else ref[None],
                                   cur if cur.ndim == 3 else cur[None])
    w = np.ones(ref.shape[:2]) if weights is None else np.asarray(weights, dtype=float)
    if w.shape not in (ref.shape[1:2], ref.shape[:2]) or np.any(~np.isfinite(w)) or np.any(w < 0):
        raise FacelabError(f"weights have shape {w.shape}; expected (K,) or (N, K) of finite "
                           f"values ≥ 0 for points of shape {ref.shape}", field="weights")
    w = np.broadcast_to(w, ref.shape[:2]).copy()
    usable = np.isfinite(ref).all(axis=2) & np.isfinite(cur).all(axis=2) & (w > 0)
    w[~usable] = 0.0
    ref0, cur0 = np.where(usable[..., None], ref, 0.0), np.where(usable[..., None], cur, 0.0)
    total = w.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        c_ref = np.einsum("nk,nki->ni", w, ref0) / total[:, None]
        c_cur = np.einsum("nk,nki->ni", w, cur0) / total[:, None]
    ok = usable.sum(axis=1) >= MIN_RIGID
    c_ref[~ok], c_cur[~ok] = 0.0, 0.0
    a, b = ref0 - c_ref[:, None], cur0 - c_cur[:, None]
    H = np.einsum("nk,nki,nkj->nij", w, a, b)
    U, S, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, 1, 2)))
    d[d == 0] = 1.0
    V[:, :, 2] *= d[:, None]                        # the reflection guard
    R = V @ np.swapaxes(U, 1, 2)
    t = c_cur - np.einsum("nij,nj->ni", R, c_ref)
    ok &= S[:, 1] > 1e-12 * np.maximum(S[:, 0], 1e-300)   # points on a line: no unique rotation
    resid = np.einsum("nij,nkj->nki", R, ref0) + t[:, None] - cur0
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.sqrt(np.einsum("nk,nk->n", w, np.sum(resid ** 2, axis=2)) / total)
    R[~ok], t[~ok], rms[~ok] = np.nan, np.nan, np.nan
    return (R[0], t[0], rms[0]) if single else (R, t, rms)


@dataclass(frozen=True)
class HeadMotionResult:
    """Head-stabilised positions and the head pose per frame.

    Attributes
    ----------
    positions_head_mm : (N, M, 3) positions in the head frame (FORMATS.md), mm; NaN where the
        marker or the frame's head pose is missing.
    rotvec : (N, 3) rotation vector of the head-frame → rig-frame rotation, rad
        (``X_rig = R(rotvec) X_head + translation_mm``); NaN where the fit failed.
    translation_mm : (N, 3) rig-frame position of the head-frame origin, mm.
    residual_mm : (N,) RMS residual of the rigid fit over the rigid markers used, mm.
    head_axes : (3, 3) the head axes in the rig frame at the neutral frame (columns x, y, z).
    origin_rig_mm : (3,) the head-frame origin in the rig frame at the neutral frame, mm.
    """
    positions_head_mm: np.ndarray
    rotvec: np.ndarray
    translation_mm: np.ndarray
    residual_mm: np.ndarray
    head_axes: np.ndarray
    origin_rig_mm: np.ndarray

    @property
    def positions_head(self) -> np.ndarray:
        """Alias of :attr:`positions_head_mm`, (N, M, 3) mm."""
        return self.positions_head_mm

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Head pose ``R`` (N, 3, 3) and ``t`` (N, 3) mm: ``X_rig = R @ X_head + t``."""
        R = np.full((self.rotvec.shape[0], 3, 3), np.nan)
        ok = np.isfinite(self.rotvec).all(axis=1)
        if ok.any():
            R[ok] = Rotation.from_rotvec(self.rotvec[ok]).as_matrix()
        return R, self.translation_mm.copy()


def _check_positions(positions_rig_mm, rigid_indices, neutral_frame, layout_neutral_mm):
    p = np.asarray(positions_rig_mm, dtype=float)
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] == 0:
        raise FacelabError(f"positions have shape {p.shape}; expected (N, M, 3) with N ≥ 1",
                           field="positions_rig_mm")
    idx = np.asarray(rigid_indices, dtype=int).ravel()
    if idx.size < MIN_RIGID or len(set(idx.tolist())) != idx.size or np.any(idx < 0) \
            or np.any(idx >= p.shape[1]):
        raise FacelabError(f"rigid markers {idx.tolist()} must be at least {MIN_RIGID} distinct "
                           f"indices below {p.shape[1]}", field="rigid_indices")
    if not 0 <= int(neutral_frame) < p.shape[0]:
        raise FacelabError(f"is {neutral_frame}; the take has {p.shape[0]} frames",
                           field="neutral_frame")
    if layout_neutral_mm is not None:
        layout = np.asarray(layout_neutral_mm, dtype=float)
        if layout.shape != (p.shape[1], 3) or not np.all(np.isfinite(layout)):
            raise FacelabError(f"layout neutral positions have shape {layout.shape}; expected "
                               f"({p.shape[1]}, 3) finite values", field="layout_neutral_mm")
    return p, idx


def _head_axes(reference, layout_rigid):
    """(3, 3) head axes in the rig frame, from the layout's rigid neutral positions if given."""
    if layout_rigid is None:
        return FACING_RIG.copy()
    use = np.isfinite(reference).all(axis=1)
    lay = layout_rigid - layout_rigid[use].mean(axis=0)
    R, _, _ = rigid_fit(lay, reference - np.nanmean(reference[use], axis=0))
    if not np.all(np.isfinite(R)):
        raise FacelabError("the layout's rigid markers lie on a line; they cannot fix the head axes",
                           field="layout_neutral_mm")
    return R


def remove_head_motion(positions_rig_mm: np.ndarray, rigid_indices, *, neutral_frame: int = 0,
                       layout_neutral_mm: np.ndarray | None = None,
                       max_marker_residual_mm: float | None = 3.0,
                       smooth_frames: int = 0) -> HeadMotionResult:
    """Remove head motion: positions in the head frame, with the head pose per frame.

    With ``r_i`` the rigid markers in the neutral frame, each frame's ``R_f, T_f`` (eq. 1,
    :func:`rigid_fit`) is inverted: ``s = R_fᵀ (p − T_f)`` is the marker as it would be with
    the head in its neutral pose. The head frame is then ``x_head = Aᵀ (s − c)`` with ``c`` the
    centroid of the rigid markers in the neutral frame and ``A`` the head axes in the rig
    frame: the rotation that best fits the layout's neutral rigid positions (head frame) to the
    measured ones (Arun, rotation only), exact for a head that does not face the rig squarely;
    without a layout, a head facing the rig (:data:`FACING_RIG`).

    Parameters
    ----------
    positions_rig_mm : (N, M, 3) rig-frame positions, mm; NaN = missing
    rigid_indices : (K,) indices of the rigid markers (K ≥ 3), e.g. ``layout.rigid_indices``
    neutral_frame : frame that shows the neutral face (``recording.toml``'s ``neutral_frame``)
    layout_neutral_mm : (M, 3), optional
        The layout's neutral positions in the head frame (``MarkerLayout.neutral_mm``).
    max_marker_residual_mm : float or None
        After the fit, a rigid marker farther than this from its fitted position is dropped and
        the frame refitted on the rest (if ≥ 3 remain): one bad track does not tilt the head.
        None: keep every marker.
    smooth_frames : int
        0 (default, the paper's method): each frame's pose on its own. An odd window of 5 or
        more: the pose (rotation vector and translation of eq. 1) is smoothed over time with a
        quadratic Savitzky–Golay filter of that many frames before it is removed, which averages
        out the tracking noise of the rigid markers (the head is a heavy body: its motion has
        little energy above a few hertz). Runs of frames shorter than the window are kept as
        they are.

    Returns
    -------
    HeadMotionResult
        Frames whose fit fails (fewer than three rigid markers) are NaN throughout.

    Raises
    ------
    FacelabError
        Bad shapes or indices, or fewer than three rigid markers seen in the neutral frame.
    """
    p, idx = _check_positions(positions_rig_mm, rigid_indices, neutral_frame, layout_neutral_mm)
    reference = p[int(neutral_frame), idx]
    if np.isfinite(reference).all(axis=1).sum() < MIN_RIGID:
        raise FacelabError(f"frame {neutral_frame} shows {np.isfinite(reference).all(axis=1).sum()} "
                           f"of the rigid markers; at least {MIN_RIGID} are needed as the "
                           f"reference", field="neutral_frame")
    current = p[:, idx]
    R, T, rms = rigid_fit(reference, current)
    if max_marker_residual_mm is not None:
        R, T, rms = _refit_without_outliers(reference, current, R, T, rms, max_marker_residual_mm)
    if smooth_frames:
        R, T = _smooth_pose(R, T, smooth_frames)
        fitted = np.einsum("nij,kj->nki", R, reference) + T[:, None]
        d2 = np.sum((fitted - current) ** 2, axis=2)
        rms = np.sqrt(np.nanmean(np.where(np.isfinite(d2), d2, np.nan), axis=1))
    layout_rigid = None if layout_neutral_mm is None else np.asarray(layout_neutral_mm, float)[idx]
    A = _head_axes(reference, layout_rigid)
    c = np.nanmean(reference[np.isfinite(reference).all(axis=1)], axis=0)
    R_head = R @ A                                            # head frame -> rig frame
    t_head = np.einsum("nij,j->ni", R, c) + T
    heads = np.einsum("nji,nmj->nmi", R_head, p - t_head[:, None])
    ok = np.isfinite(R_head).all(axis=(1, 2))
    rotvec = np.full((p.shape[0], 3), np.nan)
    if ok.any():
        rotvec[ok] = Rotation.from_matrix(R_head[ok]).as_rotvec()
    return HeadMotionResult(positions_head_mm=heads, rotvec=rotvec, translation_mm=t_head,
                            residual_mm=rms, head_axes=A, origin_rig_mm=c)


def _smooth_pose(R: np.ndarray, T: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Savitzky–Golay smoothing (order 2) of per-frame poses over runs of finite frames."""

    if window < 5 or window % 2 == 0:
        raise FacelabError(f"is {window}; expected 0 or an odd number of frames >= 5",
                           field="smooth_frames")
    ok = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(T).all(axis=1)
    R, T = R.copy(), T.copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        if stop - start < window:
            continue
        rotvec = Rotation.from_matrix(R[start:stop]).as_rotvec()
        rotvec = savgol_filter(rotvec, window, 2, axis=0, mode="interp")
        R[start:stop] = Rotation.from_rotvec(rotvec).as_matrix()
        T[start:stop] = savgol_filter(T[start:stop], window, 2, axis=0, mode="interp")
    return R, T


def _refit_without_outliers(reference, current, R, T, rms, limit_mm):
    """Drop, per frame, the worst rigid marker when it is off by more than ``limit_mm``; refit."""
    if not (np.isfinite(limit_mm) and limit_mm > 0):
        raise FacelabError(f"is {limit_mm!r}; expected a distance > 0 mm or None",
                           field="max_marker_residual_mm")
    fitted = np.einsum("nij,kj->nki", R, reference) + T[:, None]
    dist = np.linalg.norm(fitted - current, axis=2)                  # (N, K), NaN if unseen
    seen = np.isfinite(dist)
    worst = np.argmax(np.where(seen, dist, -1.0), axis=1)
    frames = np.flatnonzero((np.nanmax(np.where(seen, dist, -1.0), axis=1) > limit_mm)
                            & (seen.sum(axis=1) > MIN_RIGID))
    if frames.size == 0:
        return R, T, rms
    weights = np.ones((frames.size, reference.shape[0]))
    weights[np.arange(frames.size), worst[frames]] = 0.0
    R2, T2, rms2 = rigid_fit(reference, current[frames], weights=weights)
    R, T, rms = R.copy(), T.copy(), rms.copy()
    R[frames], T[frames], rms[frames] = R2, T2, rms2
    return R, T, rms


def _cell(value: float) -> str:
    return "" if np.isnan(value) else repr(float(value))


def write_head_pose_csv(path: str | PathLike, result: HeadMotionResult) -> None:
    """Write the head pose per frame, ``frame,rvec_x,rvec_y,rvec_z,t_x_mm,t_y_mm,t_z_mm,residual_mm``.

    One row per frame of ``result``; rotation vectors in rad and translations in mm of the
    head-frame → rig-frame pose (``X_rig = R(rvec) X_head + t``); NaN as empty cells. Atomic.
    """
    rows = ([f] + [_cell(v) for v in (*result.rotvec[f], *result.translation_mm[f],
                                     result.residual_mm[f])]
            for f in range(result.rotvec.shape[0]))
    write_text_atomic(path, csv_text(HEAD_POSE_HEADER, rows))


def read_head_pose_csv(path: str | PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a head pose CSV written by :func:`write_head_pose_csv`.

    Returns
    -------
    rotvec : (N, 3) rad
    translation_mm : (N, 3) mm
    residual_mm : (N,) mm
        Empty cells are NaN.

    Raises
    ------
    FacelabError
        Wrong header, a frame out of sequence, or a cell that is not a number.
    """
    rows = read_csv_rows(path, HEAD_POSE_HEADER)
    values = np.full((len(rows), 7), np.nan)
    for i, (line, row) in enumerate(rows):
        if row[0].strip() != str(i):
            raise FacelabError(f"frame is {row[0]!r}; expected {i} (frames are numbered 0, 1, 2, …)",
                               path=path, field=f"line {line}")
        for j, cell in enumerate(row[1:]):
            if cell.strip().lower() in ("", "nan"):
                continue
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise FacelabError(f"{HEAD_POSE_HEADER[j + 1]} is {cell!r}; expected a number or "
                                   f"empty", path=path, field=f"line {line}") from None
    return values[:, :3], values[:, 3:6], values[:, 6]
