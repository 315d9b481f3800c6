"""Principal components of facial marker displacements (the paper's section 3.1).

Consumes displacement vectors (F, D) — the 3-D displacements of the speech markers from the
neutral face, flattened marker-major (``D = 3 × 29 = 87`` for the paper's layout: x, y, z of
marker 0, then of marker 1, …), in mm, NaN where a marker is missing — and produces a
:class:`PCAModel` (the principal axes and their variances), the PC coefficients of
displacements (:func:`to_pcs`) and displacements back from PCs (:func:`from_pcs`).

Frames with any NaN are left out of the fit. :func:`to_pcs` projects a frame with some
missing markers by least squares on its observed coordinates (the PCs that best explain what
was seen); a frame with fewer observed coordinates than PCs, or none, gives NaN PCs.

With ``center=False`` the axes are found about the origin (the neutral face) instead of the
data mean: the model's ``mean`` is then zero, so zero PCs are exactly the neutral face, as the
paper's codebook needs for silence (section 3.3). ``eigenvalues`` are then the mean squares of
the coefficients rather than variances, and ``total_variance`` the total mean square.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError


@dataclass(frozen=True)
class PCAModel:
    """Principal axes of displacement data.

    Attributes
    ----------
    mean : (D,) the origin of the PCs, mm (the data mean, or zeros for an uncentred fit).
    components : (K, D) orthonormal rows, the principal axes, by decreasing eigenvalue.
    eigenvalues : (K,) variance of the data along each axis, mm².
    explained_ratio : (K,) eigenvalue / total variance.
    total_variance : total variance of the data (sum over all D axes), mm².
    """
    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    explained_ratio: np.ndarray
    total_variance: float

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    def cumulative_explained(self, k: int) -> float:
        """Fraction of the total variance explained by the first ``k`` PCs."""
        return float(np.sum(self.explained_ratio[:k]))


def fit_pca(displacements: np.ndarray, *, n_components: int = 20, center: bool = True) -> PCAModel:
    """Fit the principal axes of displacement vectors.

    Parameters
    ----------
    displacements : (F, D)
        Displacements from the neutral face, mm; a row with any NaN is left out.
    n_components
        PCs kept (the paper keeps 20); at most ``min(F_complete, D)``.
    center
        Subtract the data mean (standard PCA). False: axes about the origin (the neutral face).

    Returns
    -------
    PCAModel

    Raises
    ------
    FacelabError
        Not 2-D, fewer than two complete rows, or a bad ``n_components``.
    """
    x = np.asarray(displacements, dtype=np.float64)
    if x.ndim != 2:
        raise FacelabError(f"displacements have shape {x.shape}; expected (frames, dims)",
                           field="displacements")
    complete = x[np.all(np.isfinite(x), axis=1)]
    if complete.shape[0] < 2:
        raise FacelabError(f"only {complete.shape[0]} frame(s) have every marker; PCA needs "
                           f"at least 2", field="displacements")
    limit = min(complete.shape[0], x.shape[1])
    if isinstance(n_components, bool) or not isinstance(n_components, (int, np.integer)) \
            or not 1 <= n_components <= limit:
        raise FacelabError(f"n_components is {n_components!r}; expected 1–{limit}",
                           field="n_components")
    mean = complete.mean(axis=0) if center else np.zeros(x.shape[1])
    centred = complete - mean
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    dof = complete.shape[0] - 1 if center else complete.shape[0]
    variances = s ** 2 / dof
    total = float(np.sum(centred ** 2) / dof)
    # a deterministic sign: the largest-magnitude coordinate of each axis is positive
    signs = np.sign(vt[np.arange(vt.shape[0]), np.argmax(np.abs(vt), axis=1)])
    signs[signs == 0] = 1.0
    vt = vt * signs[:, None]
    k = int(n_components)
    ratio = variances[:k] / total if total > 0 else np.zeros(k)
    return PCAModel(mean=mean, components=vt[:k].copy(), eigenvalues=variances[:k].copy(),
                    explained_ratio=ratio, total_variance=total)


def to_pcs(model: PCAModel, displacements: np.ndarray) -> np.ndarray:
    """PC coefficients of displacements.

    Parameters
    ----------
    displacements : (F, D) or (D,)
        mm; NaN where missing.

    Returns
    -------
    (F, K) or (K,)
        Complete rows: the projection ``(x − mean) · componentsᵀ``. Rows with some NaN: the
        least-squares coefficients on the observed coordinates; rows with fewer observed
        coordinates than PCs: NaN.
    """
    x = np.asarray(displacements, dtype=np.float64)
    single = x.ndim == 1
    x = np.atleast_2d(x)
    if x.shape[1] != model.mean.shape[0]:
        raise FacelabError(f"displacements have {x.shape[1]} dimensions; the PCA model has "
                           f"{model.mean.shape[0]}", field="displacements")
    centred = x - model.mean
    finite = np.isfinite(centred)
    pcs = np.where(np.all(finite, axis=1)[:, None], np.nan_to_num(centred) @ model.components.T,
                   np.nan)
    k = model.components.shape[0]
    for row in np.flatnonzero(~np.all(finite, axis=1)):
        seen = finite[row]
        if np.count_nonzero(seen) >= k:
            pcs[row], *_ = np.linalg.lstsq(model.components[:, seen].T, centred[row, seen],
                                           rcond=None)
    return pcs[0] if single else pcs


def from_pcs(model: PCAModel, pcs: np.ndarray) -> np.ndarray:
    """Displacements (F, D) (or (D,)) in mm from PC coefficients (F, K) (or (K,))."""
    p = np.asarray(pcs, dtype=np.float64)
    if p.shape[-1] != model.components.shape[0]:
        raise FacelabError(f"pcs have {p.shape[-1]} coefficients; the PCA model has "
                           f"{model.components.shape[0]}", field="pcs")
    return p @ model.components + model.mean


def displacements_of(positions_mm: np.ndarray, neutral_mm: np.ndarray) -> np.ndarray:
    """(T, 3M) flattened displacements of positions (T, M, 3) from the neutral face (M, 3), mm."""
    positions_mm = np.asarray(positions_mm, dtype=np.float64)
    return (positions_mm - neutral_mm[None]).reshape(positions_mm.shape[0], -1)


def positions_of(displacements: np.ndarray, neutral_mm: np.ndarray) -> np.ndarray:
    """(T, M, 3) positions, mm, from flattened displacements (T, 3M) and the neutral face (M, 3)."""
    d = np.asarray(displacements, dtype=np.float64)
    return d.reshape(d.shape[0], -1, 3) + neutral_mm[None]
