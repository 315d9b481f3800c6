"""FAP encoder: head-frame marker trajectories → MPEG-4 FAP values (the paper's section 4).

Consumes marker trajectories in the head frame (measured: ``NAME.c3d``; or synthesized:
:class:`pipeline.codebook.synthesis.SynthesisResult` positions in the model's layout order), the
neutral face and the marker layout (which marker sits on which MPEG-4 feature point), and
produces a :class:`~pipeline.formats.faps.FapSequence` at the output frame rate.

The paper's 15 MPEG-4 markers — outer lips 8.1–8.8, cheeks 5.1–5.4, jaw 2.1, nose wings 9.1
and 9.2 — determine 20 FAPs (:data:`ENCODED_FAPS`): 3, 14, 16, 17, 39–42, 51–60, 61, 62.
Each is the displacement of its feature point from the neutral face along the FAP's positive
direction, in its FAPU (MPEG4.md §6):

    FAP_k(t) = (P_p(t) − P_p(neutral)) · d_k / FAPU_k

clipped to the FAP's range (unidirectional FAPs ≥ 0). The push FAPs 16 and 17 are defined on
the inner lip points 2.3/2.2; with outer-lip markers the depth motion of 8.2/8.1 stands in for
them. On request the inner-lip FAPs 4–13 are derived from their outer twins 51–60 (same unit
and direction), as Xface does for a file that has only one of the pair.
"""
from __future__ import annotations

import numpy as np

from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.core.resample import resample_positions
from pipeline.formats.faps import FAP_MAX, FAP_MIN, FAPS, N_FAPS, FapSequence
from pipeline.formats.trajectories import Trajectories
from pipeline.mpeg4.fapu import FAPU, compute_fapu, neutral_frame

#: FAP number → the feature point whose marker measures it.
ENCODED_FAPS: dict[int, str] = {
    3: "2.1", 14: "2.1", 16: "8.2", 17: "8.1",
    39: "5.1", 40: "5.2", 41: "5.3", 42: "5.4",
    51: "8.1", 52: "8.2", 53: "8.3", 54: "8.4", 55: "8.5", 56: "8.6", 57: "8.7", 58: "8.8",
    59: "8.3", 60: "8.4", 61: "9.1", 62: "9.2",
}
#: Inner-lip FAP → its outer-lip twin (same FAPU and direction).
INNER_FROM_OUTER: dict[int, int] = {4: 51, 5: 52, 6: 53, 7: 54, 8: 55, 9: 56, 10: 57,
                                    11: 58, 12: 59, 13: 60}


def neutral_positions(neutral, labels: tuple[str, ...]) -> np.ndarray:
    """(M, 3) neutral positions in ``labels`` order (NaN for markers it lacks), mm, from
    :class:`Trajectories` or an (M, 3) / (T, M, 3) array (median over frames)."""
    if isinstance(neutral, Trajectories):
        missing = [n for n in labels if n not in neutral.labels]
        pos = neutral_frame(neutral.positions_mm)
        out = np.full((len(labels), 3), np.nan)
        for i, name in enumerate(labels):
            if name not in missing:
                out[i] = pos[neutral.labels.index(name)]
        return out
    arr = neutral_frame(np.asarray(neutral, dtype=float))
    if arr.shape != (len(labels), 3):
        raise FacelabError(f"neutral positions have shape {arr.shape}; expected "
                           f"({len(labels)}, 3) for the trajectories' markers", field="neutral")
    return arr


def encode_positions(positions_mm: np.ndarray, neutral_mm: np.ndarray, labels: tuple[str, ...],
                     layout, fapu: FAPU, *, inner_lips: bool = False,
                     clip: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """FAP values of every frame, at the input rate.

    Parameters
    ----------
    positions_mm : (T, M, 3) head-frame positions, mm, NaN = missing.
    neutral_mm : (M, 3) neutral positions of the same markers, mm.
    labels : (M,) marker names of the columns.
    layout : marker layout mapping names to feature points.
    fapu : the units.
    inner_lips : also derive FAPs 4–13 from 51–60.
    clip : clip to each FAP's range (unidirectional FAPs ≥ 0).

    Returns
    -------
    values : (T, 68) float, FAP units; 0 where not present, NaN where the marker is missing.
    mask : (68,) bool.
    """
    pos = np.asarray(positions_mm, dtype=float)
    if pos.ndim != 3 or pos.shape[1:] != (len(labels), 3):
        raise FacelabError(f"positions have shape {pos.shape}; expected (T, {len(labels)}, 3)",
                           field="trajectories")
    values = np.zeros((pos.shape[0], N_FAPS))
    mask = np.zeros(N_FAPS, dtype=bool)
    for number, fdp in ENCODED_FAPS.items():
        marker = layout.by_fdp(fdp)
        if marker is None or marker.name not in labels:
            continue
        m = labels.index(marker.name)
        if not np.all(np.isfinite(neutral_mm[m])):
            continue
        fap = FAPS[number - 1]
        delta = pos[:, m, :] - neutral_mm[m]
        values[:, number - 1] = delta @ np.asarray(fap.direction) / fapu.unit_mm(fap.unit)
        mask[number - 1] = True
    if inner_lips:
        for inner, outer in INNER_FROM_OUTER.items():
            if mask[outer - 1]:
                values[:, inner - 1] = values[:, outer - 1]
                mask[inner - 1] = True
    if clip:
        values = np.where(np.isnan(values), np.nan, np.clip(values, FAP_MIN, FAP_MAX))
    return values, mask


def encode_faps(trajectories: Trajectories, neutral, layout, *, fps: float = 25.0,
                inner_lips: bool = False, fapu: FAPU | None = None, clip: bool = True,
                progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> FapSequence:
    """The 20 FAPs of the paper's markers (and FAPs 4–13 on request), resampled to ``fps``.

    Parameters
    ----------
    trajectories : head-frame marker trajectories (T frames at ``rate_hz``), mm.
    neutral : the neutral face: :class:`Trajectories` (``neutral.c3d``, median over its frames)
        or an (M, 3) / (T, M, 3) array in the trajectories' marker order, mm.
    layout : :class:`~pipeline.formats.markers.MarkerLayout` with the markers' ``fdp`` ids.
    fps : output frame rate, Hz (25 for all players; MPEG4.md §5.6). Frame k of the output is
        at k / fps s, linearly interpolated, never across a missing sample.
    inner_lips : derive the inner-lip FAPs 4–13 from the outer ones.
    fapu : the units; default :func:`~pipeline.mpeg4.fapu.compute_fapu` of the neutral face.
    clip : clip to the FAPs' ranges.

    Returns
    -------
    FapSequence
        values (K, 68) in FAP units with K = ⌊duration · fps⌋ + 1.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise FacelabError(f"fps is {fps!r}; expected a positive frame rate", field="fps")
    labels = tuple(trajectories.labels)
    neutral_mm = neutral_positions(neutral, labels)
    if fapu is None:
        fapu = compute_fapu(neutral_mm, layout, labels=labels)
    check_cancel(cancel)
    values, mask = encode_positions(trajectories.positions_mm, neutral_mm, labels, layout, fapu,
                                    inner_lips=inner_lips, clip=False)
    if progress is not None:
        progress(0.5, "FAPs computed")
    check_cancel(cancel)
    values = _resample(values, rate_hz=float(trajectories.rate_hz), fps=float(fps))
    if clip:
        values = np.where(np.isnan(values), np.nan, np.clip(values, FAP_MIN, FAP_MAX))
    values[:, ~mask] = 0.0
    if progress is not None:
        progress(1.0, f"{values.shape[0]} frames at {fps:g} fps")
    return FapSequence(fps=float(fps), values=values, mask=mask)


def _resample(values: np.ndarray, *, rate_hz: float, fps: float) -> np.ndarray:
    """(T, 68) at ``rate_hz`` → (K, 68) at ``fps`` by linear interpolation."""
    n = values.shape[0]
    if n == 0:
        return values
    if abs(rate_hz - fps) < 1e-9:
        return values.copy()
    times = np.arange(n) / rate_hz
    out = resample_positions(values[:, :, None], times, fps=fps)
    return out.positions_mm[:, :, 0]


def trajectories_from_synthesis(result, model) -> Trajectories:
    """Synthesized positions (:class:`~pipeline.codebook.synthesis.SynthesisResult` of ``model``) as
    :class:`Trajectories` in the model's layout order, at the model's frame rate."""
    return Trajectories(labels=tuple(model.layout_names),
                        positions_mm=np.asarray(result.positions_mm, dtype=float),
                        rate_hz=float(model.fps))
