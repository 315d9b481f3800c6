"""The evaluation's metrics (paper section 5, eq. 10): correlations, PM, RMSE, speech frames.

Consumes predicted and measured trajectories (T, K) with their speech masks; produces per-column
correlations (:func:`correlation_columns`), correlations pooled over utterances
(:class:`CorrelationPool`), the performance measure PM of eq. 10 (:func:`performance_measure`),
RMSE sums (:func:`rmse_accumulate`) and the per-split scores of the report (:class:`SplitScores`).
Conventions are those of :mod:`pipeline.evaluation.report` (FORMATS.md §9).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import SILENCE

#: Labels that are not speech: as in synthesis, only ``sil`` (a short pause ``sp`` between words
#: lies inside the speech region that the smoothing spans and the codebook models).
SILENT_LABELS = frozenset({SILENCE})
SPLITS = ("train_raw", "train_smoothed", "test_raw", "test_smoothed")
#: Table 2's face points: name -> (fdp ids or a prefix ending in ".", axis 0=x 1=y 2=z).
FACE_POINTS = {
    "upper_lip_y": (("8.1",), 1),
    "lower_lip_y": (("8.2",), 1),
    "lip_z": (("8.",), 2),
    "lip_corners_x": (("8.3", "8.4"), 0),
}


# ----------------------------------------------------------------------------- metrics
def correlation_columns(predicted: np.ndarray, measured: np.ndarray, *,
                        mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation of each column of two trajectories of one utterance.

    Parameters
    ----------
    predicted, measured : (T, C) or (T,)
        Synthesized and measured signals; NaN = missing.
    mask : (T,) bool, optional
        Frames to use (the speech frames); all frames when omitted.

    Returns
    -------
    cc : (C,)
        Correlation per column over the frames where ``mask`` holds and both values are
        finite; NaN where it is undefined (fewer than 2 frames or a constant signal).
    n : (C,) int
        Frames used per column (0 where ``cc`` is NaN), the weight of this utterance.
    """
    p = np.asarray(predicted, dtype=float)
    m = np.asarray(measured, dtype=float)
    if p.ndim == 1:
        p, m = p[:, None], m[:, None]
    if p.shape != m.shape or p.ndim != 2:
        raise FacelabError(f"predicted shape {p.shape} and measured shape {m.shape} differ; "
                           "expected two (T, C) arrays")
    valid = np.isfinite(p) & np.isfinite(m)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (p.shape[0],):
            raise FacelabError(f"mask has shape {mask.shape}; expected ({p.shape[0]},)")
        valid &= mask[:, None]
    n = valid.sum(axis=0)
    safe_n = np.maximum(n, 1)
    p0, m0 = np.where(valid, p, 0.0), np.where(valid, m, 0.0)
    dp = np.where(valid, p - p0.sum(axis=0) / safe_n, 0.0)
    dm = np.where(valid, m - m0.sum(axis=0) / safe_n, 0.0)
    sxy, sxx, syy = (dp * dm).sum(axis=0), (dp * dp).sum(axis=0), (dm * dm).sum(axis=0)
    scale = np.sqrt(sxx * syy)
    tiny = 1e-12 * np.maximum(np.sqrt(sxx), 1e-300) * np.maximum(np.sqrt(syy), 1e-300) + 1e-300
    defined = (n >= 2) & (scale > tiny) & (sxx > 1e-20 * safe_n) & (syy > 1e-20 * safe_n)
    cc = np.where(defined, sxy / np.where(defined, scale, 1.0), np.nan)
    return np.clip(cc, -1.0, 1.0), np.where(defined, n, 0).astype(int)


@dataclass
class CorrelationPool:
    """Accumulates per-utterance correlations, weighted by frame count (FORMATS.md §9)."""
    weighted_sum: np.ndarray | None = None
    weights: np.ndarray | None = None
    utterances: int = 0

    def add(self, predicted: np.ndarray, measured: np.ndarray, *, mask=None) -> np.ndarray:
        """Add one utterance; return its per-column correlations (C,)."""
        cc, n = correlation_columns(predicted, measured, mask=mask)
        if self.weighted_sum is None:
            self.weighted_sum, self.weights = np.zeros(cc.shape), np.zeros(cc.shape)
        self.weighted_sum += np.where(n > 0, cc * n, 0.0)
        self.weights += n
        self.utterances += 1
        return cc

    def mean(self) -> np.ndarray:
        """(C,) frame-count-weighted mean correlation; NaN where no utterance defined one."""
        if self.weights is None:
            return np.array([])
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.weights > 0, self.weighted_sum / np.maximum(self.weights, 1), np.nan)


def performance_measure(cc_per_pc: np.ndarray, eigenvalues: np.ndarray) -> float:
    """The paper's PM (eq. 10): ``Σ e_k P_k / Σ e_k``.

    Parameters
    ----------
    cc_per_pc : (K,)
        Correlation P_k of synthesized and measured PC k; NaN (undefined) PCs are left out of
        both sums.
    eigenvalues : (K,)
        PCA eigenvalues e_k (variance of PC k, mm²).

    Returns
    -------
    float
        PM in [−1, 1]; NaN when no PC has a defined correlation.
    """
    cc = np.asarray(cc_per_pc, dtype=float)
    e = np.asarray(eigenvalues, dtype=float)
    if cc.shape != e.shape or cc.ndim != 1:
        raise FacelabError(f"{cc.shape[0] if cc.ndim else cc} correlations for "
                           f"{e.shape} eigenvalues; expected one per PC")
    if np.any(e < 0) or not np.all(np.isfinite(e)):
        raise FacelabError(f"eigenvalues must be finite and ≥ 0, got {e}")
    ok = np.isfinite(cc)
    total = e[ok].sum()
    return float(np.dot(e[ok], cc[ok]) / total) if total > 0 else float("nan")


def face_point_columns(names: tuple[str, ...] | list[str], fdps: dict[str, str]
                       ) -> dict[str, list[tuple[int, int]]]:
    """Table 2's coordinates as (marker index, axis) pairs, found through ``fdp`` ids.

    Parameters
    ----------
    names : (M,)
        Marker names in the order of the position arrays.
    fdps : dict
        Marker name -> MPEG-4 feature point id (``""`` for none), e.g. from ``markers.toml``.

    Returns
    -------
    dict
        ``upper_lip_y`` = y of 8.1, ``lower_lip_y`` = y of 8.2, ``lip_z`` = z of every 8.x,
        ``lip_corners_x`` = x of 8.3 and 8.4; a face point whose markers are absent maps to [].
    """
    columns: dict[str, list[tuple[int, int]]] = {}
    for point, (ids, axis) in FACE_POINTS.items():
        picks = []
        for index, name in enumerate(names):
            fdp = fdps.get(name, "")
            if any(fdp.startswith(i) if i.endswith(".") else fdp == i for i in ids) and fdp:
                picks.append((index, axis))
        columns[point] = picks
    return columns


def speech_mask(phones, times_s: np.ndarray, *, pauses=SILENT_LABELS) -> np.ndarray:
    """(T,) bool: frames at ``times_s`` that fall inside a phone whose label is not in
    ``pauses`` (default: ``sil`` only, as synthesis and smoothing define speech).

    ``phones`` is a sequence of intervals with ``start_s``, ``end_s``, ``label``
    (``Alignment.phones``); a frame at a boundary belongs to the later phone.
    """
    times_s = np.asarray(times_s, dtype=float)
    if not phones:
        return np.zeros(times_s.shape, dtype=bool)
    starts = np.array([p.start_s for p in phones])
    ends = np.array([p.end_s for p in phones])
    is_speech = np.array([p.label not in pauses for p in phones])
    index = np.clip(np.searchsorted(starts, times_s, side="right") - 1, 0, len(phones) - 1)
    return is_speech[index] & (times_s >= starts[0]) & (times_s < ends[-1])


def rmse_accumulate(predicted_mm: np.ndarray, measured_mm: np.ndarray, mask: np.ndarray
                    ) -> tuple[float, int]:
    """Sum of squared 3-D distances and the number of (frame, marker) samples used.

    ``predicted_mm``, ``measured_mm``: (T, S, 3) positions of the speech markers, mm;
    ``mask`` (T,) bool speech frames. Samples with any NaN coordinate are left out.
    """
    d2 = np.sum((np.asarray(predicted_mm) - np.asarray(measured_mm)) ** 2, axis=2)
    ok = np.isfinite(d2) & np.asarray(mask, dtype=bool)[:, None]
    return float(d2[ok].sum()), int(ok.sum())


# ----------------------------------------------------------------------------- report pieces
@dataclass
class SplitScores:
    """Correlation pools of one split (train or test) and one kind (raw or smoothed)."""
    pcs: CorrelationPool = field(default_factory=CorrelationPool)
    face: dict = field(default_factory=lambda: {k: CorrelationPool() for k in FACE_POINTS})
    squared_error_mm2: float = 0.0
    samples: int = 0

    def add(self, *, pcs_pred, pcs_meas, pos_pred, pos_meas, mask, face_columns, speech_idx) -> None:
        """Add one utterance: PCs (T, K), positions (T, M, 3), speech mask (T,)."""
        self.pcs.add(pcs_pred, pcs_meas, mask=mask)
        for point, cols in face_columns.items():
            if cols:
                idx = np.array(cols)
                self.face[point].add(pos_pred[:, idx[:, 0], idx[:, 1]],
                                     pos_meas[:, idx[:, 0], idx[:, 1]], mask=mask)
        se, n = rmse_accumulate(pos_pred[:, speech_idx], pos_meas[:, speech_idx], mask)
        self.squared_error_mm2 += se
        self.samples += n

    def pm(self, eigenvalues) -> float:
        cc = self.pcs.mean()
        return performance_measure(cc, eigenvalues) if cc.size else float("nan")

    def face_point(self, point: str) -> float:
        cc = self.face[point].mean()
        return float(np.nanmean(cc)) if cc.size and np.any(np.isfinite(cc)) else float("nan")

    def rmse_mm(self) -> float:
        return float(np.sqrt(self.squared_error_mm2 / self.samples)) if self.samples else float("nan")


def json_number(value: float) -> float | None:
    """A float for JSON: NaN (undefined) becomes ``None`` (null)."""
    value = float(value)
    return None if not np.isfinite(value) else round(value, 6)
