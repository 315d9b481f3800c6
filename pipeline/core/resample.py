"""Resampling of per-camera-frame data onto the uniform audio clock of a C3D file.

A recording's frame pairs are captured at the times of ``frames.csv`` (``t_left``, ``t_right``
in seconds on the audio clock; FORMATS.md §3), which jitter and may drop frames; frame k of a
C3D file is at ``k / RATE`` seconds on the same clock (FORMATS.md §4). This module moves
trajectories from the first onto the second.

Consumes ``(N, M, D)`` per-frame values (positions in mm, NaN = missing) and ``(N, 2)`` or
``(N,)`` frame times; produces :class:`Resampled` trajectories on ``k / fps`` by linear
interpolation that never bridges a missing sample unless asked (``max_gap_s``), and per-sample
quality values (tracking score, reprojection error, source) by nearest neighbour.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError

#: Two times closer than this are the same instant, s.
TIME_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class Resampled:
    """Trajectories on the uniform clock.

    Attributes
    ----------
    times_s : (K,) output frame times ``k / fps``, s
    positions_mm : (K, M, D) interpolated values (mm for positions); NaN where no sample
        bracketed the time, or where a bracketing sample was missing
    bridged : (K, M) True where the value was interpolated across a gap of missing samples
        (only with ``max_gap_s > 0``): the C3D quality source ``interpolated``
    """
    times_s: np.ndarray
    positions_mm: np.ndarray
    bridged: np.ndarray


def frame_times(frame_times_s: np.ndarray) -> np.ndarray:
    """(N,) time of each frame pair, s: the mean of ``t_left`` and ``t_right`` when (N, 2).

    Raises
    ------
    FacelabError
        When the times are not finite and strictly increasing.
    """
    t = np.asarray(frame_times_s, dtype=float)
    if t.ndim == 2 and t.shape[1] == 2:
        t = t.mean(axis=1)
    if t.ndim != 1 or t.size == 0:
        raise FacelabError(f"frame times have shape {np.shape(frame_times_s)}; expected (N, 2) "
                           f"t_left, t_right or (N,)", field="frame_times_s")
    if not np.all(np.isfinite(t)):
        raise FacelabError(f"frame time of frame {int(np.flatnonzero(~np.isfinite(t))[0])} is "
                           f"not a finite number", field="frame_times_s")
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise FacelabError(f"frame {k + 1} at {t[k + 1]:g} s is not after frame {k} at {t[k]:g} s "
                           f"(times must increase)", field="frame_times_s")
    return t


def output_times(times_s: np.ndarray, *, fps: float, n_frames: int | None = None) -> np.ndarray:
    """(K,) output clock ``k / fps``; by default every k with ``k / fps`` up to the last frame."""
    if not (np.isfinite(fps) and fps > 0):
        raise FacelabError(f"is {fps!r}; expected a frame rate > 0 Hz", field="fps")
    if n_frames is None:
        last = times_s[-1] * fps + TIME_TOLERANCE_S * fps
        n_frames = int(np.floor(last)) + 1 if last >= 0 else 0
    if int(n_frames) != n_frames or n_frames < 0:
        raise FacelabError(f"is {n_frames!r}; expected a whole number ≥ 0", field="n_frames")
    return np.arange(int(n_frames)) / float(fps)


def _check_values(values, t: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(values)
    if v.ndim < 1 or v.shape[0] != t.size:
        raise FacelabError(f"has shape {v.shape}; expected {t.size} frames on axis 0 (one per "
                           f"row of frames.csv)", field=name)
    return v


def resample_positions(positions_mm: np.ndarray, frame_times_s: np.ndarray, *, fps: float,
                       n_frames: int | None = None, max_gap_s: float = 0.0) -> Resampled:
    """Linearly interpolate per-frame trajectories onto ``k / fps``, keeping gaps as NaN.

    Output time τ takes the value of a frame at τ, or interpolates linearly between the
    frames either side of τ. A missing sample (NaN in any of the D coordinates) is never
    bridged: both neighbours must be present, unless the two present samples around the gap
    are at most ``max_gap_s`` apart. Times before the first or after the last frame are NaN
    (no extrapolation).

    Parameters
    ----------
    positions_mm : (N, M, D) values per camera frame (mm for positions); NaN = missing
    frame_times_s : (N, 2) ``t_left, t_right`` from frames.csv (their mean is used), or (N,), s
    fps : output rate, Hz (the C3D POINT:RATE)
    n_frames : number of output frames K (default: up to the last camera frame)
    max_gap_s : longest interval between two present samples to interpolate across, s;
        0 = never bridge a missing sample

    Returns
    -------
    Resampled
    """
    t = frame_times(frame_times_s)
    v = _check_values(positions_mm, t, "positions_mm").astype(float)
    if v.ndim != 3:
        raise FacelabError(f"has shape {v.shape}; expected (N, M, D)", field="positions_mm")
    if not (np.isfinite(max_gap_s) and max_gap_s >= 0):
        raise FacelabError(f"is {max_gap_s!r}; expected a duration ≥ 0 s", field="max_gap_s")
    tau = output_times(t, fps=fps, n_frames=n_frames)
    out = np.full((tau.size,) + v.shape[1:], np.nan)
    bridged = np.zeros((tau.size, v.shape[1]), dtype=bool)
    present = np.isfinite(v).all(axis=2)                          # (N, M)
    for m in range(v.shape[1]):
        idx = np.flatnonzero(present[:, m])
        if idx.size == 0:
            continue
        out[:, m], bridged[:, m] = _interpolate_one(t, v[idx, m], idx, tau, max_gap_s)
    return Resampled(times_s=tau, positions_mm=out, bridged=bridged)


def _interpolate_one(t, values, idx, tau, max_gap_s):
    """Interpolate one marker's present samples ``values`` (P, D) at frames ``idx`` onto tau."""
    tv = t[idx]
    p = np.searchsorted(tv, tau + TIME_TOLERANCE_S, side="right") - 1    # last present ≤ τ
    out = np.full((tau.size, values.shape[1]), np.nan)
    bridged = np.zeros(tau.size, dtype=bool)
    has_p = p >= 0
    exact = has_p & (np.abs(tau - tv[np.maximum(p, 0)]) <= TIME_TOLERANCE_S)
    out[exact] = values[p[exact]]
    inner = has_p & ~exact & (p + 1 < idx.size)
    pi, qi = p[inner], p[inner] + 1
    adjacent = idx[qi] - idx[pi] == 1
    short = (tv[qi] - tv[pi] <= max_gap_s + TIME_TOLERANCE_S) & (max_gap_s > 0)
    use = adjacent | short
    w = ((tau[inner] - tv[pi]) / (tv[qi] - tv[pi]))[:, None]
    rows = np.flatnonzero(inner)[use]
    out[rows] = (1 - w[use]) * values[pi[use]] + w[use] * values[qi[use]]
    bridged[rows] = ~adjacent[use]
    return out, bridged


def resample_nearest(values: np.ndarray, frame_times_s: np.ndarray, *, fps: float,
                     n_frames: int | None = None, fill=np.nan) -> np.ndarray:
    """Per-sample values (score, reprojection error, source) at the nearest frame to ``k / fps``.

    Parameters
    ----------
    values : (N, ...) any dtype, one row per camera frame
    frame_times_s : (N, 2) or (N,) frame times, s (as :func:`resample_positions`)
    fps, n_frames : the output clock (as :func:`resample_positions`)
    fill : value for output times before the first or after the last frame
        (NaN; use ``"missing"`` for the quality source)

    Returns
    -------
    (K, ...) ndarray of the dtype of ``values`` (object/str arrays keep theirs)
    """
    t = frame_times(frame_times_s)
    v = _check_values(values, t, "values")
    tau = output_times(t, fps=fps, n_frames=n_frames)
    j = np.clip(np.searchsorted(t, tau), 1, max(t.size - 1, 1))
    if t.size == 1:
        nearest = np.zeros(tau.size, dtype=int)
    else:
        nearest = np.where(np.abs(tau - t[j - 1]) <= np.abs(t[j] - tau), j - 1, j)
    inside = (tau >= t[0] - TIME_TOLERANCE_S) & (tau <= t[-1] + TIME_TOLERANCE_S)
    out = v[nearest]
    if not inside.all():
        if out.dtype.kind in "iub" and isinstance(fill, float):
            out = out.astype(float)
        elif out.dtype.kind == "U" and isinstance(fill, str) and len(fill) > out.dtype.itemsize // 4:
            out = out.astype(f"U{len(fill)}")
        out = out.copy()
        out[~inside] = fill
    return out
