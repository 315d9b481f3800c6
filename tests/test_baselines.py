"""Per-phone and triphone mean baselines on synthetic corpora where the answer is known."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.evaluation.baselines import fit_phone_means, frame_positions, predict
from pipeline.formats.textgrid import Interval

FPS = 30.0
PHONES = ("a", "b", "m", "o", "s")


def _alignment(rng, n_phones):
    """sil, random phones (60–200 ms), sil; returns intervals and frame times."""
    labels = ["sil"] + list(rng.choice(PHONES, size=n_phones)) + ["sil"]
    durations = rng.uniform(0.06, 0.2, size=len(labels))
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    phones = tuple(Interval(float(edges[i]), float(edges[i + 1]), str(lab))
                   for i, lab in enumerate(labels))
    times = np.arange(int(edges[-1] * FPS)) / FPS
    return phones, times


def _trajectory(phones, times, value):
    """PCs (T, K) from ``value(context, relative)`` per frame; pauses zero."""
    index, relative = frame_positions(phones, times)
    labels = ["sil"] + [p.label for p in phones] + ["sil"]
    out = []
    for i, r in zip(index, relative):
        context = (labels[i], labels[i + 1], labels[i + 2])
        out.append(np.zeros(3) if context[1] in ("sil", "sp") else value(context, r))
    return np.array(out)


def test_frame_positions_relative_to_the_phone():
    phones = (Interval(0.0, 0.1, "sil"), Interval(0.1, 0.3, "a"), Interval(0.3, 0.4, "sil"))
    index, rel = frame_positions(phones, np.array([0.05, 0.1, 0.2, 0.299, 0.35, 0.5]))
    np.testing.assert_array_equal(index, [0, 1, 1, 1, 2, -1])
    np.testing.assert_allclose(rel[:5], [0.5, 0.0, 0.5, 0.995, 0.5])


def test_phone_mean_is_exact_when_each_phone_has_one_shape(rng):
    shape = {p: rng.normal(size=3) for p in PHONES}
    value = lambda context, r: shape[context[1]]                    # noqa: E731
    train = []
    for _ in range(25):
        phones, times = _alignment(rng, 8)
        train.append((phones, times, _trajectory(phones, times, value)))
    means = fit_phone_means(train, bins=4)
    assert set(means.phones) == set(PHONES)
    for p in PHONES:
        seen = np.all(np.isfinite(means.phone_pcs[means.phones.index(p)]), axis=1)
        np.testing.assert_allclose(means.phone_pcs[means.phones.index(p)][seen],
                                   np.broadcast_to(shape[p], (seen.sum(), 3)), atol=1e-12)
    phones, times = _alignment(rng, 10)
    truth = _trajectory(phones, times, value)
    for kind in ("phone_mean", "triphone_mean"):
        np.testing.assert_allclose(predict(means, phones, times, kind=kind), truth, atol=1e-12)


def test_triphone_mean_captures_context_and_backs_off(rng):
    shape = {p: rng.normal(size=3) for p in PHONES}
    left = {p: rng.normal(size=3) for p in PHONES + ("sil",)}
    value = lambda context, r: shape[context[1]] + 0.8 * left[context[0]]   # noqa: E731
    train = []
    for _ in range(60):
        phones, times = _alignment(rng, 8)
        train.append((phones, times, _trajectory(phones, times, value)))
    means = fit_phone_means(train, bins=1)
    phones, times = _alignment(rng, 12)
    truth = _trajectory(phones, times, value)
    tri = predict(means, phones, times, kind="triphone_mean")
    mono = predict(means, phones, times, kind="phone_mean")
    index, _ = frame_positions(phones, times)
    labels = ["sil"] + [p.label for p in phones] + ["sil"]
    for frame, i in enumerate(index):
        context = tuple(labels[i:i + 3])
        if context[1] == "sil":
            assert np.all(tri[frame] == 0) and np.all(mono[frame] == 0)
        elif context in means.triphones:
            np.testing.assert_allclose(tri[frame], truth[frame], atol=1e-12)
        else:                                   # an unseen triphone backs off to the phone
            np.testing.assert_allclose(tri[frame], mono[frame], atol=1e-12)
    # the phone mean is the frame-weighted mean over the phone's contexts
    p = PHONES[0]
    frames = [(pcs[k]) for ph, t, pcs in train for k, i in enumerate(frame_positions(ph, t)[0])
              if i >= 0 and ph[i].label == p]
    np.testing.assert_allclose(means.phone_pcs[means.phones.index(p), 0], np.mean(frames, axis=0))
    assert np.mean((tri - truth) ** 2) < np.mean((mono - truth) ** 2)


def test_linear_motion_interpolates_between_bin_centres(rng):
    slope = {p: rng.normal(size=3) for p in PHONES}
    value = lambda context, r: slope[context[1]] * r                # noqa: E731
    train = []
    for _ in range(80):
        phones, times = _alignment(rng, 8)
        train.append((phones, times, _trajectory(phones, times, value)))
    means = fit_phone_means(train, bins=5)
    phones, times = _alignment(rng, 10)
    truth = _trajectory(phones, times, value)
    error = np.abs(predict(means, phones, times) - truth).max()
    assert error < 0.35 * max(np.abs(s).max() for s in slope.values())
    # interpolating beats holding one value per phone
    flat = fit_phone_means(train, bins=1)
    assert np.mean((predict(means, phones, times) - truth) ** 2) < \
        0.5 * np.mean((predict(flat, phones, times) - truth) ** 2)


def test_missing_frames_are_left_out_and_unknown_phones_predict_neutral(rng):
    phones, times = _alignment(rng, 8)
    pcs = _trajectory(phones, times, lambda c, r: np.ones(3))
    pcs[::2] = np.nan
    means = fit_phone_means([(phones, times, pcs)], bins=1)
    seen = [p for p in means.phones]
    for p in seen:
        np.testing.assert_allclose(means.phone_pcs[means.phones.index(p), 0], 1.0)
    unknown = (Interval(0.0, 0.3, "z"),)
    assert np.all(predict(means, unknown, np.arange(9) / FPS) == 0)
    with pytest.raises(FacelabError):
        fit_phone_means([(phones, times, pcs)], bins=0)
    with pytest.raises(FacelabError):
        predict(means, phones, times, kind="viseme")
