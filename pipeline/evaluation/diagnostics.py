"""Diagnostics of the evaluation report beyond FORMATS.md §9: face-point motion and knot spacing.

Consumes what :func:`pipeline.evaluation.report.evaluate_corpus` accumulates over a corpus's test
utterances (measured face-point coordinates with their speech masks; correlation pools of PC
trajectories re-smoothed at several knot spacings); produces the report's extra keys
``face_point_motion`` (per Table 2 point: how much the measured coordinate moves during speech
against its jitter, and the phone-mean baseline's correlation) and ``smoothing_knots`` (PM per
knot spacing m, in frames, of :data:`KNOT_FACTORS`). The metrics it uses are
:mod:`pipeline.evaluation.metrics`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.evaluation.metrics import CorrelationPool, json_number, performance_measure

#: Knot spacings (frames) at which the report also re-smooths the raw synthesis, to show what
#: the paper's m = 3 removes (extra key ``smoothing_knots``, beyond FORMATS.md §9).
KNOT_FACTORS = (2, 3, 4, 6, 8)


@dataclass
class MotionStats:
    """How much a measured face-point coordinate moves during speech, against its jitter.

    ``std_mm``: the coordinate's standard deviation over speech frames, each utterance about its
    own mean (mean over the point's coordinates); ``jitter_mm``: an upper bound on white
    measurement noise, ``sqrt(mean(d²) / 1.5)`` of the second difference
    ``d_t = x_t − (x_{t−1} + x_{t+1}) / 2`` (for white noise of std σ, E d² = 1.5 σ²; real
    motion's curvature only adds to it).
    """
    sum_sq: float = 0.0
    frames: int = 0
    jitter_sq: float = 0.0
    jitter_frames: int = 0

    def add(self, values: np.ndarray, mask: np.ndarray) -> None:
        """Add one utterance's coordinates (T, C), speech mask (T,)."""
        v = np.where(np.asarray(mask, bool)[:, None], np.asarray(values, float), np.nan)
        ok = np.isfinite(v)
        if ok.sum() < 2:
            return
        self.sum_sq += float(np.nansum((v - np.nanmean(v, axis=0)) ** 2))
        self.frames += int(ok.sum())
        d = v[1:-1] - 0.5 * (v[:-2] + v[2:])
        self.jitter_sq += float(np.nansum(d ** 2))
        self.jitter_frames += int(np.isfinite(d).sum())

    def report(self) -> dict:

        std = np.sqrt(self.sum_sq / self.frames) if self.frames else np.nan
        jitter = np.sqrt(self.jitter_sq / self.jitter_frames / 1.5) if self.jitter_frames else np.nan
        return {"std_mm": json_number(std), "jitter_mm": json_number(jitter)}


def face_point_motion_report(motion: dict[str, MotionStats],
                             baseline_face: dict[str, CorrelationPool]) -> dict:
    """The report's ``face_point_motion``: per face point, :meth:`MotionStats.report` of the
    measured test coordinates plus ``phone_mean_test_smoothed``, the phone-mean baseline's
    mean test correlation (``None`` where undefined). Both dicts are keyed by the same points."""

    return {point: motion[point].report() | {
        "phone_mean_test_smoothed": json_number(_mean_cc(baseline_face[point]))} for point in motion}


def smoothing_knots_report(knots: dict[tuple[str, int], CorrelationPool],
                           eigenvalues: np.ndarray) -> dict:
    """The report's ``smoothing_knots``: PM (eq. 10) per knot spacing of :data:`KNOT_FACTORS`.

    ``knots[(split, m)]`` pools the correlations for split ``"test"``, ``"train"`` (raw synthesis
    re-smoothed every m frames) and ``"measured"`` (the measured test PCs smoothed the same way,
    against themselves); ``eigenvalues`` (K,) are the model's PCA eigenvalues, mm².
    """

    return {
        "knot_factor_m": list(KNOT_FACTORS),
        "test_smoothed": [json_number(performance_measure(knots[("test", m)].mean(), eigenvalues))
                          for m in KNOT_FACTORS],
        "train_smoothed": [json_number(performance_measure(knots[("train", m)].mean(), eigenvalues))
                           for m in KNOT_FACTORS],
        "measured_test": [json_number(performance_measure(knots[("measured", m)].mean(),
                                                          eigenvalues)) for m in KNOT_FACTORS]}


def _mean_cc(pool: CorrelationPool) -> float:
    """Mean over a pool's columns of their correlations; NaN when none is defined."""
    cc = pool.mean()
    return float(np.nanmean(cc)) if cc.size and np.any(np.isfinite(cc)) else float("nan")


def add_face_points(pools: dict, positions_mm: np.ndarray, measured, face_columns) -> None:
    for point, cols in face_columns.items():
        if cols:
            idx = np.array(cols)
            pools[point].add(positions_mm[:, idx[:, 0], idx[:, 1]],
                             measured.positions_mm[:, idx[:, 0], idx[:, 1]], mask=measured.speech)


def fill_gaps(pcs: np.ndarray) -> np.ndarray:
    """(T, K) with NaN rows filled by linear interpolation (held at the ends); all-NaN: zeros."""
    good = np.all(np.isfinite(pcs), axis=1)
    if good.all() or not good.any():
        return np.nan_to_num(pcs)
    t = np.arange(pcs.shape[0])
    return np.stack([np.interp(t, t[good], pcs[good, k]) for k in range(pcs.shape[1])], axis=1)
