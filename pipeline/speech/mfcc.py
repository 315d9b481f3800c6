"""MFCC features for recognition and forced alignment (the paper's section 3.3).

Consumes mono speech (an ``Audio`` from :func:`pipeline.core.audio.load_audio` or a plain sample
array at ``rate_hz``); produces :class:`Features` with one row per frame: 13 cepstra (c0 or
log energy first, then c1..c12), and with ``deltas`` their first and second time derivatives
(39 values). The computation is the usual HTK-style chain:

optional dither (seeded Gaussian noise, so that digital silence has a noise floor) →
pre-emphasis 1 − 0.97 z⁻¹ → 25 ms Hamming frames every 10 ms → power spectrum (FFT of the
next power of two) → triangular mel filterbank (26 filters, 0 Hz to Nyquist, mel(f) =
2595 log10(1 + f/700)) → natural log (floored at 1e-10) → orthonormal DCT-II → sinusoidal
liftering c_n · (1 + L/2 sin(π n / L)), L = 22 → deltas by linear regression over ±2 frames
(edges repeated) → per-utterance cepstral mean normalisation (the mean over frames subtracted
from every column, deltas included). Optional: a floor on the filterbank energies relative to
the utterance's loudest frame (like HTK's silence floor) and variance normalisation.

Frame k covers samples ``[k·hop, k·hop + frame)``; its centre time ``k·hop + frame/2`` is in
``times_s``. Audio shorter than one frame gives zero frames.
"""
from __future__ import annotations

import numpy as np
import scipy.fft
import scipy.signal

from pipeline.core.audio import Features
from pipeline.core.errors import FacelabError

PREEMPHASIS = 0.97
LIFTER = 22
DELTA_WINDOW = 2
LOG_FLOOR = 1e-10
#: Seed of the dither noise (a fixed seed: the same audio always gives the same features).
DITHER_SEED = 0


def mel_from_hz(f_hz):
    """The mel scale, 2595 log10(1 + f / 700)."""
    return 2595.0 * np.log10(1.0 + np.asarray(f_hz, dtype=float) / 700.0)


def hz_from_mel(mel):
    """Inverse of :func:`mel_from_hz`."""
    return 700.0 * (10.0 ** (np.asarray(mel, dtype=float) / 2595.0) - 1.0)


def mel_filterbank(*, n_mels: int = 26, n_fft: int = 512, rate_hz: float = 16000,
                   low_hz: float = 0.0, high_hz: float | None = None) -> np.ndarray:
    """Triangular filters equally spaced on the mel scale.

    Returns
    -------
    ndarray, (n_mels, n_fft // 2 + 1)
        Weights applied to the power spectrum bins (bin k at ``k · rate_hz / n_fft`` Hz); each
        filter rises linearly from its left edge to 1 at its centre and falls to its right edge.
    """
    high_hz = rate_hz / 2 if high_hz is None else high_hz
    edges = hz_from_mel(np.linspace(mel_from_hz(low_hz), mel_from_hz(high_hz), n_mels + 2))
    bins = np.arange(n_fft // 2 + 1) * rate_hz / n_fft
    left, centre, right = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    rising = (bins - left) / (centre - left)
    falling = (right - bins) / (right - centre)
    return np.clip(np.minimum(rising, falling), 0.0, None)


def delta_coefficients(values: np.ndarray, *, window: int = DELTA_WINDOW) -> np.ndarray:
    """Regression deltas over ±``window`` frames, edges repeated (HTK's formula).

    ``d_t = Σ_k k (x_{t+k} − x_{t−k}) / (2 Σ_k k²)``; ``values`` is (F, D), the result too.
    """
    values = np.asarray(values, dtype=float)
    if values.shape[0] == 0:
        return values.copy()
    padded = np.pad(values, ((window, window), (0, 0)), mode="edge")
    n = values.shape[0]
    out = np.zeros_like(values)
    for k in range(1, window + 1):
        out += k * (padded[window + k:window + k + n] - padded[window - k:window - k + n])
    return out / (2.0 * sum(k * k for k in range(1, window + 1)))


def _samples(audio, rate_hz: int) -> np.ndarray:
    samples = getattr(audio, "samples", audio)
    source_rate = getattr(audio, "rate_hz", rate_hz)
    samples = np.asarray(samples, dtype=float)
    if samples.ndim != 1:
        raise FacelabError(f"expected mono samples of shape (n,), got shape {samples.shape}",
                           field="audio")
    if int(source_rate) != int(rate_hz):
        raise FacelabError(f"is sampled at {source_rate} Hz; expected {rate_hz} Hz "
                           f"(load it with load_audio(path, rate_hz={rate_hz}))", field="audio")
    if not np.all(np.isfinite(samples)):
        raise FacelabError("holds NaN or infinite samples", field="audio")
    return samples


def frame_signal(samples: np.ndarray, *, frame_len: int, hop: int) -> np.ndarray:
    """(F, frame_len) view-copy of the frames ``[k·hop, k·hop + frame_len)``."""
    n_frames = 0 if samples.shape[0] < frame_len else 1 + (samples.shape[0] - frame_len) // hop
    if n_frames == 0:
        return np.zeros((0, frame_len))
    return np.lib.stride_tricks.sliding_window_view(samples, frame_len)[::hop][:n_frames]


def mfcc_features(audio, *, rate_hz: int = 16000, n_mels: int = 26, n_ceps: int = 13,
                  frame_s: float = 0.025, hop_s: float = 0.010, deltas: bool = True,
                  cmn: bool = True, cvn: bool = False, energy: bool = False,
                  dither: float = 0.0, floor_db: float | None = None,
                  floor_per_band: bool = True) -> Features:
    """Mel-frequency cepstral coefficients with deltas, one row per frame.

    Parameters
    ----------
    audio
        ``Audio`` (its ``samples`` at ``rate_hz``) or an (n,) array of samples at ``rate_hz``.
    rate_hz
        Sample rate, Hz.
    n_mels, n_ceps
        Mel filters and cepstra kept (c0..c_{n_ceps-1}).
    frame_s, hop_s
        Frame length and hop, seconds.
    deltas
        Append first and second regression deltas (3 × ``n_ceps`` columns).
    cmn
        Subtract the per-utterance mean of every column.
    cvn
        Also divide every column by its per-utterance standard deviation (cepstral mean and
        variance normalisation, CMVN; a speaker's or a channel's spread no longer matters).
    energy
        Put the log frame energy (of the pre-emphasised, unwindowed frame) in place of c0.
    dither
        Standard deviation (full-scale units) of Gaussian noise added to the samples first, from
        a generator with a fixed seed (so the result is deterministic). It gives digital
        silence a noise floor, as in HTK's ADDDITHER and Kaldi's ``dither``; 0 adds nothing.
    floor_db
        Floor every mel filter's energy at this many dB below its largest value in the
        utterance (``floor_per_band``) or below the largest of all filters; None: no floor.

    Returns
    -------
    Features
        ``times_s`` (F,) frame centres in seconds; ``values`` (F, n_ceps) or (F, 3 n_ceps);
        ``kind = "mfcc"``.
    """
    if not (1 <= n_ceps <= n_mels):
        raise FacelabError(f"must lie in 1..n_mels={n_mels}, got {n_ceps}", field="n_ceps")
    if not (0 < hop_s <= frame_s):
        raise FacelabError(f"hop {hop_s} s and frame {frame_s} s: expected 0 < hop <= frame",
                           field="hop_s")
    samples = _samples(audio, rate_hz)
    if not (np.isfinite(dither) and dither >= 0):
        raise FacelabError(f"must be a finite value >= 0, got {dither}", field="dither")
    if dither > 0:
        samples = samples + dither * np.random.default_rng(DITHER_SEED).standard_normal(samples.shape)
    frame_len, hop = int(round(frame_s * rate_hz)), int(round(hop_s * rate_hz))
    emphasised = np.concatenate([samples[:1], samples[1:] - PREEMPHASIS * samples[:-1]])
    frames = frame_signal(emphasised, frame_len=frame_len, hop=hop)
    n_fft = 1 << int(np.ceil(np.log2(frame_len)))
    power = np.abs(np.fft.rfft(frames * scipy.signal.get_window("hamming", frame_len, fftbins=False),
                               n=n_fft, axis=1)) ** 2
    fbank = power @ mel_filterbank(n_mels=n_mels, n_fft=n_fft, rate_hz=rate_hz).T
    if floor_db is not None and fbank.shape[0]:
        peak = fbank.max(axis=0) if floor_per_band else fbank.max()
        fbank = np.maximum(fbank, peak * 10.0 ** (-floor_db / 10.0))
    ceps = scipy.fft.dct(np.log(np.maximum(fbank, LOG_FLOOR)), type=2, norm="ortho", axis=1)[:, :n_ceps]
    ceps = ceps * (1.0 + LIFTER / 2.0 * np.sin(np.pi * np.arange(n_ceps) / LIFTER))
    if energy:
        ceps[:, 0] = np.log(np.maximum(np.sum(frames ** 2, axis=1), LOG_FLOOR))
    values = ceps
    if deltas:
        d1 = delta_coefficients(ceps)
        values = np.hstack([ceps, d1, delta_coefficients(d1)])
    if cmn and values.shape[0]:
        values = values - values.mean(axis=0)
    if cvn and values.shape[0]:
        values = values / np.maximum(values.std(axis=0), 1e-8)
    times = (np.arange(values.shape[0]) * hop + frame_len / 2.0) / rate_hz
    return Features(times_s=times, values=values, kind="mfcc")
