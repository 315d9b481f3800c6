"""Benchmark LSF extraction (pipeline/speech/lsf.py): speed against real time, and accuracy.

Synthesizes Turkish sentences with two demo voices (pipeline.speech.espeak), resamples them to
16 kHz and times ``lsf_features`` (pre-emphasis, 25 ms Hamming frames every 10 ms, LPC of
order 18, Chebyshev-domain LSF search) several times; the best and median speeds are
reported as multiples of real time (other work on the 2-core machine skews single runs),
by wall-clock and by this process's CPU time.
Accuracy: the largest LSF difference from numpy.roots of the sum and difference polynomials
over sampled frames, and the LSF → LPC → LSF round-trip error over all frames.
Target (issue 5): LSF extraction ≥ 500× real time.
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from benchmarks.common import Row

SEED = 5


def _speech(seconds: float) -> np.ndarray:
    from scipy.signal import resample_poly

    from pipeline.speech.espeak import VoiceSpec, synthesize
    from pipeline.speech.sentences import load_sentences, words_of

    voices = [VoiceSpec("m", variant="m3", pitch=35), VoiceSpec("f", variant="f2", pitch=70)]
    parts, total = [], 0.0
    for k, sentence in enumerate(load_sentences()):
        speech = synthesize(words_of(sentence), voices[k % 2])
        parts.append(resample_poly(speech.audio.astype(np.float64), 320, 441))
        total += speech.duration_s
        if total >= seconds:
            break
    x = np.concatenate(parts)
    repeats = int(np.ceil(seconds * 16000 / x.shape[0]))
    return np.tile(x, repeats)[:int(seconds * 16000)]


def _roots_lsf(a: np.ndarray) -> np.ndarray:
    ext = np.concatenate([a, [0.0]])
    angles = []
    for poly, trivial in ((ext + ext[::-1], -1.0), (ext - ext[::-1], 1.0)):
        roots = np.roots(poly)
        roots = np.delete(roots, np.argmin(np.abs(roots - trivial)))
        angles.extend(a for a in np.angle(roots) if a > 0)
    return np.sort(angles)


def run(quick: bool) -> list[Row]:
    from pipeline.speech.lsf import lpc_to_lsf, lsf_features, lsf_to_lpc

    seconds, repeats = (20.0, 5) if quick else (120.0, 7)
    x = _speech(seconds)
    lsf_features(x[:16000])                                   # warm up imports and caches
    speeds, cpu_speeds = [], []
    for _ in range(repeats):
        started, cpu_started = time.perf_counter(), time.process_time()
        features = lsf_features(x)
        speeds.append(seconds / (time.perf_counter() - started))
        cpu_speeds.append(seconds / (time.process_time() - cpu_started))
    rng = np.random.default_rng(SEED)
    lsf = features.values
    picks = rng.choice(lsf.shape[0], size=min(300, lsf.shape[0]), replace=False)
    a = lsf_to_lpc(lsf[picks])
    vs_roots = max(float(np.max(np.abs(lpc_to_lsf(a[k]) - _roots_lsf(a[k]))))
                   for k in range(len(picks)))
    round_trip = float(np.max(np.abs(lpc_to_lsf(lsf_to_lpc(lsf)) - lsf)))
    best = max(speeds)
    return [
        Row(f"LSF extraction (order 18, 10 ms hop), best of {repeats} on {seconds:.0f} s",
            best, "× real time", ">= 500", best >= 500),
        Row("LSF extraction, median", statistics.median(speeds), "× real time"),
        Row("LSF extraction, by CPU time (less skewed by other load), best", max(cpu_speeds),
            "× real time"),
        Row("LSF vs numpy.roots of P, Q: max error", vs_roots, "rad", "<= 1e-6", vs_roots <= 1e-6),
        Row("LSF → LPC → LSF round trip: max error", round_trip, "rad", "<= 1e-9",
            round_trip <= 1e-9),
    ]
