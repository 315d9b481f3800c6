"""What the Similarity view needs from a trained model's visual phoneme similarity matrix.

Consumes the model's similarity matrix ``S`` (P, P) and the constant ``v`` it was built with
(:mod:`pipeline.codebook.similarity`, eq. 2: ``S_ik = exp(−v · d_ik)`` with the normalised distance
``d_ik = ‖m_i − m_k‖ / D``); produces the normalised distances ``d`` (P, P), the matrix again
for any other ``v``, a hierarchical-clustering order of the phones (``scipy.cluster.hierarchy``)
and, per phone, its nearest phones.

A pair with ``S = 0`` (a phone with no codebook entry and no class mean, see
:mod:`pipeline.codebook.similarity`) has infinite distance and stays 0 at every ``v``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import leaves_list, linkage
from scipy.spatial.distance import squareform

from pipeline.core.errors import FacelabError


@dataclass(frozen=True)
class PhoneClustering:
    """Attributes: ``order`` (P,) leaf order of the dendrogram (a permutation of 0 … P−1);
    ``linkage`` (P − 1, 4) scipy linkage matrix; ``method`` the linkage method."""
    order: np.ndarray
    linkage: np.ndarray
    method: str


def _square(matrix, name: str) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or m.shape[0] < 1:
        raise FacelabError(f"{name} has shape {m.shape}; expected a square (P, P) matrix", field=name)
    return m


def _check_v(v: float) -> float:
    if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
        raise FacelabError(f"v is {v!r}; expected a positive constant", field="v")
    return float(v)


def normalised_distances(similarity: np.ndarray, *, v: float) -> np.ndarray:
    """The normalised distances ``d = −ln(S) / v`` (P, P) of a similarity matrix built with ``v``.

    Parameters
    ----------
    similarity : (P, P)
        Values in [0, 1] with a unit diagonal (eq. 2).
    v
        The constant the matrix was built with (the model's ``settings.v``).

    Returns
    -------
    (P, P) float, symmetric, zero diagonal; ``inf`` where ``S = 0``.
    """
    s = _square(similarity, "similarity")
    v = _check_v(v)
    if np.any(~np.isfinite(s)) or np.any(s < 0) or np.any(s > 1 + 1e-9):
        raise FacelabError("similarity has values outside [0, 1]", field="similarity")
    with np.errstate(divide="ignore"):
        d = -np.log(np.clip(s, 0.0, 1.0)) / v
    d = np.maximum(0.5 * (d + d.T), 0.0)
    np.fill_diagonal(d, 0.0)
    return d


def similarity_at(distances: np.ndarray, *, v: float) -> np.ndarray:
    """Eq. 2 at another ``v``: ``S = exp(−v · d)`` (P, P), unit diagonal, from distances (P, P)."""
    d = _square(distances, "distances")
    s = np.exp(-_check_v(v) * d)
    np.fill_diagonal(s, 1.0)
    return s


def cluster_phones(distances: np.ndarray, *, method: str = "average") -> PhoneClustering:
    """Agglomerative clustering of the phones on their normalised distances.

    Infinite distances (phones without any visual evidence) are replaced by twice the largest
    finite one, so they join last. ``method`` is a ``scipy.cluster.hierarchy.linkage`` method
    that works on a distance matrix (``average``, ``complete``, ``single``, ``weighted``).
    """

    if method not in ("average", "complete", "single", "weighted"):
        raise FacelabError(f"linkage method is {method!r}; expected average, complete, single "
                           f"or weighted", field="method")
    d = _square(distances, "distances").copy()
    if d.shape[0] < 2:
        return PhoneClustering(np.zeros(d.shape[0], dtype=np.int64), np.zeros((0, 4)), method)
    finite = np.isfinite(d)
    top = float(d[finite].max()) if finite.any() else 1.0
    d[~finite] = 2.0 * top if top > 0 else 1.0
    d = 0.5 * (d + d.T)
    np.fill_diagonal(d, 0.0)
    z = linkage(squareform(d, checks=False), method=method)
    return PhoneClustering(order=leaves_list(z).astype(np.int64), linkage=z, method=method)


def nearest_phones(similarity: np.ndarray, phones, phone: str, *, k: int = 5) -> list[tuple[str, float]]:
    """The ``k`` phones most similar to ``phone`` (itself excluded), most similar first.

    Returns ``[(label, S), …]``; ties keep the order of ``phones``.
    """
    s = _square(similarity, "similarity")
    phones = list(phones)
    if len(phones) != s.shape[0]:
        raise FacelabError(f"{len(phones)} phone labels for a {s.shape[0]}×{s.shape[0]} matrix",
                           field="phones")
    if phone not in phones:
        raise FacelabError(f"phone {phone!r} is not in the matrix ({', '.join(phones)})", field="phone")
    i = phones.index(phone)
    others = [j for j in np.argsort(-s[i], kind="stable") if j != i]
    return [(phones[j], float(s[i, j])) for j in others[:max(int(k), 0)]]
