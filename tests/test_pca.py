"""PCA of displacements: against numpy's SVD, round trips, missing markers."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.codebook.pca import displacements_of, fit_pca, from_pcs, positions_of, to_pcs
from pipeline.core.errors import FacelabError


def _data(rng, n=400, d=87, rank=6):
    basis = rng.normal(size=(rank, d))
    return rng.normal(size=(n, rank)) * np.linspace(5, 1, rank) @ basis + 0.01 * rng.normal(size=(n, d)) + 3.0


def test_matches_numpy_svd_and_covariance(rng):
    x = _data(rng)
    model = fit_pca(x, n_components=20)
    np.testing.assert_allclose(model.mean, x.mean(axis=0))
    cov = np.cov(x, rowvar=False)
    w, v = np.linalg.eigh(cov)
    np.testing.assert_allclose(model.eigenvalues, w[::-1][:20], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(model.total_variance, np.trace(cov))
    # the same axes up to sign
    np.testing.assert_allclose(np.abs(np.sum(model.components[:6] * v[:, ::-1][:, :6].T, axis=1)),
                               1.0, atol=1e-8)
    np.testing.assert_allclose(model.components @ model.components.T, np.eye(20), atol=1e-12)
    np.testing.assert_allclose(model.explained_ratio, model.eigenvalues / np.trace(cov))


def test_uncentred_fit_is_the_svd_about_zero(rng):
    x = _data(rng)
    model = fit_pca(x, n_components=5, center=False)
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    assert np.all(model.mean == 0)
    np.testing.assert_allclose(model.eigenvalues, s[:5] ** 2 / x.shape[0])
    np.testing.assert_allclose(np.abs(np.sum(model.components * vt[:5], axis=1)), 1.0, atol=1e-10)
    assert np.allclose(from_pcs(model, np.zeros(5)), 0.0)      # zero PCs are the origin


def test_round_trip_with_all_components(rng):
    x = _data(rng, n=200, d=12)
    model = fit_pca(x, n_components=12)
    np.testing.assert_allclose(from_pcs(model, to_pcs(model, x)), x, atol=1e-10)
    pcs = to_pcs(model, x)
    np.testing.assert_allclose(pcs.var(axis=0, ddof=1), model.eigenvalues, rtol=1e-9)


def test_missing_markers_left_out_of_fit_and_projected_by_least_squares(rng):
    x = _data(rng, n=300)
    holes = x.copy()
    holes[::10, 3] = np.nan
    model_all = fit_pca(x[np.isfinite(holes).all(axis=1)], n_components=6)
    model = fit_pca(holes, n_components=6)
    np.testing.assert_allclose(model.components, model_all.components)
    pcs = to_pcs(model, holes)
    full = to_pcs(model, x)
    assert np.all(np.isfinite(pcs))
    # the data are (nearly) rank 6: the observed coordinates determine the PCs
    np.testing.assert_allclose(pcs[::10], full[::10], atol=0.05)
    mostly_missing = np.full((1, 87), np.nan)
    mostly_missing[0, :3] = 1.0
    assert np.all(np.isnan(to_pcs(model, mostly_missing)))


def test_positions_and_displacements_round_trip(rng):
    neutral = rng.normal(size=(29, 3))
    pos = neutral + rng.normal(size=(7, 29, 3))
    d = displacements_of(pos, neutral)
    assert d.shape == (7, 87)
    np.testing.assert_allclose(d[:, 3:6], pos[:, 1] - neutral[1])
    np.testing.assert_allclose(positions_of(d, neutral), pos)


def test_bad_input_is_refused(rng):
    with pytest.raises(FacelabError, match="n_components"):
        fit_pca(rng.normal(size=(10, 4)), n_components=5)
    with pytest.raises(FacelabError, match="frame"):
        fit_pca(np.full((10, 4), np.nan))
    model = fit_pca(rng.normal(size=(10, 4)), n_components=2)
    with pytest.raises(FacelabError, match="dimensions"):
        to_pcs(model, np.zeros((3, 5)))
