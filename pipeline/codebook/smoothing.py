"""Smoothing of synthesized PC trajectories (the paper's section 3.6).

Consumes raw PC trajectories (T, K) at the video frames and a speech mask (T,); produces the
smoothed trajectories (T, K):

* each speech region (a run of speech frames) is replaced by its least-squares cubic B-spline
  approximation with a knot every ``m`` frames (the paper's "up-sampling factor" m = 3 of
  eq. 9; :func:`scipy.interpolate.make_lsq_spline`, interior knots at ``a + m, a + 2m, …``
  from the region's first frame ``a``, end knots repeated four times). A region too short for
  a cubic (< 4 frames) is kept as it is;
* silence stays at zero (the codebook's silence entries carry zero PCs);
* at every speech/silence boundary the boundary value is carried into the silence by the
  outer half of a Hamming window 200 ms wide on that side, rescaled to fall from 1 at the
  boundary frame to exactly 0 after ``round(0.2 · fps)`` frames:
  ``h(s) = (0.54 + 0.46 cos(π s / n) − 0.08) / 0.92``, s = 0 … n. Where two transitions meet in
  a short pause their contributions add.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline

from pipeline.codebook.params import KNOT_FACTOR_M, TRANSITION_S
from pipeline.core.errors import FacelabError


def _check_m(knot_factor_m) -> int:
    if isinstance(knot_factor_m, bool) or not isinstance(knot_factor_m, (int, np.integer)) \
            or knot_factor_m < 1:
        raise FacelabError(f"knot spacing m is {knot_factor_m!r}; expected a whole number of "
                           f"frames ≥ 1", field="knot_factor_m")
    return int(knot_factor_m)


def fit_speech_spline(values: np.ndarray, *, knot_factor_m: int = KNOT_FACTOR_M) -> BSpline:
    """Least-squares cubic B-spline through samples at x = 0 … n−1 with a knot every m samples.

    Parameters
    ----------
    values : (n,) or (n, K), n ≥ 4

    Returns
    -------
    BSpline
        Evaluate at x (frames from the first sample); C2 everywhere inside [0, n − 1].
    """
    m = _check_m(knot_factor_m)
    y = np.asarray(values, dtype=np.float64)
    n = y.shape[0]
    if n < 4:
        raise FacelabError(f"has {n} samples; a cubic spline needs at least 4", field="values")
    x = np.arange(n, dtype=np.float64)
    interior = np.arange(m, n - 1, m, dtype=np.float64)
    knots = np.concatenate([np.zeros(4), interior, np.full(4, n - 1.0)])
    return make_lsq_spline(x, y, knots, k=3)


def speech_regions(speech: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), …]`` half-open frame ranges of the runs of True in ``speech`` (T,)."""
    s = np.concatenate([[False], np.asarray(speech, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(s.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def half_hamming(n: int) -> np.ndarray:
    """(n + 1,) taper from 1 (s = 0, the boundary frame) to 0 (s = n), the outer half of a
    Hamming window rescaled to end at zero."""
    s = np.arange(n + 1)
    h = (0.54 + 0.46 * np.cos(np.pi * s / max(n, 1)) - 0.08) / 0.92
    h[-1] = 0.0 if n > 0 else 1.0                   # exactly zero, not a rounding residue
    return h


def smooth_pcs(pcs: np.ndarray, speech: np.ndarray, *, fps: float = 30.0,
               knot_factor_m: int = KNOT_FACTOR_M, transition_s: float = TRANSITION_S) -> np.ndarray:
    """Smooth PC trajectories over speech regions; silence at zero with half-Hamming transitions.

    Parameters
    ----------
    pcs : (T, K)
        Raw synthesized PCs at the video frames.
    speech : (T,) bool
        True on speech frames (not ``sil``).
    fps
        Video frame rate, Hz (sets the transition length in frames).
    knot_factor_m
        Knot spacing m of the least-squares spline, frames (the paper's 3).
    transition_s
        Width of the transitions into silence, s (the paper's 200 ms).

    Returns
    -------
    (T, K) smoothed PCs: zero on silence frames except inside the transitions.
    """
    y = np.asarray(pcs, dtype=np.float64)
    speech = np.asarray(speech, dtype=bool)
    if y.ndim != 2 or speech.shape != (y.shape[0],):
        raise FacelabError(f"pcs {y.shape} and speech {speech.shape} must be (T, K) and (T,)",
                           field="pcs")
    if not (fps > 0 and transition_s >= 0):
        raise FacelabError(f"fps {fps!r} must be > 0 and transition_s {transition_s!r} ≥ 0",
                           field="fps")
    m = _check_m(knot_factor_m)
    out = np.zeros_like(y)
    n_tr = int(round(transition_s * fps))
    taper = half_hamming(n_tr)[1:]                       # s = 1 … n
    regions = speech_regions(speech)
    for a, b in regions:
        if b - a >= 4:
            out[a:b] = fit_speech_spline(y[a:b], knot_factor_m=m)(np.arange(b - a, dtype=float))
        else:
            out[a:b] = y[a:b]
    ramps = np.zeros_like(y)
    starts = [a for a, _ in regions] + [y.shape[0]]
    stops = [0] + [b for _, b in regions]
    for k, (a, b) in enumerate(regions):
        if n_tr == 0:
            break
        after = np.arange(b, min(b + n_tr, starts[k + 1]))
        ramps[after] += out[b - 1][None] * taper[after - b][:, None]
        before = np.arange(max(a - n_tr, stops[k]), a)
        ramps[before] += out[a][None] * taper[a - 1 - before][:, None]
    return np.where(speech[:, None], out, ramps)
