"""MFCC features (pipeline/speech/mfcc.py) against a second, loop-based implementation and known answers."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.fft

from pipeline.core.audio import Audio
from pipeline.core.errors import FacelabError
from pipeline.speech.mfcc import delta_coefficients, hz_from_mel, mel_filterbank, mel_from_hz, mfcc_features


def _reference_mfcc(x: np.ndarray, rate: int, n_mels: int = 26, n_ceps: int = 13) -> np.ndarray:
    """Frame by frame, with explicit formulas: no shared code with pipeline.speech.mfcc."""
    frame_len, hop, n_fft = int(0.025 * rate), int(0.010 * rate), 512
    y = np.empty_like(x)
    y[0] = x[0]
    for i in range(1, x.size):
        y[i] = x[i] - 0.97 * x[i - 1]
    n = np.arange(frame_len)
    window = 0.54 - 0.46 * np.cos(2 * np.pi * n / (frame_len - 1))
    lo, hi = 0.0, 2595 * np.log10(1 + (rate / 2) / 700)
    centres_hz = [700 * (10 ** ((lo + (hi - lo) * i / (n_mels + 1)) / 2595) - 1) for i in range(n_mels + 2)]
    freqs = np.arange(n_fft // 2 + 1) * rate / n_fft
    fb = np.zeros((n_mels, freqs.size))
    for m in range(n_mels):
        left, c, r = centres_hz[m:m + 3]
        for k, f in enumerate(freqs):
            if left <= f <= c:
                fb[m, k] = (f - left) / (c - left)
            elif c < f <= r:
                fb[m, k] = (r - f) / (r - c)
    out = []
    for start in range(0, x.size - frame_len + 1, hop):
        frame = y[start:start + frame_len] * window
        spectrum = np.fft.fft(frame, n_fft)[:n_fft // 2 + 1]
        logmel = np.log(np.maximum(fb @ (spectrum.real ** 2 + spectrum.imag ** 2), 1e-10))
        ceps = np.array([np.sqrt((1 if q == 0 else 2) / n_mels)
                         * sum(logmel[m] * np.cos(np.pi * q * (2 * m + 1) / (2 * n_mels))
                               for m in range(n_mels)) for q in range(n_ceps)])
        out.append(ceps * (1 + 11 * np.sin(np.pi * np.arange(n_ceps) / 22)))
    return np.array(out)


def test_cepstra_match_a_loop_based_reference(rng):
    x = rng.normal(0, 0.1, 16000 // 4) + 0.3 * np.sin(2 * np.pi * 440 * np.arange(4000) / 16000)
    got = mfcc_features(x, deltas=False, cmn=False)
    want = _reference_mfcc(x, 16000)
    assert got.values.shape == want.shape == (1 + (4000 - 400) // 160, 13)
    np.testing.assert_allclose(got.values, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.times_s, 0.0125 + 0.010 * np.arange(want.shape[0]))
    assert got.kind == "mfcc"


def test_full_features_have_39_zero_mean_columns_made_of_deltas(rng):
    x = rng.normal(0, 0.1, 16000)
    full = mfcc_features(x)
    plain = mfcc_features(x, deltas=False, cmn=False).values
    assert full.values.shape == (98, 39)
    np.testing.assert_allclose(full.values.mean(0), 0, atol=1e-9)
    d1 = delta_coefficients(plain)
    np.testing.assert_allclose(full.values[:, 13:26], d1 - d1.mean(0), atol=1e-9)
    np.testing.assert_allclose(full.values[:, :13], plain - plain.mean(0), atol=1e-9)


def test_deltas_of_a_ramp_are_its_slope_and_of_a_constant_zero():
    t = np.arange(20.0)[:, None]
    ramp = np.hstack([3 * t, -0.5 * t, np.full_like(t, 7)])
    d = delta_coefficients(ramp)
    np.testing.assert_allclose(d[2:-2], np.tile([3, -0.5, 0], (16, 1)), atol=1e-12)
    np.testing.assert_allclose(d[:, 2], 0, atol=1e-12)


def test_mel_scale_and_filterbank_shape():
    assert mel_from_hz(1000) == pytest.approx(1000, abs=0.1)
    np.testing.assert_allclose(hz_from_mel(mel_from_hz([0, 300, 4000, 8000])), [0, 300, 4000, 8000])
    fb = mel_filterbank(n_mels=26, n_fft=512, rate_hz=16000)
    assert fb.shape == (26, 257) and fb.min() >= 0 and fb.max() <= 1
    # Neighbouring triangles overlap so that between the first and last centres they sum to 1.
    bins = np.arange(257) * 16000 / 512
    edges = hz_from_mel(np.linspace(0, mel_from_hz(8000), 28))
    inside = (bins >= edges[1]) & (bins <= edges[-2])
    np.testing.assert_allclose(fb[:, inside].sum(0), 1.0, atol=1e-9)


def test_a_tone_peaks_in_the_filter_around_its_frequency():
    x = np.sin(2 * np.pi * 1000 * np.arange(8000) / 16000)
    fb = mel_filterbank()
    from pipeline.speech.mfcc import frame_signal
    frames = frame_signal(x, frame_len=400, hop=160)
    power = np.abs(np.fft.rfft(frames * np.hamming(400), 512)) ** 2
    peak = int(np.argmax((power @ fb.T).mean(0)))
    centres = hz_from_mel(np.linspace(0, mel_from_hz(8000), 28))[1:-1]
    assert abs(centres[peak] - 1000) < 100


def test_audio_objects_short_audio_and_bad_input():
    audio = Audio(samples=np.zeros(16000), rate_hz=16000)
    assert mfcc_features(audio).values.shape == (98, 39)
    assert mfcc_features(np.zeros(100)).values.shape == (0, 39)
    with pytest.raises(FacelabError, match="22050 Hz"):
        mfcc_features(Audio(samples=np.zeros(22050), rate_hz=22050))
    with pytest.raises(FacelabError, match="mono"):
        mfcc_features(np.zeros((100, 2)))
    with pytest.raises(FacelabError, match="n_ceps"):
        mfcc_features(np.zeros(1000), n_ceps=40)


def test_dither_is_deterministic_and_gives_silence_a_noise_floor():
    silence = np.zeros(8000)
    plain = mfcc_features(silence, cmn=False, deltas=False).values
    assert np.ptp(plain, axis=0).max() == 0.0                 # digital silence: constant frames
    a = mfcc_features(silence, cmn=False, deltas=False, dither=1 / 32768).values
    b = mfcc_features(silence, cmn=False, deltas=False, dither=1 / 32768).values
    np.testing.assert_array_equal(a, b)
    # the noise floor: white noise of variance s², pre-emphasised (power gain |1 - 0.97 e^-jw|²)
    # and windowed, puts s² Σ window² Σ_k filter_k gain_k in each mel filter; c0 = Σ log / √26
    fb = mel_filterbank(n_mels=26, n_fft=512)
    w = np.pi * np.arange(257) / 256
    gain = 1 + 0.97 ** 2 - 2 * 0.97 * np.cos(w)
    expected = (1 / 32768) ** 2 * (np.hamming(400) ** 2).sum() * (fb @ gain)
    expected_c0 = np.log(expected).sum() / np.sqrt(26)
    assert a[:, 0].mean() == pytest.approx(expected_c0, abs=0.1 * abs(expected_c0))
    assert a[:, 1:].std() > 0
    with pytest.raises(FacelabError, match="dither"):
        mfcc_features(silence, dither=-1.0)


def _log_mel(features: np.ndarray) -> np.ndarray:
    """Log mel energies back from 26 unliftered cepstra (the orthonormal DCT inverted)."""
    lifter = 1.0 + 22 / 2.0 * np.sin(np.pi * np.arange(26) / 22)
    return scipy.fft.idct(features / lifter, type=2, norm="ortho", axis=1)


def test_the_floor_lifts_quiet_frames_to_so_many_db_below_the_loudest(rng):
    t = np.arange(16000) / 16000
    loud = 0.3 * np.sin(2 * np.pi * 440 * t[:8000]) + 0.05 * rng.standard_normal(8000)
    quiet = 1e-4 * rng.standard_normal(8000)
    x = np.concatenate([loud, quiet])
    settings = dict(cmn=False, deltas=False, n_ceps=26)
    plain = _log_mel(mfcc_features(x, **settings).values)
    floored = _log_mel(mfcc_features(x, floor_db=30.0, **settings).values)
    peak = plain.max(axis=0)
    np.testing.assert_allclose(floored, np.maximum(plain, peak - 3.0 * np.log(10)), atol=1e-6)
    assert np.any(floored > plain + 1.0)           # the quiet half was below the floor
    whole = _log_mel(mfcc_features(x, floor_db=30.0, floor_per_band=False, **settings).values)
    np.testing.assert_allclose(whole, np.maximum(plain, plain.max() - 3.0 * np.log(10)), atol=1e-6)


def test_variance_normalisation_gives_unit_columns(rng):
    x = rng.standard_normal(16000) * np.repeat([0.01, 0.3], 8000)
    values = mfcc_features(x, cvn=True).values
    np.testing.assert_allclose(values.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(values.std(axis=0), 1.0, atol=1e-9)
