"""The evaluation's metrics: correlations per utterance weighted by frames, PM (eq. 10),
Table 2's face points through fdp ids, speech frames, RMSE."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from pipeline.core.errors import FacelabError
from pipeline.evaluation.metrics import (
    FACE_POINTS,
    CorrelationPool,
    correlation_columns,
    face_point_columns,
    performance_measure,
    rmse_accumulate,
    speech_mask,
)
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import Interval
from resources import resource_path

LAYOUT = resource_path("markers.toml")


def test_identical_trajectories_give_pm_one(rng):
    x = rng.normal(size=(120, 20))
    cc, n = correlation_columns(x, x)
    np.testing.assert_allclose(cc, 1.0)
    assert np.all(n == 120)
    eig = np.sort(rng.uniform(0.1, 5.0, 20))[::-1]
    assert performance_measure(cc, eig) == pytest.approx(1.0)
    # a scaled and shifted copy is still perfectly correlated; a negated one is −1
    assert performance_measure(correlation_columns(3 * x + 2, x)[0], eig) == pytest.approx(1.0)
    assert performance_measure(correlation_columns(-x, x)[0], eig) == pytest.approx(-1.0)


def test_correlations_match_scipy_with_mask_and_missing(rng):
    a = rng.normal(size=(200, 4))
    b = 0.6 * a + rng.normal(size=(200, 4))
    b[rng.random((200, 4)) < 0.1] = np.nan
    mask = rng.random(200) < 0.7
    cc, n = correlation_columns(a, b, mask=mask)
    for k in range(4):
        ok = mask & np.isfinite(b[:, k])
        assert n[k] == ok.sum()
        assert cc[k] == pytest.approx(stats.pearsonr(a[ok, k], b[ok, k])[0], abs=1e-12)


def test_constant_signal_is_undefined_and_carries_no_weight(rng):
    a = rng.normal(size=(50, 2))
    b = a.copy()
    b[:, 1] = 4.0
    cc, n = correlation_columns(a, b)
    assert np.isnan(cc[1]) and n[1] == 0 and cc[0] == pytest.approx(1.0)
    pool = CorrelationPool()
    pool.add(b, a)
    noisy = a[:30] + rng.normal(size=(30, 2))
    pool.add(noisy, a[:30])
    # column 1 is defined only in the second utterance, so its mean is that utterance's value
    assert pool.mean()[1] == pytest.approx(stats.pearsonr(noisy[:, 1], a[:30, 1])[0])
    # column 0: both utterances, weighted 50 and 30
    r2 = stats.pearsonr(noisy[:, 0], a[:30, 0])[0]
    assert pool.mean()[0] == pytest.approx((50 * 1.0 + 30 * r2) / 80)


def test_pool_weights_utterances_by_frame_count(rng):
    pool = CorrelationPool()
    refs, counts = [], []
    for n_frames, noise in ((10, 0.2), (30, 2.0), (75, 0.7)):
        x = rng.normal(size=n_frames)
        y = x + noise * rng.normal(size=n_frames)
        mask = np.ones(n_frames, bool)
        mask[:3] = False                       # silence at the start: not counted
        pool.add(y, x, mask=mask)
        refs.append(stats.pearsonr(y[3:], x[3:])[0])
        counts.append(n_frames - 3)
    expected = np.dot(refs, counts) / np.sum(counts)
    assert pool.mean()[0] == pytest.approx(expected, abs=1e-12)
    # the frame weighting differs from a plain mean of the utterances here
    assert abs(expected - np.mean(refs)) > 1e-3
    assert pool.utterances == 3


def test_pm_weights_pcs_by_eigenvalue():
    # eq. 10 on a hand-made case: (4·0.9 + 2·0.5 + 1·(−0.2)) / (4 + 2 + 1)
    cc = np.array([0.9, 0.5, -0.2])
    eig = np.array([4.0, 2.0, 1.0])
    assert performance_measure(cc, eig) == pytest.approx((3.6 + 1.0 - 0.2) / 7.0)
    # an undefined PC leaves both sums
    cc_nan = np.array([0.9, np.nan, -0.2])
    assert performance_measure(cc_nan, eig) == pytest.approx((3.6 - 0.2) / 5.0)
    assert np.isnan(performance_measure(np.array([np.nan]), np.array([1.0])))
    with pytest.raises(FacelabError):
        performance_measure(cc, eig[:2])


def test_face_points_found_through_fdp_ids():
    layout = read_markers(LAYOUT)
    names = layout.names
    fdps = {m.name: m.fdp for m in layout.markers}
    cols = face_point_columns(names, fdps)
    assert set(cols) == set(FACE_POINTS)
    assert cols["upper_lip_y"] == [(names.index(layout.by_fdp("8.1").name), 1)]
    assert cols["lower_lip_y"] == [(names.index(layout.by_fdp("8.2").name), 1)]
    corners = sorted(names.index(layout.by_fdp(f).name) for f in ("8.3", "8.4"))
    assert sorted(i for i, _ in cols["lip_corners_x"]) == corners
    assert all(axis == 0 for _, axis in cols["lip_corners_x"])
    lip = sorted(i for i, m in enumerate(layout.markers) if m.fdp.split(".")[0] == "8")
    assert sorted(i for i, _ in cols["lip_z"]) == lip and len(lip) >= 4
    assert all(axis == 2 for _, axis in cols["lip_z"])


def test_face_points_do_not_match_lookalike_ids():
    names = ("a", "b", "c", "d")
    fdps = {"a": "18.1", "b": "8.10", "c": "2.1", "d": ""}
    cols = face_point_columns(names, fdps)
    assert cols["upper_lip_y"] == [] and cols["lip_corners_x"] == []
    assert cols["lip_z"] == [(1, 2)]          # 8.10 is an 8.x point, 18.1 is not


def test_speech_mask_follows_the_phones():
    phones = (Interval(0.0, 0.2, "sil"), Interval(0.2, 0.3, "m"), Interval(0.3, 0.4, "sp"),
              Interval(0.4, 0.55, "a"), Interval(0.55, 0.8, "sil"))
    times = np.arange(25) / 30.0
    # speech = not sil (a short pause between words is inside the speech region, as in synthesis)
    mask = speech_mask(phones, times)
    np.testing.assert_array_equal(mask, (times >= 0.2) & (times < 0.55))
    strict = speech_mask(phones, times, pauses={"sil", "sp"})
    expected = ((times >= 0.2) & (times < 0.3)) | ((times >= 0.4) & (times < 0.55))
    np.testing.assert_array_equal(strict, expected)
    assert not speech_mask(phones, np.array([0.9])).any()


def test_rmse_of_a_known_offset(rng):
    truth = rng.normal(size=(40, 5, 3))
    shifted = truth + np.array([3.0, 4.0, 0.0])
    shifted[5, 2] = np.nan
    mask = np.ones(40, bool)
    mask[:10] = False
    se, n = rmse_accumulate(shifted, truth, mask)
    assert n == 30 * 5 - 0 and np.sqrt(se / n) == pytest.approx(5.0)
    mask[:10] = True
    se, n = rmse_accumulate(shifted, truth, mask)
    assert n == 40 * 5 - 1 and np.sqrt(se / n) == pytest.approx(5.0)


def test_motion_stats_measure_spread_and_white_jitter(rng):
    """A slow sinusoid plus white noise: std is numpy's over the speech frames, about each
    utterance's own mean; the jitter bound recovers the noise's std (a 0.3 Hz sine at 30 fps has
    negligible curvature)."""
    from pipeline.evaluation.diagnostics import MotionStats

    stats = MotionStats()
    pieces = []
    for offset in (0.0, 5.0):                               # a different mean per utterance
        t = np.arange(3000) / 30.0
        clean = offset + 2.0 * np.sin(2 * np.pi * 0.3 * t)
        noisy = clean + rng.normal(0.0, 0.1, t.size)
        mask = np.ones(t.size, dtype=bool)
        mask[:100] = False                                  # silence frames are left out
        stats.add(noisy[:, None], mask)
        pieces.append(noisy[mask] - noisy[mask].mean())
    out = stats.report()
    assert out["std_mm"] == pytest.approx(np.std(np.concatenate(pieces)), rel=1e-5)
    assert out["jitter_mm"] == pytest.approx(0.1, rel=0.05)
