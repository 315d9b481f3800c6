"""Streaming speech-to-face synthesis (the paper's sections 3.2–3.6 made causal), and the same
transcript-free path offline.

Consumes mono 16 kHz audio in blocks of any size (a microphone, :mod:`pipeline.live.session`, or a
file), a trained model (:class:`pipeline.codebook.model.TrainedModel`) and the aligner's phone HMMs
(:class:`pipeline.speech.hmm.HMMSet`); produces one :class:`LiveFrame` per video frame ``k / fps`` as
soon as everything it needs has arrived.

The chain, per pushed block:

1. pre-emphasis ``1 − 0.97 z⁻¹`` carried across blocks (the first sample of the stream is kept,
   as in :func:`pipeline.speech.lsf.preemphasize`);
2. MFCCs every 10 ms (:class:`pipeline.live.features.StreamingMfcc`: :mod:`pipeline.speech.mfcc`'s
   chain, frame for frame); deltas and delta-deltas by
   the ±2-frame regression, so a frame is complete 4 frames (40 ms) after its own window;
   cepstral mean normalisation by the *running* mean of the frames so far, since the utterance
   mean of the offline features is not known yet, with a prior (the bigram's ``feature_mean``,
   the training corpus's mean, counted as :data:`CMN_PRIOR_FRAMES` frames) so that the first
   frames of a stream are not normalised by themselves alone;
3. phone recognition (:class:`pipeline.speech.phone_recognition.StreamingRecogniser`) deciding each
   10 ms frame ``lookahead_s`` later;
4. per video frame, the 18 LSFs of the 25 ms Hamming window centred on it
   (:func:`pipeline.speech.lsf.lpc` → :func:`pipeline.speech.lsf.lpc_to_lsf`, the same numbers as
   :func:`pipeline.speech.lsf.lsf_features` at those frame times);
5. the codebook weighting of eq. 3–8. The recognised phones form segments (a run of one label).
   The eq. 3 scores of a segment are computed once, when its first frame is synthesized, with
   the centre phone and the left context of the previous segments (``sil`` before the start).
   The right context is not known then: its terms ``w⁻ⁱ S(r_i, r_ij)`` are left out of the sum
   for every entry alike, so the ranking uses the centre and left context only (the offline
   path, :func:`synthesize_transcript_free`, has the whole recognised sequence and uses both).
   The N best entries' acoustic vectors are weighted per frame by the γ search (eq. 4–7) and
   their visual vectors give the raw PCs (eq. 8); ``sil`` frames give zero PCs;
6. causal smoothing in place of the B-spline: a one-pole low-pass
   ``y_k = y_{k−1} + α (x_k − y_{k−1})`` with ``α = 1 − exp(−1 / (fps · τ))``, τ =
   ``smoothing_s`` on speech and ``release_s`` towards zero on silence (the release);
7. PCs → head-frame marker positions (:func:`pipeline.codebook.synthesis.positions_from_pcs`) → the 20
   FAPs (:func:`pipeline.mpeg4.fap_encoder.encode_positions`, FAPU of the model's neutral face).

Algorithmic latency of a frame at time t: its phone decision needs the MFCC frame nearest t
plus 4 frames for the deltas plus the look-ahead, i.e. audio up to about
``t + 0.0125 + 0.04 + lookahead_s`` s (± 5 ms, plus the block); ``LiveFrame.latency_s``
reports the exact figure. The live default look-ahead is :data:`LIVE_LOOKAHEAD_S` (10 ms),
shorter than the offline recogniser's 50 ms: it keeps the loopback latency under 100 ms.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.codebook.context_codebook import MAX_CONTEXT, SILENCE_INDEX, phone_indices
from pipeline.codebook.params import W_DEFAULT
from pipeline.codebook.synthesis import (
    SynthesisResult,
    gamma_search,
    positions_from_pcs,
    synthesize_utterance,
    top_entries,
)
from pipeline.core.audio import Audio, load_audio, resample
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.formats.faps import FAP_MAX, FAP_MIN
from pipeline.formats.markers import read_markers
from pipeline.formats.phoneset import SILENCE
from pipeline.live.features import RATE_HZ, StreamingMfcc, level_db
from pipeline.mpeg4.fap_encoder import encode_positions
from pipeline.mpeg4.fapu import compute_fapu
from pipeline.speech.lsf import lpc, lpc_to_lsf
from pipeline.speech.mfcc import PREEMPHASIS
from pipeline.speech.phone_recognition import (
    INSERTION_PENALTY,
    LM_WEIGHT,
    LOOKAHEAD_S,
    PhoneBigram,
    StreamingRecogniser,
    recognise_phones,
)
from resources import resource_path

#: Default look-ahead of the live path, s. Measured on the 60-sentence demo's test split
#: (benchmarks/bench_live.py): 10 ms gives a loopback latency (bilabial release → lip opening)
#: of 93 ms median and a streaming PM of 0.756 (smoothed); the recogniser's 50 ms gives 133 ms
#: and 0.768.
LIVE_LOOKAHEAD_S = 0.01
#: Time constant of the causal smoothing on speech, s.
SMOOTHING_S = 0.02
#: Time constant of the fall to the neutral face on silence, s.
RELEASE_S = 0.06
#: Weight, in frames, of the bigram's ``feature_mean`` as the running CMN's prior (3 s).
CMN_PRIOR_FRAMES = 300.0


@dataclass(frozen=True)
class LiveFrame:
    """One synthesized video frame.

    Attributes
    ----------
    time_s : time of the frame on the input clock (0 = first sample pushed), s.
    phone : the recognised phone at that time (tr29, ``sil``, ``sp``).
    pcs, pcs_smoothed : (K,) raw and causally smoothed PCs.
    positions_mm : (M, 3) head-frame positions of the model's layout markers, mm.
    faps : (68,) FAP values in FAP units (FAPU of the model's neutral face); 0 outside
        :attr:`LiveSynthesizer.fap_mask`.
    latency_s : input time of the newest sample consumed when the frame was emitted minus
        ``time_s``, s: the algorithmic latency (compute time not included).
    level_db : RMS level of the block whose push emitted the frame, dB full scale.
    """
    time_s: float
    phone: str
    pcs: np.ndarray
    pcs_smoothed: np.ndarray
    positions_mm: np.ndarray
    faps: np.ndarray
    latency_s: float
    level_db: float


@dataclass
class _Segment:
    label: str
    rows: np.ndarray | None = None
    visual: np.ndarray | None = None


class LiveSynthesizer:
    """Microphone audio in, animated face frames out (module docstring).

    Parameters
    ----------
    model : pipeline.codebook.model.TrainedModel
    hmm : pipeline.speech.hmm.HMMSet, the aligner (MFCC+deltas).
    rate_hz : input sample rate, Hz (16 kHz, the models' rate).
    lookahead_s : the recogniser's decision delay, s (:data:`LIVE_LOOKAHEAD_S`).
    fps : output frame rate, Hz (default the model's).
    bigram : optional :class:`~pipeline.speech.phone_recognition.PhoneBigram`.
    layout : marker layout with the FAP feature points (default: the shipped markers.toml).
    top_n, context : N and C (default the model's).
    smoothing_s, release_s : time constants of the causal smoothing on speech / silence, s.
    cmn_prior, cmn_prior_frames : prior of the running cepstral mean and its weight in frames
        (see :class:`StreamingMfcc`); default the bigram's ``feature_mean`` when it was computed
        with the HMMs' feature settings (none otherwise).
    recogniser : replaces the phone recogniser: any object with ``push(features) -> [(frame,
        phone), …]``, ``flush()`` and ``lag`` (frames) like
        :class:`~pipeline.speech.phone_recognition.StreamingRecogniser` (tests use known phones).

    Attributes
    ----------
    fap_mask : (68,) bool, the FAPs the frames carry.
    lookahead_s : the recogniser's look-ahead, s.
    samples_pushed : input samples so far.
    """

    def __init__(self, model, hmm, *, rate_hz: int = RATE_HZ,
                 lookahead_s: float = LIVE_LOOKAHEAD_S, fps: float | None = None,
                 bigram: PhoneBigram | None = None, layout=None,
                 top_n: int | None = None, context: int | None = None,
                 smoothing_s: float = SMOOTHING_S, release_s: float = RELEASE_S,
                 insertion_penalty: float = INSERTION_PENALTY, lm_weight: float = LM_WEIGHT,
                 cmn_prior: np.ndarray | None = None, cmn_prior_frames: float = CMN_PRIOR_FRAMES,
                 recogniser=None) -> None:

        if int(rate_hz) != RATE_HZ:
            raise FacelabError(f"input rate is {rate_hz!r} Hz; the live synthesizer takes "
                               f"{RATE_HZ} Hz (open the input at {RATE_HZ} Hz)", field="rate_hz")
        self.fps = float(model.fps if fps is None else fps)
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise FacelabError(f"fps is {fps!r}; expected a positive frame rate", field="fps")
        for name, value in (("smoothing_s", smoothing_s), ("release_s", release_s)):
            if not (np.isfinite(value) and value >= 0):
                raise FacelabError(f"{name} is {value!r}; expected ≥ 0 s", field=name)
        self.model, self.hmm, self.rate_hz = model, hmm, RATE_HZ
        settings = model.settings.override(top_n=top_n, context=context)
        self.top_n, self.context, self.w = settings.top_n, settings.context, settings.w
        self.layout = layout if layout is not None else _default_layout()
        self.labels = tuple(model.layout_names)
        self.fapu = compute_fapu(model.neutral_mm, self.layout, labels=self.labels)
        self._fap_matrix, self.fap_mask = self._fap_map()
        if cmn_prior is None and bigram is not None:
            cmn_prior = bigram.cmn_prior(hmm.features)
        self._mfcc = StreamingMfcc(hmm.features, cmn_prior=cmn_prior,
                                   cmn_prior_frames=cmn_prior_frames)
        self._rec = recogniser if recogniser is not None else StreamingRecogniser(
            hmm, bigram=bigram, lookahead_s=lookahead_s, insertion_penalty=insertion_penalty,
            lm_weight=lm_weight)
        self.lookahead_s = self._rec.lag * 0.010
        self._frame_len = int(round(0.025 * RATE_HZ))
        self._hamming = np.hamming(self._frame_len)
        self._alpha = [1.0 - np.exp(-1.0 / (self.fps * t)) if t > 0 else 1.0
                       for t in (smoothing_s, release_s)]
        n_pcs = model.codebook.visual_pcs.shape[2]
        self._y = np.zeros(n_pcs)
        self._last_x = 0.0
        self._emph = np.zeros(0)        # pre-emphasised samples from absolute index _emph0
        self._emph0 = 0
        self.samples_pushed = 0
        self._decided: list[tuple[str, int]] = []   # (label, segment) per MFCC frame from _dec0
        self._dec0 = 0
        self._segments: dict[int, _Segment] = {}
        self._next_frame = 0
        self._lsf: dict[int, np.ndarray] = {}
        self._flushed = False
        self._level = -200.0

    # --- input --------------------------------------------------------------------------
    def push(self, samples: np.ndarray) -> list[LiveFrame]:
        """Add mono float samples (n,) at 16 kHz; return the frames now complete, in order."""
        if self._flushed:
            raise FacelabError("the live synthesizer was flushed; start a new one", field="push")
        x = np.asarray(samples, dtype=float).reshape(-1)
        if not np.all(np.isfinite(x)):
            raise FacelabError("holds NaN or infinite samples", field="samples")
        level = self._level = level_db(x)
        if x.size == 0:
            return []
        emph = x.copy()
        emph[1:] -= PREEMPHASIS * x[:-1]
        if self.samples_pushed:
            emph[0] -= PREEMPHASIS * self._last_x
        self._last_x = float(x[-1])
        self.samples_pushed += x.size
        self._emph = np.concatenate([self._emph, emph])
        self._decide(self._rec.push(self._mfcc.push(emph)))
        self._analyse(final=False)
        return self._emit(level, final=False)

    def flush(self) -> list[LiveFrame]:
        """End of input: the remaining frames up to ``⌊duration · fps⌋``."""
        if self._flushed:
            return []
        frames = self._mfcc.flush()
        self._decide(self._rec.push(frames) if frames.shape[0] else [])
        self._decide(self._rec.flush())
        self._flushed = True
        self._analyse(final=True)
        return self._emit(self._level, final=True)

    # --- steps --------------------------------------------------------------------------
    def _decide(self, decisions) -> None:
        """Record each MFCC frame's phone and its segment (a new one at every label change)."""
        for _, label in decisions:
            prev = self._decided[-1] if self._decided else None
            if prev is not None and prev[0] == label:
                self._decided.append(prev)
                continue
            seg = prev[1] + 1 if prev is not None else 0
            self._segments[seg] = _Segment(label)
            self._decided.append((label, seg))

    def _frame_time(self, k: int) -> float:
        return k / self.fps

    def _n_frames_total(self) -> int:
        return int(np.floor(self.samples_pushed / RATE_HZ * self.fps + 1e-9)) + 1

    def _analyse(self, *, final: bool) -> None:
        """LSFs of every video frame whose window has arrived (zeros beyond the end when final)."""
        half = self._frame_len / 2
        end = self._emph0 + self._emph.shape[0]
        k = self._next_frame + len(self._lsf)
        limit = self._n_frames_total() if final else None
        starts = []
        while True:
            start = int(np.round(self._frame_time(k) * RATE_HZ - half))
            done = k >= limit if limit is not None else start + self._frame_len > end
            if done:
                break
            starts.append((k, start))
            k += 1
        if not starts:
            return
        pad = max(0, starts[-1][1] + self._frame_len - end)
        buf = np.concatenate([self._emph, np.zeros(pad)])
        idx = np.array([s for _, s in starts]) - self._emph0
        frames = np.zeros((len(starts), self._frame_len))
        for r, first in enumerate(idx):
            lo = max(first, 0)
            frames[r, lo - first:] = buf[lo:first + self._frame_len]
        a, _ = lpc(frames * self._hamming, 18, rate_hz=RATE_HZ)
        for (kk, _), row in zip(starts, lpc_to_lsf(a)):
            self._lsf[kk] = row
        # keep the samples the next windows need (and those before the stream's start: none)
        next_start = int(np.round(self._frame_time(k) * RATE_HZ - half))
        keep_from = max(min(next_start, end), self._emph0)
        self._emph, self._emph0 = self._emph[keep_from - self._emph0:], keep_from

    def _mfcc_index(self, t: float) -> int:
        centre0 = self._frame_len / 2 / RATE_HZ
        return max(int(np.floor((t - centre0) / 0.010 + 0.5)), 0)

    def _emit(self, level: float, *, final: bool) -> list[LiveFrame]:
        out = []
        n_decided = self._dec0 + len(self._decided)
        while self._next_frame in self._lsf:
            k = self._next_frame
            j = self._mfcc_index(self._frame_time(k))
            if j >= n_decided:
                if not final:
                    break
                j = n_decided - 1
            label, seg = self._decided[j - self._dec0] if j >= 0 and n_decided else (SILENCE, -1)
            out.append(self._frame(k, label, seg, self._lsf.pop(k), level))
            self._next_frame += 1
        keep = max(self._mfcc_index(self._frame_time(self._next_frame)) - 1, 0)
        if keep > self._dec0 and len(self._decided) > 1:
            drop = min(keep - self._dec0, len(self._decided) - 1)
            self._decided, self._dec0 = self._decided[drop:], self._dec0 + drop
        if self._decided:                  # segments no frame and no left context needs
            oldest = self._decided[0][1] - self.context
            for old in [seg for seg in self._segments if seg < oldest]:
                del self._segments[old]
        return out

    def _candidates(self, seg: int) -> _Segment:
        segment = self._segments[seg]
        if segment.rows is None and segment.label != SILENCE:
            centre = int(phone_indices([segment.label])[0])
            left = [int(phone_indices([self._segments[s].label])[0]) if s in self._segments
                    else SILENCE_INDEX for s in range(seg - 1, seg - 1 - self.context, -1)]
            cb = self.model.codebook
            scores = causal_context_scores(centre, left, cb.contexts, self.model.similarity,
                                           w=self.w)
            entries = top_entries(scores[None], self.top_n)[0]
            rows = np.concatenate([np.arange(cb.entry_start[e], cb.entry_start[e + 1])
                                   for e in entries])
            segment.rows = rows
            segment.visual = cb.visual_pcs[cb.audio_entry[rows], cb.audio_location[rows]]
        return segment

    def _fap_map(self) -> tuple[np.ndarray, np.ndarray]:
        """FAPs are linear in the displacement from neutral (before clipping): the (68, 3M)
        matrix of :func:`pipeline.mpeg4.fap_encoder.encode_positions` on unit displacements, and the mask."""
        neutral = np.asarray(self.model.neutral_mm, dtype=float)
        size = neutral.size
        basis = np.repeat(neutral[None], size, axis=0) + np.eye(size).reshape(size, *neutral.shape)
        values, mask = encode_positions(basis, neutral, self.labels, self.layout, self.fapu,
                                        clip=False)
        return np.nan_to_num(values).T, mask

    def _faps(self, positions: np.ndarray) -> np.ndarray:
        d = (positions - self.model.neutral_mm).reshape(-1)
        return np.where(self.fap_mask, np.clip(self._fap_matrix @ d, FAP_MIN, FAP_MAX), 0.0)

    def _frame(self, k: int, label: str, seg: int, lsf: np.ndarray, level: float) -> LiveFrame:
        n_pcs = self._y.shape[0]
        if label == SILENCE or seg < 0:
            raw, alpha = np.zeros(n_pcs), self._alpha[1]
        else:
            segment = self._candidates(seg)
            weights, _ = gamma_search(lsf[None], self.model.codebook.audio_lsf[segment.rows],
                                      gammas=self.model.settings.gammas)
            raw, alpha = weights[0] @ segment.visual, self._alpha[0]
        self._y = self._y + alpha * (raw - self._y)
        smoothed = self._y.copy()
        positions = positions_from_pcs(self.model, smoothed[None])[0]
        faps = self._faps(positions)
        t = self._frame_time(k)
        return LiveFrame(time_s=t, phone=label, pcs=raw, pcs_smoothed=smoothed,
                         positions_mm=positions, faps=faps,
                         latency_s=self.samples_pushed / RATE_HZ - t, level_db=level)


def causal_context_scores(centre: int, left, codebook_contexts: np.ndarray,
                          similarity: np.ndarray, *, w: float = W_DEFAULT) -> np.ndarray:
    """Eq. 3 without the right context: ``n_j = S(c, c_j) + Σ_i w⁻ⁱ S(l_i, l_ij)`` (L,).

    ``centre`` and ``left`` (nearest first, C of them) are phone indices; the unknown right
    positions contribute nothing, to every entry alike.
    """
    scores = similarity[centre, codebook_contexts[:, MAX_CONTEXT]].astype(float)
    for i, phone in enumerate(left, start=1):
        scores = scores + w ** -i * similarity[phone, codebook_contexts[:, MAX_CONTEXT - i]]
    return scores


def _default_layout():
    return read_markers(resource_path("markers.toml"))


def _samples_16k(audio) -> np.ndarray:
    if isinstance(audio, (str, PathLike)):
        audio = load_audio(Path(audio))
    if isinstance(audio, Audio):
        return resample(audio.samples, from_hz=audio.rate_hz, to_hz=RATE_HZ) \
            if audio.rate_hz != RATE_HZ else np.asarray(audio.samples, dtype=float)
    return np.asarray(audio, dtype=float)


def synthesize_streaming(model, hmm, audio, *, block_s: float = 0.01, progress: ProgressFn | None = None,
                         cancel: CancelFn | None = None, **options) -> list[LiveFrame]:
    """Run a :class:`LiveSynthesizer` over a whole recording in blocks of ``block_s`` seconds.

    ``audio``: an ``Audio``, a path, or (n,) samples at 16 kHz; ``options`` go to the
    synthesizer. Returns every frame, ``⌊duration · fps⌋ + 1`` of them.
    """
    samples = _samples_16k(audio)
    synth = LiveSynthesizer(model, hmm, **options)
    block = max(int(round(block_s * RATE_HZ)), 1)
    frames: list[LiveFrame] = []
    for first in range(0, samples.shape[0], block):
        if first % (100 * block) == 0:
            check_cancel(cancel)
            if progress is not None:
                progress(first / max(samples.shape[0], 1), "streaming synthesis")
        frames += synth.push(samples[first:first + block])
    frames += synth.flush()
    if progress is not None:
        progress(1.0, "streaming synthesis")
    return frames


@dataclass(frozen=True)
class TranscriptFreeResult(SynthesisResult):
    """A :class:`~pipeline.codebook.synthesis.SynthesisResult` plus the recognised ``alignment``."""
    alignment: object | None = None


def synthesize_transcript_free(model, hmm, audio, *, bigram: PhoneBigram | None = None,
                               lookahead_s: float = LOOKAHEAD_S, top_n: int | None = None,
                               context: int | None = None, knot_factor_m: int | None = None,
                               n_frames: int | None = None,
                               progress: ProgressFn | None = None, cancel: CancelFn | None = None
                               ) -> TranscriptFreeResult:
    """Offline synthesis without a transcript: recognised phones, then eq. 3–8 and the B-spline.

    Parameters
    ----------
    model, hmm
        The trained model and the aligner's phone HMMs.
    audio
        An ``Audio``, a path, or (n,) samples at 16 kHz.
    bigram, lookahead_s
        See :func:`pipeline.speech.phone_recognition.recognise_phones`.
    top_n, context, knot_factor_m, n_frames
        See :func:`pipeline.codebook.synthesis.synthesize_utterance`.

    Returns
    -------
    TranscriptFreeResult
        The synthesis (whole recognised context on both sides, non-causal smoothing) and the
        recognised ``alignment``.
    """

    report = progress or no_progress
    audio = Audio(_samples_16k(audio), RATE_HZ)
    alignment = recognise_phones(audio, hmm, bigram=bigram, lookahead_s=lookahead_s,
                                 progress=lambda f, m: report(0.8 * f, m), cancel=cancel)
    check_cancel(cancel)
    params = model.settings.override(top_n=top_n, context=context, knot_factor_m=knot_factor_m)
    result = synthesize_utterance(model, audio, alignment, params=params, n_frames=n_frames)
    report(1.0, "synthesized")
    return TranscriptFreeResult(**{f: getattr(result, f) for f in result.__dataclass_fields__},
                                alignment=alignment)


def frames_to_arrays(frames: list[LiveFrame]) -> dict[str, np.ndarray]:
    """Stack frames: ``times_s`` (T,), ``pcs`` / ``pcs_smoothed`` (T, K), ``positions_mm``
    (T, M, 3), ``faps`` (T, 68), ``latency_s`` (T,), ``level_db`` (T,), ``phones`` (T,) str."""
    if not frames:
        return {"times_s": np.zeros(0), "phones": np.zeros(0, dtype=str)}
    return {"times_s": np.array([f.time_s for f in frames]),
            "phones": np.array([f.phone for f in frames]),
            "pcs": np.stack([f.pcs for f in frames]),
            "pcs_smoothed": np.stack([f.pcs_smoothed for f in frames]),
            "positions_mm": np.stack([f.positions_mm for f in frames]),
            "faps": np.stack([f.faps for f in frames]),
            "latency_s": np.array([f.latency_s for f in frames]),
            "level_db": np.array([f.level_db for f in frames])}



