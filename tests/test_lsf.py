"""Tests of pipeline.speech.lsf (paper section 3.2) and ``facelab features``.

References are independent of the module: scipy.signal.lfilter for pre-emphasis,
scipy.signal.get_window for the Hamming window, numpy.correlate for the autocorrelation,
scipy.linalg.solve_toeplitz for the normal equations, numpy.roots of the sum and difference
polynomials for the LSFs, analytic LSFs of order-2 and all-pole-free polynomials.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest
import soundfile
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_toeplitz
from scipy.signal import get_window, lfilter, resample_poly

from app.cli import main as cli_main
from pipeline.core.audio import Audio, load_audio
from pipeline.core.errors import CancelledError, FacelabError
from pipeline.speech.espeak import VoiceSpec, synthesize
from pipeline.speech.lsf import lpc, lpc_to_lsf, lsf_features, lsf_to_lpc
from pipeline.speech.sentences import load_sentences, words_of

RATE = 16000
ORDER = 18
FRAME = 400
HOP = 160


@pytest.fixture(scope="module")
def speech() -> np.ndarray:
    """Turkish speech at 16 kHz: three sentences, two voices (about 8 s)."""
    sentences = load_sentences()[:3]
    voices = [VoiceSpec("m", variant="m3", pitch=35), VoiceSpec("f", variant="f2", pitch=70)]
    parts = [synthesize(words_of(s), voices[k % 2]) for k, s in enumerate(sentences)]
    return np.concatenate([resample_poly(p.audio.astype(np.float64), 320, 441) for p in parts])


def reference_frames(x: np.ndarray) -> np.ndarray:
    emphasised = lfilter([1.0, -0.97], [1.0], x)
    window = get_window("hamming", FRAME, fftbins=False)
    starts = np.arange(0, x.shape[0] - FRAME + 1, HOP)
    return np.stack([emphasised[s:s + FRAME] * window for s in starts])


def reference_lpc(frame: np.ndarray, order: int, *, conditioned: bool) -> np.ndarray:
    r = np.correlate(frame, frame, "full")[frame.shape[0] - 1:][:order + 1].copy()
    if conditioned:             # the conditioning the module documents
        r *= np.exp(-0.5 * (2 * np.pi * 10.0 * np.arange(order + 1) / RATE) ** 2)
        r[0] = r[0] * (1 + 1e-9) + frame.shape[0] * 1e-12
    return np.concatenate([[1.0], solve_toeplitz(r[:order], -r[1:order + 1])])


def reference_lsf(a: np.ndarray) -> np.ndarray:
    """Angles of the unit-circle roots of P and Q from numpy.roots, trivial roots removed."""
    p = a.shape[0] - 1
    ext = np.concatenate([a, [0.0]])
    angles = []
    for poly, trivial in ((ext + ext[::-1], -1.0), (ext - ext[::-1], 1.0)):
        roots = np.roots(poly)
        roots = np.delete(roots, np.argmin(np.abs(roots - trivial)))
        np.testing.assert_allclose(np.abs(roots), 1.0, atol=1e-6)
        upper = np.angle(roots)
        angles.extend(upper[upper > 0])
    assert len(angles) == p
    return np.sort(angles)


def step_up(reflection: np.ndarray) -> np.ndarray:
    """LPC polynomial from reflection coefficients (|k| < 1 → minimum phase)."""
    a = np.array([1.0])
    for k in reflection:
        ext = np.concatenate([a, [0.0]])
        a = ext + k * ext[::-1]
    return a


def assert_valid_lsf(lsf: np.ndarray) -> None:
    assert np.all(np.isfinite(lsf))
    assert np.all(lsf > 0) and np.all(lsf < np.pi)
    assert np.all(np.diff(lsf, axis=-1) > 0)


def test_lsf_features_match_an_independent_chain_on_speech(speech):
    features = lsf_features(speech)
    frames = reference_frames(speech)
    assert features.kind == "lsf" and features.values.shape == (frames.shape[0], ORDER)
    np.testing.assert_allclose(features.times_s, (np.arange(frames.shape[0]) * HOP + 200) / RATE)
    voiced = np.flatnonzero(np.sum(frames ** 2, axis=1) > 1e-4 * np.max(np.sum(frames ** 2, 1)))
    assert voiced.size > 300
    picks = voiced[:: max(1, voiced.size // 150)]
    for f in picks:
        ref = reference_lsf(reference_lpc(frames[f], ORDER, conditioned=True))
        np.testing.assert_allclose(features.values[f], ref, atol=1e-6, rtol=0)
    assert_valid_lsf(features.values)


def test_lpc_to_lsf_matches_numpy_roots_to_1e_6(speech):
    frames = reference_frames(speech)[::3]
    a, _ = lpc(frames, ORDER, noise_floor=0.0, floor_rms=0.0, lag_window_hz=0.0)
    energetic = np.sum(frames ** 2, axis=1) > 1e-6
    lsf = lpc_to_lsf(a[energetic])
    worst = max(np.max(np.abs(lsf[k] - reference_lsf(a[energetic][k]))) for k in range(len(lsf)))
    assert worst < 1e-6


def test_lpc_matches_solve_toeplitz(speech, rng):
    frames = reference_frames(speech)[::7]
    frames = frames[np.sum(frames ** 2, axis=1) > 1e-6]
    plain, gain = lpc(frames, ORDER, noise_floor=0.0, floor_rms=0.0, lag_window_hz=0.0)
    conditioned, _ = lpc(frames, ORDER)
    for k in range(frames.shape[0]):
        np.testing.assert_allclose(plain[k], reference_lpc(frames[k], ORDER, conditioned=False),
                                   atol=1e-8)
        np.testing.assert_allclose(conditioned[k],
                                   reference_lpc(frames[k], ORDER, conditioned=True), atol=1e-8)
        # the prediction error energy: E = r₀ + Σ a_k r_k
        r = np.correlate(frames[k], frames[k], "full")[FRAME - 1:][:ORDER + 1]
        assert gain[k] ** 2 == pytest.approx(r @ plain[k], rel=1e-8)
    noise = rng.standard_normal(FRAME)
    single, _ = lpc(noise, 6, noise_floor=0.0, floor_rms=0.0, lag_window_hz=0.0)
    np.testing.assert_allclose(single, reference_lpc(noise, 6, conditioned=False), atol=1e-12)


def test_round_trips_on_speech(speech):
    lsf = lsf_features(speech).values
    a = lsf_to_lpc(lsf)
    np.testing.assert_allclose(a[:, 0], 1.0)
    np.testing.assert_allclose(lpc_to_lsf(a), lsf, atol=1e-9, rtol=0)
    frames = reference_frames(speech)[::5]
    a_speech, _ = lpc(frames, ORDER)
    np.testing.assert_allclose(lsf_to_lpc(lpc_to_lsf(a_speech)), a_speech, atol=1e-9)


def test_flat_polynomial_has_equally_spaced_lsfs():
    for order in (2, 10, 18):
        expected = np.arange(1, order + 1) * np.pi / (order + 1)
        a = np.zeros(order + 1)
        a[0] = 1.0
        np.testing.assert_allclose(lpc_to_lsf(a), expected, atol=1e-12)
        np.testing.assert_allclose(lsf_to_lpc(expected), a, atol=1e-12)


@pytest.mark.parametrize("radius, angle", [(0.9, 0.5), (0.5, 2.0), (0.99, 1.2), (0.3, 0.1)])
def test_order_two_lsfs_are_analytic(radius, angle):
    a1, a2 = -2 * radius * np.cos(angle), radius ** 2
    # P' = 1 + (a1 + a2 − 1) z⁻¹ + z⁻², Q' = 1 + (a1 − a2 + 1) z⁻¹ + z⁻²
    expected = np.arccos([(1 - a1 - a2) / 2, -(1 + a1 - a2) / 2])
    lsf = lpc_to_lsf(np.array([1.0, a1, a2]))
    np.testing.assert_allclose(lsf, expected, atol=1e-12)
    if radius > 0.8:                         # a sharp resonance: the pair brackets its angle
        assert lsf[0] < angle < lsf[1]


def test_unnormalised_and_batched_inputs():
    a = step_up(np.array([0.5, -0.3, 0.2, 0.1]))
    batch = np.stack([a, 2.0 * a, step_up(np.array([0.9, 0.1, -0.8, 0.4]))])
    lsf = lpc_to_lsf(batch)
    assert lsf.shape == (3, 4)
    np.testing.assert_allclose(lsf[0], lsf[1], atol=1e-14)
    np.testing.assert_allclose(lsf[0], lpc_to_lsf(a), atol=0)
    np.testing.assert_allclose(lsf[2], reference_lsf(batch[2]), atol=1e-9)


@pytest.mark.parametrize("kind", ["zeros", "dc", "tone", "low tone", "nyquist", "white noise",
                                  "two close tones", "lsb noise"])
def test_degenerate_signals_give_valid_lsfs(kind, rng):
    t = np.arange(RATE) / RATE
    signal = {
        "zeros": np.zeros(RATE),
        "dc": np.full(RATE, 0.99),
        "tone": np.sin(2 * np.pi * 1000 * t),
        "low tone": 0.5 * np.sin(2 * np.pi * 60 * t),
        "nyquist": np.cos(np.pi * np.arange(RATE)),
        "white noise": 0.1 * rng.standard_normal(RATE),
        "two close tones": np.sin(2 * np.pi * 1000 * t) + np.sin(2 * np.pi * 1040 * t),
        "lsb noise": np.round(0.4 * rng.standard_normal(RATE)) / 32768,
    }[kind]
    lsf = lsf_features(signal).values
    assert lsf.shape == (98, ORDER)
    assert_valid_lsf(lsf)
    assert np.min(np.diff(lsf, axis=1)) > 1e-4
    if kind == "zeros":           # digital silence: A(z) = 1
        np.testing.assert_allclose(lsf, np.tile(np.arange(1, 19) * np.pi / 19, (98, 1)),
                                   atol=1e-12)


def test_resonator_lsfs_straddle_its_formant(rng):
    formant_hz, bandwidth_hz = 1200.0, 80.0
    radius = np.exp(-np.pi * bandwidth_hz / RATE)
    theta = 2 * np.pi * formant_hz / RATE
    x = lfilter([1.0], [1.0, -2 * radius * np.cos(theta), radius ** 2],
                rng.standard_normal(2 * RATE))
    x /= np.max(np.abs(x))
    two = np.median(lsf_features(x, order=2, preemphasis=0.0).values, axis=0)
    assert two[0] < theta < two[1]
    # order 18: the most closely spaced pair (the sharpest peak) brackets the formant
    eighteen = np.median(lsf_features(x).values, axis=0)
    k = int(np.argmin(np.diff(eighteen)))
    assert eighteen[k] < theta < eighteen[k + 1]
    assert eighteen[k + 1] - eighteen[k] < 2 * np.pi * 2 * bandwidth_hz / RATE


def test_frames_centred_on_given_times(speech):
    times = np.arange(0, speech.shape[0] / RATE, 1 / 30)
    features = lsf_features(speech, frame_times_s=times)
    np.testing.assert_array_equal(features.times_s, times)
    emphasised = lfilter([1.0, -0.97], [1.0], speech)
    padded = np.concatenate([np.zeros(FRAME), emphasised, np.zeros(FRAME)])
    window = get_window("hamming", FRAME, fftbins=False)
    for k in (0, 7, 40, len(times) - 1):
        start = int(round(times[k] * RATE - FRAME / 2)) + FRAME
        a = reference_lpc(padded[start:start + FRAME] * window, ORDER, conditioned=True)
        np.testing.assert_allclose(features.values[k], reference_lsf(a), atol=1e-6)
    outside = lsf_features(speech, frame_times_s=np.array([-5.0, 1e4]))
    np.testing.assert_allclose(outside.values, np.tile(np.arange(1, 19) * np.pi / 19, (2, 1)))


def test_audio_at_another_rate_is_resampled(speech):
    native = resample_poly(speech, 441, 320)
    from_audio = lsf_features(Audio(samples=native, rate_hz=22050))
    direct = lsf_features(resample_poly(native, 320, 441))
    np.testing.assert_array_equal(from_audio.values, direct.values)


def test_progress_cancel_and_bad_input(speech):
    seen = []
    lsf_features(speech, progress=lambda f, m: seen.append(f))
    assert seen and seen[-1] == 1.0
    with pytest.raises(CancelledError):
        lsf_features(speech, cancel=lambda: True)
    with pytest.raises(FacelabError, match="even"):
        lsf_features(speech, order=17)
    with pytest.raises(FacelabError, match="mono"):
        lsf_features(np.zeros((100, 2)))
    with pytest.raises(FacelabError, match="NaN"):
        lsf_features(np.full(1000, np.nan))
    with pytest.raises(FacelabError, match="p even"):
        lpc_to_lsf(np.ones(4))
    with pytest.raises(FacelabError, match="strictly increasing"):
        lsf_to_lpc(np.array([0.5, 0.4]))
    assert lsf_features(np.zeros(100)).values.shape == (0, ORDER)


def test_non_minimum_phase_input_is_expanded_until_valid():
    a = np.poly([1.6, 0.5, 0.3 + 0.9j, 0.3 - 0.9j, -0.95, 0.1]).real
    lsf = lpc_to_lsf(a)
    assert_valid_lsf(lsf)
    assert np.all(np.abs(np.roots(lsf_to_lpc(lsf))) < 1)


@settings(max_examples=60, deadline=None)
@given(half_order=st.integers(1, 12),
       reflection=st.lists(st.floats(-0.97, 0.97), min_size=24, max_size=24))
def test_random_minimum_phase_lpc_round_trips(half_order, reflection):
    a = step_up(np.array(reflection[:2 * half_order]))
    lsf = lpc_to_lsf(a)
    assert_valid_lsf(lsf)
    np.testing.assert_allclose(lsf_to_lpc(lsf), a, atol=1e-9, rtol=0)


def read_csv(path):
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array(rows[1:], dtype=float)


def test_features_command_writes_lsf_csv(tmp_path, speech, capsys):
    wav = tmp_path / "utt.wav"
    soundfile.write(wav, resample_poly(speech, 441, 320), 22050, subtype="PCM_16")
    out = tmp_path / "out" / "f.csv"
    assert cli_main(["features", str(wav), "--out", str(out)]) == 0
    header, table = read_csv(out)
    assert header == ["t_s"] + [f"lsf{k}" for k in range(1, 19)]
    expected = lsf_features(load_audio(wav))
    np.testing.assert_allclose(table[:, 0], expected.times_s, atol=1e-9)
    np.testing.assert_allclose(table[:, 1:], expected.values, atol=1e-9)
    assert cli_main(["features", str(wav), "--out", str(out), "--fps", "30"]) == 0
    _, video = read_csv(out)
    np.testing.assert_allclose(video[:, 0], np.arange(video.shape[0]) / 30, atol=1e-9)
    assert cli_main(["features", str(tmp_path / "missing.wav"), "--out", str(out)]) == 2
    assert "missing.wav" in capsys.readouterr().err


def test_features_command_mfcc(tmp_path, speech, capsys):
    wav = tmp_path / "utt.wav"
    soundfile.write(wav, speech, RATE, subtype="FLOAT")
    out = tmp_path / "m.csv"
    assert cli_main(["features", str(wav), "--out", str(out), "--kind", "mfcc"]) == 0
    header, table = read_csv(out)
    assert header[0] == "t_s" and header[1] == "mfcc1"
    assert table.shape[1] == len(header) and np.all(np.isfinite(table))
    np.testing.assert_allclose(np.diff(table[:, 0]), 0.010, atol=1e-9)
