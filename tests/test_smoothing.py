"""Section 3.6 smoothing: LSQ cubic splines over speech, silence at zero, half-Hamming transitions."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import LSQUnivariateSpline

from pipeline.codebook.smoothing import fit_speech_spline, half_hamming, smooth_pcs, speech_regions
from pipeline.core.errors import FacelabError


def test_spline_matches_scipy_lsq_univariate(rng):
    y = rng.normal(size=40)
    x = np.arange(40.0)
    reference = LSQUnivariateSpline(x, y, np.arange(3, 39, 3), k=3)
    np.testing.assert_allclose(fit_speech_spline(y, knot_factor_m=3)(x), reference(x), atol=1e-10)


def test_reproduces_a_cubic_exactly():
    x = np.arange(25.0)
    y = np.stack([0.01 * x ** 3 - 0.2 * x ** 2 + x - 3, 2 - 0.5 * x], axis=1)
    speech = np.ones(25, dtype=bool)
    np.testing.assert_allclose(smooth_pcs(y, speech, knot_factor_m=3), y, atol=1e-9)


def test_c2_inside_speech_and_removes_noise(rng):
    n = 60
    x = np.arange(n, dtype=float)
    clean = np.sin(x / 6.0)
    spline = fit_speech_spline(clean + 0.2 * rng.normal(size=n), knot_factor_m=3)
    for knot in np.unique(spline.t[4:-4]):
        for order in (0, 1, 2):
            left = spline(knot - 1e-7, nu=order)
            right = spline(knot + 1e-7, nu=order)
            assert abs(left - right) < 1e-4, (knot, order)
    jump = abs(spline(spline.t[5] - 1e-7, nu=3) - spline(spline.t[5] + 1e-7, nu=3))
    assert jump > 1e-6                              # only C2: the third derivative jumps
    assert np.sqrt(np.mean((spline(x) - clean) ** 2)) < 0.15


def test_silence_zero_with_half_hamming_transitions(rng):
    fps = 30.0
    speech = np.zeros(90, dtype=bool)
    speech[20:60] = True
    pcs = rng.normal(size=(90, 3)) + 4.0
    out = smooth_pcs(pcs, speech, fps=fps)
    n = 6                                           # 200 ms at 30 fps
    assert np.all(out[:20 - n] == 0) and np.all(out[60 + n:] == 0)
    taper = (0.54 + 0.46 * np.cos(np.pi * np.arange(1, n + 1) / n) - 0.08) / 0.92
    np.testing.assert_allclose(out[60:66], out[59] * taper[:, None], atol=1e-12)
    np.testing.assert_allclose(out[14:20][::-1], out[20] * taper[:, None], atol=1e-12)
    assert np.all(out[65] == 0)
    assert np.all(np.abs(out[59]) > 1.0)            # speech kept its level


def test_transitions_in_a_short_pause_add_up():
    speech = np.ones(40, dtype=bool)
    speech[18:22] = False                           # a 4-frame pause
    pcs = np.ones((40, 1))
    out = smooth_pcs(pcs, speech, fps=30.0)
    taper = half_hamming(6)[1:]
    np.testing.assert_allclose(out[18:22, 0], taper[:4] + taper[:4][::-1])


def test_regions_and_bad_input():
    assert speech_regions(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]
    assert half_hamming(4)[0] == pytest.approx(1.0) and half_hamming(4)[-1] == pytest.approx(0.0)
    with pytest.raises(FacelabError, match="knot spacing"):
        smooth_pcs(np.zeros((5, 1)), np.ones(5, bool), knot_factor_m=0)
    with pytest.raises(FacelabError, match="at least 4"):
        fit_speech_spline(np.zeros(3))
