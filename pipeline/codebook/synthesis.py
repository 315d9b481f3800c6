"""Trajectory synthesis from speech (the paper's section 3.5, eq. 3–8) and smoothing (3.6).

Consumes a trained model (:class:`pipeline.codebook.model.TrainedModel`), an utterance's audio
and its phone alignment, and the settings (:class:`pipeline.codebook.params.CodebookParams`, by
default the model's); produces a :class:`SynthesisResult`: raw and smoothed PCs at the video
frames ``k / fps`` and the head-frame marker positions they give.

Per phone of the input (not per frame) every codebook context-phone j gets the context score
of eq. 3, ``n_j = S(c, c_j) + Σ_{i=1..C} w⁻ⁱ (S(l_i, l_ij) + S(r_i, r_ij))`` with w = 10, from the
visual similarity matrix S; the N best entries (ties: the earlier entry) are that phone's
candidates. For every frame inside the phone (vectorised over its frames) the input LSF
vector ``w`` (25 ms Hamming frame centred on the video frame) is compared with all acoustic
vectors of the N entries — every location, every speaker — by the perceptually weighted
distance of eq. 4–5, ``d_i = Σ_k h_k |w_k − L_ik|``, ``h_k = 1 / min(w_k − w_{k−1},
w_{k+1} − w_k)`` with ``w_0 = 0`` and ``w_{P+1} = π``. The weights are eq. 6,
``v_i ∝ exp(−γ d_i)``, with γ chosen per frame from the settings' ``gamma_range`` in steps of
``gamma_step`` (the paper's 0.2 to 2 in steps of 0.1, the incremental search) as the one whose
LSF approximation ``ŵ = Σ v_i L_i`` (eq. 7) is closest to ``w`` in the same weighted distance;
the PCs are ``Σ v_i P_i`` (eq. 8), P_i the visual vector stored with acoustic vector i.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.codebook.context_codebook import (
    MAX_CONTEXT,
    SILENCE_INDEX,
    alignment_arrays,
    context_windows,
    phone_indices,
)
from pipeline.codebook.model import TrainedModel
from pipeline.codebook.params import GAMMAS, W_DEFAULT, CodebookParams
from pipeline.codebook.pca import from_pcs
from pipeline.codebook.smoothing import smooth_pcs
from pipeline.core.audio import Audio, load_audio
from pipeline.core.errors import FacelabError
from pipeline.formats.textgrid import Alignment
from pipeline.speech.lsf import lsf_features


@dataclass(frozen=True)
class WeightsDebug:
    """Per frame, what made its PCs (for the GUI's Figure-10 cursor).

    Attributes
    ----------
    entries : (T, N) codebook entries chosen for the frame's phone (by decreasing score).
    scores : (T, N) their context scores n_j (eq. 3).
    entry_weights : (T, N) the sum of the eq. 6 weights of each entry's acoustic vectors.
    gamma : (T,) the γ chosen.
    """
    entries: np.ndarray
    scores: np.ndarray
    entry_weights: np.ndarray
    gamma: np.ndarray


@dataclass(frozen=True)
class SynthesisResult:
    """A synthesized utterance.

    Attributes
    ----------
    times_s : (T,) frame times k / fps, s.
    pcs_raw, pcs_smoothed : (T, K) PCs before and after smoothing.
    speech : (T,) True on frames outside ``sil``.
    positions_mm : (T, M, 3) head-frame marker positions from the smoothed PCs, mm (rigid
        markers at neutral); ``positions_raw_mm`` the same from the raw PCs.
    weights_debug : see :class:`WeightsDebug`.
    """
    times_s: np.ndarray
    pcs_raw: np.ndarray
    pcs_smoothed: np.ndarray
    speech: np.ndarray
    positions_mm: np.ndarray
    positions_raw_mm: np.ndarray
    weights_debug: WeightsDebug | None = None


def perceptual_weights(lsf: np.ndarray) -> np.ndarray:
    """Eq. 5: ``h_k = 1 / min(w_k − w_{k−1}, w_{k+1} − w_k)``, w_0 = 0, w_{P+1} = π; (..., P)."""
    w = np.asarray(lsf, dtype=np.float64)
    pad = np.concatenate([np.zeros(w.shape[:-1] + (1,)), w, np.full(w.shape[:-1] + (1,), np.pi)],
                         axis=-1)
    gaps = np.abs(np.diff(pad, axis=-1))
    return 1.0 / np.maximum(np.minimum(gaps[..., :-1], gaps[..., 1:]), 1e-9)


def weighted_distances(lsf: np.ndarray, candidates: np.ndarray,
                       weights: np.ndarray | None = None) -> np.ndarray:
    """Eq. 4: distances (F, A) from input LSFs (F, P) to candidate LSFs (A, P)."""
    h = perceptual_weights(lsf) if weights is None else weights
    return np.einsum("fap,fp->fa", np.abs(lsf[:, None, :] - candidates[None]), h)


def gamma_search(lsf: np.ndarray, candidates: np.ndarray, *,
                 gammas: np.ndarray = GAMMAS) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6–7 with the incremental γ search.

    Parameters
    ----------
    lsf : (F, P) input LSF vectors; candidates : (A, P) codebook LSF vectors.

    Returns
    -------
    weights : (F, A) the eq. 6 weights (rows sum to 1) at each frame's best γ
    gamma : (F,) that γ, the one minimising Σ_k h_k |w_k − ŵ_k| over ``gammas``
    """
    h = perceptual_weights(lsf)
    d = weighted_distances(lsf, candidates, h)
    d = d - d.min(axis=1, keepdims=True)                      # exp never underflows to all-zero
    v = np.exp(-gammas[None, :, None] * d[:, None, :])        # (F, G, A)
    v /= v.sum(axis=2, keepdims=True)
    approx = v @ candidates                                   # (F, G, P)
    error = np.einsum("fgp,fp->fg", np.abs(approx - lsf[:, None, :]), h)
    best = np.argmin(error, axis=1)
    return v[np.arange(lsf.shape[0]), best], gammas[best]


def context_scores(input_contexts: np.ndarray, codebook_contexts: np.ndarray,
                   similarity: np.ndarray, *, context: int, w: float = W_DEFAULT) -> np.ndarray:
    """Eq. 3 scores (n, L) of every codebook entry for each input context-phone.

    Both context arrays are (·, 2·MAX_CONTEXT + 1) phone indices (centre in column MAX_CONTEXT).
    """
    scores = np.zeros((input_contexts.shape[0], codebook_contexts.shape[0]))
    for offset in range(-context, context + 1):
        col = MAX_CONTEXT + offset
        scores += w ** -abs(offset) * similarity[np.ix_(input_contexts[:, col], codebook_contexts[:, col])]
    return scores


def top_entries(scores: np.ndarray, n: int) -> np.ndarray:
    """(rows, n) indices of the n best scores per row, best first, ties to the lower index."""
    n = min(n, scores.shape[1])
    part = np.argpartition(-scores, n - 1, axis=1)[:, :n] if n < scores.shape[1] else \
        np.tile(np.arange(scores.shape[1]), (scores.shape[0], 1))
    # resolve ties at the cut deterministically: everything at least as good as the n-th score
    nth = np.take_along_axis(scores, part, axis=1).min(axis=1, keepdims=True)
    out = np.empty((scores.shape[0], n), dtype=np.int64)
    for r in range(scores.shape[0]):
        good = np.flatnonzero(scores[r] >= nth[r])
        out[r] = good[np.argsort(-scores[r, good], kind="stable")][:n]
    return out


def frame_phones(alignment: Alignment, times_s: np.ndarray) -> np.ndarray:
    """(T,) index of the phone interval each time falls in (clamped to the first / last)."""
    _, starts, _ = alignment_arrays(alignment)
    return np.clip(np.searchsorted(starts, times_s, side="right") - 1, 0, starts.shape[0] - 1)


def _check_positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise FacelabError(f"{name} is {value!r}; expected a whole number ≥ 1", field=name)
    return int(value)


def synthesize_utterance(model: TrainedModel, audio: Audio | str | PathLike, alignment: Alignment,
                         *, params: CodebookParams | None = None, n_frames: int | None = None
                         ) -> SynthesisResult:
    """Synthesize PC trajectories and marker positions for one utterance (eq. 3–8, section 3.6).

    Parameters
    ----------
    model
        The trained model.
    audio
        The utterance's audio (an :class:`Audio` or a file path).
    alignment
        Its phone alignment (tr29 ``phones`` tier).
    params
        The synthesis settings used: ``context`` (C), ``top_n`` (N), ``w``, ``gamma_range``,
        ``gamma_step``, ``knot_factor_m`` (m) and ``transition_s``; None: the model's own
        (``model.settings``; change some with ``model.settings.override(top_n=…)``).
    n_frames
        Output frames (e.g. those of a truth ``.c3d``); None: every frame k / fps that lies
        within the audio, ``floor(duration · fps) + 1`` of them.

    Returns
    -------
    SynthesisResult
    """
    settings = model.settings if params is None else params
    if not isinstance(audio, Audio):
        audio = load_audio(Path(audio))
    fps = float(model.fps)
    if n_frames is None:
        n_frames = int(np.floor(audio.duration_s * fps + 1e-9)) + 1
    n_frames = _check_positive_int(n_frames, "n_frames")
    times = np.arange(n_frames) / fps
    labels, _, _ = alignment_arrays(alignment)
    phones = phone_indices(labels, where="alignment")
    owner = frame_phones(alignment, times)
    lsf = lsf_features(audio, frame_times_s=times).values
    cb = model.codebook
    used = np.unique(owner)
    scores = context_scores(context_windows(phones)[used], cb.contexts, model.similarity,
                            context=settings.context, w=settings.w)
    best = top_entries(scores, settings.top_n)
    gammas = settings.gammas
    n_pcs = cb.visual_pcs.shape[2]
    pcs = np.zeros((n_frames, n_pcs))
    debug = WeightsDebug(entries=np.zeros((n_frames, best.shape[1]), dtype=np.int64),
                         scores=np.zeros((n_frames, best.shape[1])),
                         entry_weights=np.zeros((n_frames, best.shape[1])), gamma=np.zeros(n_frames))
    for row, phone in enumerate(used):
        frames = np.flatnonzero(owner == phone)
        entries = best[row]
        rows = np.concatenate([np.arange(cb.entry_start[e], cb.entry_start[e + 1]) for e in entries])
        weights, gamma = gamma_search(lsf[frames], cb.audio_lsf[rows], gammas=gammas)
        visual = cb.visual_pcs[cb.audio_entry[rows], cb.audio_location[rows]]      # (A, K)
        pcs[frames] = weights @ visual
        which = np.searchsorted(entries, cb.audio_entry[rows], sorter=np.argsort(entries))
        which = np.argsort(entries)[which]
        per_entry = np.zeros((frames.shape[0], entries.shape[0]))
        np.add.at(per_entry.T, which, weights.T)
        debug.entries[frames], debug.scores[frames] = entries, scores[row, entries]
        debug.entry_weights[frames], debug.gamma[frames] = per_entry, gamma
    speech = phones[owner] != SILENCE_INDEX
    smoothed = smooth_pcs(pcs, speech, fps=fps, knot_factor_m=settings.knot_factor_m,
                          transition_s=settings.transition_s)
    return SynthesisResult(times_s=times, pcs_raw=pcs, pcs_smoothed=smoothed, speech=speech,
                           positions_mm=positions_from_pcs(model, smoothed),
                           positions_raw_mm=positions_from_pcs(model, pcs), weights_debug=debug)


def positions_from_pcs(model: TrainedModel, pcs: np.ndarray) -> np.ndarray:
    """(T, M, 3) head-frame positions, mm, of every layout marker from PCs (T, K): speech
    markers at neutral + displacement, rigid markers at neutral."""
    disp = from_pcs(model.pca, pcs).reshape(pcs.shape[0], -1, 3)
    positions = np.repeat(model.neutral_mm[None], pcs.shape[0], axis=0)
    positions[:, model.speech_indices] += disp
    return positions
