"""Streaming acoustic features for the live path: MFCCs with deltas and a running cepstral mean
normalisation, computed block by block, and the level of a block.

Consumes a pre-emphasised 16 kHz sample stream in blocks of any size (:class:`StreamingMfcc`
``push``; the pre-emphasis is carried across blocks by :class:`pipeline.live.streaming.LiveSynthesizer`)
and the aligner's feature settings (``hmm.features``, :data:`pipeline.speech.alignment.FEATURES`);
produces (F, 39) feature frames (13 cepstra, deltas, delta-deltas) as soon as each is complete:
a frame's deltas and delta-deltas (±2-frame regressions) need the 4 frames after it, i.e. a
frame is out 40 ms after its own 25 ms window has arrived. Without CMN the frames are those of
:func:`pipeline.speech.mfcc.mfcc_features` (``cmn=False``) frame for frame; with it, each frame is
normalised by the running mean of the frames so far, started from an optional prior mean
counted as a number of frames (:data:`pipeline.live.streaming.CMN_PRIOR_FRAMES` in the live path).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import scipy.fft
import scipy.signal

from pipeline.core.errors import FacelabError
from pipeline.speech.alignment import FEATURES
from pipeline.speech.mfcc import DITHER_SEED, LIFTER, LOG_FLOOR, PREEMPHASIS, mel_filterbank

RATE_HZ = 16000
_DELTA_NORM = 2.0 * (1 + 4)


def level_db(samples: np.ndarray) -> float:
    """RMS level of ``samples`` (n,), dB full scale (−200 for digital silence or no samples)."""
    x = np.asarray(samples, dtype=float)
    rms = float(np.sqrt(np.mean(x * x))) if x.size else 0.0
    return 20.0 * np.log10(max(rms, 1e-10))


class StreamingMfcc:
    """MFCC + deltas + running CMN of a pre-emphasised sample stream (:mod:`pipeline.live.streaming` docstring, step 2).

    Without CMN (``cmn=False``) the frames equal :func:`pipeline.speech.mfcc.mfcc_features` with
    ``cmn=False`` of the whole signal, frame for frame (edges repeated at both ends), the
    settings' seeded ``dither`` included (drawn in the same order as offline).

    Parameters
    ----------
    settings : the ``mfcc_features`` keywords of the HMMs (``hmm.features``).
    cmn : subtract the running mean of the frames so far (including the frame itself).
    cmn_prior : (D,) a prior mean counted as ``cmn_prior_frames`` frames, or None.
    """

    def __init__(self, settings: dict | None = None, *, cmn: bool = True,
                 cmn_prior: np.ndarray | None = None, cmn_prior_frames: float = 0.0) -> None:

        s: dict[str, Any] = dict(FEATURES if not settings else settings)
        if s.get("floor_db") is not None or s.get("cvn", False):
            raise FacelabError("streaming MFCCs cannot floor or scale by the whole utterance "
                               "(floor_db, cvn): these models' features need the utterance first",
                               field="features")
        if not s.get("deltas", True) or s.get("energy", False):
            raise FacelabError("streaming MFCCs support the aligner's settings (deltas, no energy)",
                               field="features")
        self.rate_hz = int(s.get("rate_hz", RATE_HZ))
        self.frame_len = int(round(s.get("frame_s", 0.025) * self.rate_hz))
        self.hop = int(round(s.get("hop_s", 0.010) * self.rate_hz))
        self.n_ceps = int(s.get("n_ceps", 13))
        self.n_fft = 1 << int(np.ceil(np.log2(self.frame_len)))
        self._fbank = mel_filterbank(n_mels=int(s.get("n_mels", 26)), n_fft=self.n_fft,
                                     rate_hz=self.rate_hz).T
        self._window = scipy.signal.get_window("hamming", self.frame_len, fftbins=False)
        self._lifter = 1.0 + LIFTER / 2.0 * np.sin(np.pi * np.arange(self.n_ceps) / LIFTER)
        self.cmn = cmn and s.get("cmn", True)
        self.dither = float(s.get("dither", 0.0))
        if self.dither > 0:                 # the offline features' seeded noise, in order
            self._noise = np.random.default_rng(DITHER_SEED)
        self._last_noise: float | None = None
        dim = 3 * self.n_ceps
        prior = np.zeros(dim) if cmn_prior is None else np.asarray(cmn_prior, dtype=float)
        if prior.shape != (dim,) or not np.all(np.isfinite(prior)):
            raise FacelabError(f"the CMN prior has shape {prior.shape}; expected ({dim},) finite "
                               "values (a bigram made for other features?)", field="cmn_prior")
        self._sum = prior * float(cmn_prior_frames)
        self._count = float(cmn_prior_frames) if cmn_prior is not None else 0.0
        self._buf = np.zeros(0)          # samples from absolute index self._buf0
        self._buf0 = 0
        self._c = np.zeros((0, self.n_ceps))     # statics, rows from absolute index self._c0
        self._c0 = 0
        self._d = np.zeros((0, self.n_ceps))     # first deltas, rows from self._d0
        self._d0 = 0
        self.n_static = self.n_delta = self.n_out = 0

    def _statics(self, frames: np.ndarray) -> np.ndarray:
        power = np.abs(np.fft.rfft(frames * self._window, n=self.n_fft, axis=1)) ** 2
        fb = power @ self._fbank
        ceps = scipy.fft.dct(np.log(np.maximum(fb, LOG_FLOOR)), type=2, norm="ortho", axis=1)
        return ceps[:, :self.n_ceps] * self._lifter

    @staticmethod
    def _regression(hist: np.ndarray, hist0: int, ts: np.ndarray, last: int) -> np.ndarray:
        out = np.zeros((ts.shape[0], hist.shape[1]))
        for k in (1, 2):
            ahead = np.minimum(ts + k, last) - hist0
            behind = np.maximum(ts - k, 0) - hist0
            out += k * (hist[ahead] - hist[behind])
        return out / _DELTA_NORM

    def push(self, emphasised: np.ndarray) -> np.ndarray:
        """Add pre-emphasised samples (n,); return the (F, 39) frames now complete."""
        emphasised = np.asarray(emphasised, dtype=float)
        if self.dither > 0 and emphasised.size:
            # dither is added before pre-emphasis offline; the filter is linear, so add the
            # pre-emphasised noise here
            noise = self._noise.standard_normal(len(emphasised))
            filtered = noise.copy()
            filtered[1:] -= PREEMPHASIS * noise[:-1]
            if self._last_noise is not None:
                filtered[0] -= PREEMPHASIS * self._last_noise
            self._last_noise = float(noise[-1])
            emphasised = emphasised + self.dither * filtered
        self._buf = np.concatenate([self._buf, emphasised])
        end = self._buf0 + self._buf.shape[0]
        count = 0 if end < self.frame_len else (end - self.frame_len) // self.hop + 1
        if count > self.n_static:
            starts = np.arange(self.n_static, count) * self.hop - self._buf0
            frames = self._buf[starts[:, None] + np.arange(self.frame_len)[None]]
            self._c = np.vstack([self._c, self._statics(frames)])
            self.n_static = count
            keep = count * self.hop - self._buf0
            self._buf, self._buf0 = self._buf[keep:], self._buf0 + keep
        return self._advance(final=False)

    def flush(self) -> np.ndarray:
        """The frames still waiting for their deltas' look-ahead (edges repeated at the end)."""
        return self._advance(final=True)

    def _advance(self, *, final: bool) -> np.ndarray:
        last_c = self.n_static - 1
        d_ready = self.n_static if final else self.n_static - 2
        if d_ready > self.n_delta and last_c >= 0:
            ts = np.arange(self.n_delta, d_ready)
            self._d = np.vstack([self._d, self._regression(self._c, self._c0, ts, last_c)])
            self.n_delta = d_ready
        out_ready = self.n_delta if final else self.n_delta - 2
        if out_ready <= self.n_out:
            return np.zeros((0, 3 * self.n_ceps))
        ts = np.arange(self.n_out, out_ready)
        dd = self._regression(self._d, self._d0, ts, self.n_delta - 1)
        values = np.hstack([self._c[ts - self._c0], self._d[ts - self._d0], dd])
        self.n_out = out_ready
        if self.cmn:
            cum = np.cumsum(values, axis=0) + self._sum
            counts = self._count + np.arange(1, values.shape[0] + 1)
            self._sum, self._count = cum[-1].copy(), counts[-1]
            values = values - cum / counts[:, None]
        keep = max(self.n_out - 3, 0)                     # rows the next regressions may touch
        self._c, self._c0 = self._c[keep - self._c0:], keep
        self._d, self._d0 = self._d[keep - self._d0:], keep
        return values


