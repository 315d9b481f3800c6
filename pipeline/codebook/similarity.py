"""The visual phoneme similarity matrix (the paper's section 3.4, eq. 2).

Consumes a :class:`~pipeline.codebook.context_codebook.Codebook` (its entries' centre phones and visual PC
vectors); produces :class:`VisualSimilarity`: per phone of ``pipeline.codebook.context_codebook.PHONES`` (the
29 tr29 phonemes, ``sil`` and ``sp``) its mean PC vector ``m_i`` over every location of every
entry with that centre phone, and ``S_ik = exp(−v · ‖m_i − m_k‖ / D)`` with v = 10.

Metric.  Before the distances, PC k is divided by ``σ_k^α`` with α = :data:`WHITENING` = ½,
σ_k the standard deviation of PC k over the codebook's speech (non-``sil``) visual vectors: a
partial whitening between the paper's plain Euclidean distance (α = 0) and a Mahalanobis one
(α = 1). With α = 0 the jaw PC, by far the largest, decides almost every distance and lip
closure is lost (on the demo lab /p/ then lands nearest /n/); with α = ½ /b/ /p/ /m/ are each
other's nearest and /o/ /ö/ likewise, as in the paper's Figure 7, and fully whitened noise in
the small PCs starts to dominate.

Scale.  PCs are in mm, so ``exp(−10 ‖Δ‖)`` alone would be 0 for every pair of distinct
phones. The distances are divided by ``D = v · median{‖m_i − m_k‖ : i ≠ k, both observed}``:
a pair of phones at the median distance gets ``S = e⁻¹ ≈ 0.37``, close pairs (b, p, m: lip
closure) approach 1 and the most different fall towards ``e⁻³`` and below — the range of the
paper's Figure 7. The scale is stored so the same matrix can be rebuilt.

Coverage.  ``sil``'s mean is the zero vector (silence entries carry zero PCs). A phone with no
entry in the codebook gets the mean of the observed phones of its class (vowels, consonants;
``sp`` falls back to ``sil``), so every tr29 label has a row; when its class has no observed
phone at all, its similarity is 0 to every other phone and 1 to itself.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.codebook.context_codebook import PHONES, SILENCE_INDEX, Codebook
from pipeline.codebook.params import V_DEFAULT
from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import SHORT_PAUSE, TR29_PHONES, VOWELS

#: Exponent α of the per-PC scaling σ_k^α (see the module docstring).
WHITENING = 0.5


@dataclass(frozen=True)
class VisualSimilarity:
    """Attributes: ``matrix`` (P, P) in (0, 1], unit diagonal, symmetric; ``phone_means`` (P, K)
    PCs; ``counts`` (P,) entries per phone; ``observed`` (P,) bool; ``scale`` D (PC units)."""
    matrix: np.ndarray
    phone_means: np.ndarray
    counts: np.ndarray
    observed: np.ndarray
    scale: float


def phone_means(codebook: Codebook) -> tuple[np.ndarray, np.ndarray]:
    """Mean PC vector (P, K) and entry count (P,) of each phone of ``PHONES`` (NaN if unseen)."""
    centre = codebook.centre
    n_pcs = codebook.visual_pcs.shape[2]
    counts = np.bincount(centre, minlength=len(PHONES))
    sums = np.zeros((len(PHONES), n_pcs))
    np.add.at(sums, centre, codebook.visual_pcs.mean(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums / counts[:, None]
    means[counts == 0] = np.nan
    means[SILENCE_INDEX] = 0.0
    return means, counts


def _fill_unobserved(means: np.ndarray, observed: np.ndarray) -> np.ndarray:
    filled = means.copy()
    vowels = np.array([p in VOWELS for p in PHONES])
    consonants = np.array([p in TR29_PHONES and p not in VOWELS for p in PHONES])
    sp = PHONES.index(SHORT_PAUSE)
    for i in np.flatnonzero(~observed):
        if i == sp:
            filled[i] = means[SILENCE_INDEX]
            continue
        group = (vowels if vowels[i] else consonants) & observed
        if np.any(group):
            filled[i] = means[group].mean(axis=0)
    return filled


def similarity_matrix(means: np.ndarray, *, v: float = V_DEFAULT,
                      scale: float | None = None) -> tuple[np.ndarray, float]:
    """Eq. 2 on mean vectors (P, K) (NaN rows: similarity 0 except to themselves).

    Returns ``(S (P, P), D)``; ``D`` (the distance scale, see the module docstring) is
    computed from the finite rows unless given.
    """
    if not v > 0:
        raise FacelabError(f"v is {v!r}; expected a positive constant", field="v")
    finite = np.all(np.isfinite(means), axis=1)
    m = np.nan_to_num(means)
    dist = np.sqrt(np.maximum(np.sum((m[:, None] - m[None]) ** 2, axis=2), 0.0))
    if scale is None:
        pairs = dist[np.ix_(finite, finite)][np.triu_indices(int(finite.sum()), k=1)]
        positive = pairs[pairs > 0]
        scale = float(v * np.median(positive)) if positive.size else 1.0
    s = np.exp(-v * dist / scale)
    s[~finite] = 0.0
    s[:, ~finite] = 0.0
    np.fill_diagonal(s, 1.0)
    return s, float(scale)


def pc_scales(codebook: Codebook, *, whitening: float = WHITENING) -> np.ndarray:
    """(K,) ``σ_k^α``: the per-PC divisor of the similarity metric (σ over speech vectors)."""
    speech = codebook.visual_pcs[codebook.centre != SILENCE_INDEX].reshape(-1, codebook.visual_pcs.shape[2])
    sd = speech.std(axis=0) if speech.shape[0] > 1 else np.ones(codebook.visual_pcs.shape[2])
    sd = np.where(sd > 0, sd, max(float(sd.max(initial=0.0)), 1.0))
    return sd ** whitening


def visual_similarity(codebook: Codebook, *, v: float = V_DEFAULT,
                      whitening: float = WHITENING) -> VisualSimilarity:
    """The visual phoneme similarity matrix of a codebook (eq. 2; metric, scale and coverage in
    the module docstring)."""
    means, counts = phone_means(codebook)
    observed = counts > 0
    observed[SILENCE_INDEX] = True
    filled = _fill_unobserved(means, observed)
    matrix, scale = similarity_matrix(filled / pc_scales(codebook, whitening=whitening)[None], v=v)
    return VisualSimilarity(matrix=matrix, phone_means=filled, counts=counts, observed=observed,
                            scale=scale)
