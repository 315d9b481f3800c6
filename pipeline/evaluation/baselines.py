"""Audio-free baselines for the evaluation (FORMATS.md §9 ``baselines``).

Consumes, for each training utterance, its phone alignment, the video frame times and the
measured PC trajectory (the measured displacements projected onto the model's PCs); produces
:class:`PhoneMeans`, which predicts a PC trajectory for any alignment:

- ``phone_mean``: the mean PC vector of each phone at its relative position in the phone —
  the phone's duration is split into ``bins`` equal parts, the training frames falling in
  each part are averaged, and a prediction interpolates linearly between the bin centres;
- ``triphone_mean``: the same per (left, phone, right) triphone, backing off to the phone's
  mean for a triphone (or a bin of it) never seen in training.

Silence (``sil``) predicts zero PCs, as the codebook's silence entries do (paper 3.3; a short
pause ``sp`` is learned like a phone, as the codebook does);
a phone never seen in training predicts zero (the neutral face). The baselines use no audio:
the codebook must beat them to earn its acoustic features.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import SILENCE

KINDS = ("phone_mean", "triphone_mean")
#: Labels predicted as the neutral face (zero PCs), as the codebook's silence entries are.
SILENT_LABELS = frozenset({SILENCE})


@dataclass(frozen=True)
class PhoneMeans:
    """Per-phone and per-triphone mean PC vectors at relative positions within the phone.

    Attributes
    ----------
    phones : (P,) phone labels.
    phone_pcs : (P, B, K) mean PCs per phone and relative-position bin; NaN where unseen.
    triphones : (Q,) (left, phone, right) label triples.
    triphone_pcs : (Q, B, K) mean PCs per triphone and bin; NaN where unseen.
    bins : B, the number of equal parts a phone's duration is split into.
    """
    phones: tuple[str, ...]
    phone_pcs: np.ndarray
    triphones: tuple[tuple[str, str, str], ...]
    triphone_pcs: np.ndarray
    bins: int


def _contexts(phones) -> list[tuple[str, str, str]]:
    """(left, label, right) of every interval; ``sil`` beyond the ends."""
    labels = [SILENCE] + [p.label for p in phones] + [SILENCE]
    return [(labels[i - 1], labels[i], labels[i + 1]) for i in range(1, len(labels) - 1)]


def frame_positions(phones, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For frames at ``times_s`` (T,): the index of the phone each falls in (−1 outside every
    phone) and its relative position in [0, 1) within that phone."""
    times_s = np.asarray(times_s, dtype=float)
    if not phones:
        return np.full(times_s.shape, -1), np.zeros(times_s.shape)
    starts = np.array([p.start_s for p in phones])
    ends = np.array([p.end_s for p in phones])
    index = np.searchsorted(starts, times_s, side="right") - 1
    inside = (index >= 0) & (times_s < ends[-1])
    index = np.where(inside, index, -1)
    safe = np.clip(index, 0, None)
    duration = np.maximum(ends[safe] - starts[safe], 1e-9)
    relative = np.clip((times_s - starts[safe]) / duration, 0.0, 1.0 - 1e-12)
    return index, np.where(inside, relative, 0.0)


def fit_phone_means(utterances, *, bins: int = 5) -> PhoneMeans:
    """Learn the phone and triphone means from training utterances.

    Parameters
    ----------
    utterances : iterable of (phones, times_s, pcs)
        ``phones`` a sequence of intervals (``start_s``, ``end_s``, ``label``), ``times_s``
        (T,) frame times in s, ``pcs`` (T, K) measured PCs (NaN rows = missing, left out).
    bins : int
        Relative-position bins per phone (≥ 1).

    Returns
    -------
    PhoneMeans
    """
    if isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 1:
        raise FacelabError(f"bins must be a whole number ≥ 1, got {bins!r}")
    sums: dict = {}
    n_pcs = None
    for phones, times_s, pcs in utterances:
        pcs = np.asarray(pcs, dtype=float)
        n_pcs = pcs.shape[1] if n_pcs is None else n_pcs
        if pcs.ndim != 2 or pcs.shape[1] != n_pcs or pcs.shape[0] != len(times_s):
            raise FacelabError(f"measured PCs of shape {pcs.shape} for {len(times_s)} frames; "
                               f"expected ({len(times_s)}, {n_pcs})")
        index, relative = frame_positions(phones, times_s)
        contexts = _contexts(phones)
        ok = (index >= 0) & np.all(np.isfinite(pcs), axis=1)
        for frame in np.flatnonzero(ok):
            context = contexts[index[frame]]
            if context[1] in SILENT_LABELS:
                continue
            b = int(relative[frame] * bins)
            for key in (context[1], context):
                entry = sums.setdefault(key, [np.zeros((bins, n_pcs)), np.zeros(bins)])
                entry[0][b] += pcs[frame]
                entry[1][b] += 1
    n_pcs = n_pcs or 0

    def table(keys):
        out = np.full((len(keys), bins, n_pcs), np.nan)
        for i, key in enumerate(keys):
            total, count = sums[key]
            seen = count > 0
            out[i, seen] = total[seen] / count[seen, None]
        return out

    phones = tuple(sorted(k for k in sums if isinstance(k, str)))
    triphones = tuple(sorted(k for k in sums if isinstance(k, tuple)))
    return PhoneMeans(phones=phones, phone_pcs=table(phones), triphones=triphones,
                      triphone_pcs=table(triphones), bins=bins)


def _fill(curve: np.ndarray, fallback: np.ndarray | None) -> np.ndarray:
    """(B, K) bin means with unseen bins taken from ``fallback`` (B, K), else the seen mean."""
    curve = curve.copy()
    missing = ~np.all(np.isfinite(curve), axis=1)
    if fallback is not None:
        curve[missing] = fallback[missing]
        missing = ~np.all(np.isfinite(curve), axis=1)
    if missing.all():
        return np.zeros_like(curve)
    curve[missing] = np.nanmean(curve[~missing], axis=0)
    return curve


def predict(means: PhoneMeans, phones, times_s: np.ndarray, *, kind: str = "phone_mean"
            ) -> np.ndarray:
    """Predict the PC trajectory (T, K) of an utterance from its alignment alone.

    Within each phone the prediction interpolates linearly between the bin centres (held
    flat before the first and after the last centre); ``sil`` and frames outside the
    alignment are zero.
    """
    if kind not in KINDS:
        raise FacelabError(f"baseline kind is {kind!r}; expected one of {', '.join(KINDS)}")
    times_s = np.asarray(times_s, dtype=float)
    n_pcs = means.phone_pcs.shape[2]
    out = np.zeros((times_s.shape[0], n_pcs))
    index, relative = frame_positions(phones, times_s)
    phone_row = {p: i for i, p in enumerate(means.phones)}
    tri_row = {t: i for i, t in enumerate(means.triphones)}
    centres = (np.arange(means.bins) + 0.5) / means.bins
    for i, context in enumerate(_contexts(phones)):
        frames = np.flatnonzero(index == i)
        if frames.size == 0 or context[1] in SILENT_LABELS or context[1] not in phone_row:
            continue
        curve = _fill(means.phone_pcs[phone_row[context[1]]], None)
        if kind == "triphone_mean" and context in tri_row:
            curve = _fill(means.triphone_pcs[tri_row[context]], curve)
        r = relative[frames]
        for k in range(n_pcs):
            out[frames, k] = np.interp(r, centres, curve[:, k])
    return out
