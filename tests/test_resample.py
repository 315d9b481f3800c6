"""Resampling onto the audio clock: against numpy's interp, analytic signals and brute force."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.core.resample import frame_times, resample_nearest, resample_positions


def _jittered_times(rng, n, fps=30.0, start=0.013):
    """(n, 2) t_left, t_right: nominal 1/fps spacing with capture jitter and a small offset."""
    base = start + np.arange(n) / fps + rng.uniform(-0.004, 0.004, n)
    return np.column_stack([base, base + rng.uniform(0.0, 0.002, n)])


def test_output_clock_is_k_over_fps(rng):
    times = _jittered_times(rng, 90)
    out = resample_positions(np.zeros((90, 2, 3)), times, fps=30.0)
    np.testing.assert_array_equal(out.times_s, np.arange(out.times_s.size) / 30.0)
    assert out.times_s[-1] <= times[-1].mean() < out.times_s[-1] + 1 / 30.0


def test_matches_numpy_interp_without_gaps(rng):
    times = _jittered_times(rng, 120)
    values = rng.normal(0.0, 5.0, (120, 4, 3))
    out = resample_positions(values, times, fps=30.0, n_frames=130)
    t = times.mean(axis=1)
    inside = (out.times_s >= t[0]) & (out.times_s <= t[-1])
    for m in range(4):
        for d in range(3):
            expected = np.interp(out.times_s[inside], t, values[:, m, d])
            np.testing.assert_allclose(out.positions_mm[inside, m, d], expected, atol=1e-12)
    assert np.isnan(out.positions_mm[~inside]).all()          # no extrapolation
    assert not out.bridged.any()


def test_a_linear_motion_is_reproduced_exactly(rng):
    times = _jittered_times(rng, 60)
    t = times.mean(axis=1)
    velocity = np.array([3.0, -2.0, 0.5])
    values = (10.0 + t[:, None] * velocity)[:, None, :]
    out = resample_positions(values, times, fps=60.0)
    ok = np.isfinite(out.positions_mm[:, 0, 0])
    np.testing.assert_allclose(out.positions_mm[ok, 0], 10.0 + out.times_s[ok, None] * velocity,
                               atol=1e-12)
    assert ok.sum() >= 60 * (t[-1] - t[0]) - 1


def test_missing_samples_stay_missing_unless_bridged(rng):
    t = np.arange(20) / 10.0                                   # camera at 10 fps, clock at 40
    values = np.column_stack([t, 2 * t, 3 * t])[:, None, :].copy()
    values[7, 0, 1] = np.nan                                   # one coordinate lost: sample lost
    out = resample_positions(values, t, fps=40.0)
    tau = out.times_s
    gap = (tau > t[6]) & (tau < t[8])
    assert np.isnan(out.positions_mm[gap]).all()
    near = ~gap & (tau <= t[-1])
    np.testing.assert_allclose(out.positions_mm[near, 0], tau[near, None] * [1, 2, 3], atol=1e-12)
    bridged = resample_positions(values, t, fps=40.0, max_gap_s=0.2)
    np.testing.assert_allclose(bridged.positions_mm[gap, 0], tau[gap, None] * [1, 2, 3], atol=1e-12)
    assert bridged.bridged[gap, 0].all() and not bridged.bridged[~gap, 0].any()
    too_long = resample_positions(values, t, fps=40.0, max_gap_s=0.19)
    assert np.isnan(too_long.positions_mm[gap]).all()


def test_a_sample_on_the_output_clock_keeps_its_value_next_to_a_gap():
    t = np.arange(6) / 30.0
    values = np.arange(6.0)[:, None, None] * np.ones((1, 1, 3))
    values[3] = np.nan
    out = resample_positions(values, t, fps=30.0)
    np.testing.assert_allclose(out.positions_mm[[2, 4], 0, 0], [2.0, 4.0])
    assert np.isnan(out.positions_mm[3]).all()


def test_a_marker_never_seen_is_all_nan(rng):
    times = _jittered_times(rng, 10)
    values = rng.normal(size=(10, 2, 3))
    values[:, 1] = np.nan
    out = resample_positions(values, times, fps=30.0)
    assert np.isnan(out.positions_mm[:, 1]).all() and np.isfinite(out.positions_mm[1:-1, 0]).all()


def test_nearest_matches_brute_force(rng):
    times = _jittered_times(rng, 50)
    t = times.mean(axis=1)
    score = rng.uniform(0.0, 1.0, (50, 3))
    out = resample_nearest(score, times, fps=30.0, n_frames=55)
    tau = np.arange(55) / 30.0
    nearest = np.argmin(np.abs(tau[:, None] - t[None]), axis=1)
    inside = (tau >= t[0]) & (tau <= t[-1])
    np.testing.assert_array_equal(out[inside], score[nearest[inside]])
    assert np.isnan(out[~inside]).all()


def test_nearest_keeps_strings_and_fills_outside():
    t = np.array([0.02, 0.05, 0.08])
    source = np.array([["tracked"], ["manual"], ["interpolated"]])
    out = resample_nearest(source, t, fps=50.0, n_frames=6, fill="missing")
    # Clock 0, .02, .04, .06, .08, .10 s: 0.04 and 0.06 are both nearest the frame at 0.05.
    assert out[:, 0].tolist() == ["missing", "tracked", "manual", "manual", "interpolated",
                                  "missing"]


def test_frame_times_use_the_mean_of_both_cameras():
    np.testing.assert_allclose(frame_times(np.array([[0.0, 0.01], [0.033, 0.035]])), [0.005, 0.034])


@pytest.mark.parametrize("kwargs, match", [
    ({"frame_times_s": np.array([0.0, 0.1, 0.1, 0.2])}, "increase"),
    ({"frame_times_s": np.array([0.0, np.nan, 0.1, 0.2])}, "finite"),
    ({"frame_times_s": np.arange(3) / 30.0}, "frames on axis 0"),
    ({"fps": 0.0}, "frame rate"),
    ({"max_gap_s": -1.0}, "duration"),
])
def test_bad_input_is_refused(kwargs, match):
    args = {"positions_mm": np.zeros((4, 2, 3)), "frame_times_s": np.arange(4) / 30.0, "fps": 30.0}
    args.update(kwargs)
    with pytest.raises(FacelabError, match=match):
        resample_positions(**args)
