"""Forced alignment (the paper's section 3.3): Viterbi through phone HMMs; corpus runs; evaluation.

Consumes audio (16 kHz, :mod:`pipeline.core.audio`) with its phone sequence (tr29 phones per word)
or its transcript (→ :mod:`pipeline.speech.g2p`), and an :class:`pipeline.speech.hmm.HMMSet`; produces an
:class:`~pipeline.formats.textgrid.Alignment`: a ``phones`` tier covering the whole audio
without gaps (``sil`` at the ends, ``sp`` where a pause was found between words) and a
``words`` tier. :func:`align_corpus` does that for every utterance of a corpus folder
(FORMATS.md §6), writing ``OUT/spkNN/uNNN.TextGrid``, training a model on the corpus first when
none is given. :func:`evaluate_alignments` compares two folders of TextGrids by their phone
boundaries (it and the other evaluation names live in :mod:`pipeline.speech.alignment_eval` and are
re-exported here).

Steps for one utterance: Viterbi through the utterance's network on 10 ms MFCC frames; a
boundary-refinement pass that moves each boundary (±20 ms) to where the static cepstra on 5 ms
frames change best from the left phone's last state to the right phone's first state
(:func:`refine_boundaries`); a vowel and the ğ that lengthens it share their span evenly
(:func:`split_lengthening`, FORMATS.md §7).

Time: frame k (centre ``times_s[k]``) owns the span between the midpoints to its neighbours;
a phone starts at the midpoint between its first frame and the frame before it.
"""
from __future__ import annotations

import time
import warnings
from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.audio import load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.formats.corpus import read_corpus
from pipeline.formats.phoneset import PAUSES, SHORT_PAUSE, VOWELS
from pipeline.formats.textgrid import Alignment, Interval, read_textgrid, write_textgrid
from pipeline.speech.alignment_eval import STOPS
from pipeline.speech.boundary_calibration import BoundaryCalibration, apply_calibration, learn_calibration
from pipeline.speech.g2p import transcribe
from pipeline.speech.hmm import (
    DEFAULT_SCHEDULE,
    N_STATES,
    HMMSet,
    Network,
    TrainingUtterance,
    build_network,
    load_hmm,
    network_matrix,
    save_hmm,
    state_log_likelihoods,
    train_hmm,
)
from pipeline.speech.mfcc import mfcc_features

RATE_HZ = 16000
#: The front vowels e i ö ü; ğ between two of them is the glide [j] (:func:`split_lengthening`).
FRONT_VOWELS = frozenset({"e", "i", "O1", "U1"})
#: Boundary refinement (:func:`refine_boundaries`): frame hop (s), how far a boundary may move
#: (s), and the shortest phone it leaves (s).
REFINE_HOP_S = 0.005
REFINE_RADIUS_S = 0.02
MIN_REFINED_PHONE_S = 0.01
#: A short pause (``sp``) the Viterbi path puts between words that is shorter than this (s) is
#: no pause: its neighbours share it (:func:`absorb_pauses`).
MIN_PAUSE_S = 0.04
#: The MFCC settings models are trained and used with (``mfcc_features`` keywords). They must be
#: computable on a stream (pipeline/live/features.py gives the same frames as offline), so the
#: optional floor relative to the utterance's loudest frame (``floor_db``), which needs the whole
#: utterance, is not among them: with it the live recogniser's features would differ from the
#: ones its models were trained on.
FEATURES: dict[str, Any] = {"kind": "mfcc", "rate_hz": RATE_HZ, "n_mels": 26, "n_ceps": 13,
                            "frame_s": 0.025, "hop_s": 0.010, "deltas": True, "cmn": True,
                            "dither": 1.0 / 32768}



# --- one utterance -------------------------------------------------------------------------

def viterbi(log_b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, float]:
    """Most likely position sequence through a network that starts in position 0.

    Parameters
    ----------
    log_b : (T, N) emission log-likelihoods.
    a : (N, N + 1) transition probabilities, the last column the exit.

    Returns
    -------
    path : (T,) position at each frame.
    log_likelihood : of the best path; ``-inf`` (and an empty path) when no path fits.
    """
    t_len, n = log_b.shape
    with np.errstate(divide="ignore"):
        log_a = np.log(a)
    pred = [np.flatnonzero(a[:n, j] > 0) for j in range(n)]
    width = max(1, max(p.size for p in pred))
    pred_idx = np.full((n, width), n)                       # n: a dummy at -inf
    for j, p in enumerate(pred):
        pred_idx[j, :p.size] = p
    log_a_pred = np.full((n, width), -np.inf)
    for j, p in enumerate(pred):
        log_a_pred[j, :p.size] = log_a[p, j]
    delta = np.full(n + 1, -np.inf)
    delta[0] = log_b[0, 0]
    back = np.zeros((t_len, n), dtype=np.int64)
    rows = np.arange(n)
    for t in range(1, t_len):
        cand = delta[pred_idx] + log_a_pred
        best = np.argmax(cand, axis=1)
        back[t] = pred_idx[rows, best]
        delta[:n] = cand[rows, best] + log_b[t]
    final = delta[:n] + log_a[:, n]
    end = int(np.argmax(final))
    if not np.isfinite(final[end]):
        return np.zeros(0, dtype=np.int64), -np.inf
    path = np.empty(t_len, dtype=np.int64)
    path[-1] = end
    for t in range(t_len - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, float(final[end])


def model_features(audio, hmm: HMMSet):
    settings = {k: v for k, v in (hmm.features or FEATURES).items() if k != "kind"}
    return mfcc_features(audio, **settings)


def align_features(times_s: np.ndarray, x: np.ndarray, hmm: HMMSet,
                   phones_per_word: Sequence[Sequence[str]], *, words: Sequence[str] | None = None,
                   duration_s: float, optional_sp: bool = True, fine=None,
                   refine_radius_s: float = REFINE_RADIUS_S, calibrate: bool = True,
                   min_pause_s: float | None = MIN_PAUSE_S) -> Alignment:
    """Viterbi-align feature frames ``x`` (T, D) at ``times_s`` (T,) to a phone sequence.

    Parameters
    ----------
    fine
        Optional ``Features`` of the same audio at a finer hop (:func:`fine_features`); when
        given, every boundary is then refined on them (:func:`refine_boundaries`).
    refine_radius_s
        How far (s) the refinement may move a boundary.
    min_pause_s
        Pauses between words are kept only from this length (s) and never before a stop
        (:func:`absorb_pauses`); None keeps every pause the Viterbi path has.
    calibrate
        Apply the model's boundary calibration (:mod:`pipeline.speech.boundary_calibration`), when it
        has one.

    Raises
    ------
    FacelabError
        The audio is too short for the phones (each needs at least 3 frames), or no path fits.
    """
    network = build_network(hmm, phones_per_word, optional_sp=optional_sp)
    if x.shape[0] < network.min_frames:
        raise FacelabError(f"lasts {duration_s:.2f} s ({x.shape[0]} frames), too short for its "
                           f"{sum(map(len, phones_per_word))} phones (at least {network.min_frames} "
                           f"frames needed)", field="audio")
    uniq, inverse = np.unique(network.states, return_inverse=True)
    log_b = state_log_likelihoods(hmm, x, uniq)[:, inverse]
    path, log_p = viterbi(log_b, network_matrix(network, hmm))
    if not np.isfinite(log_p):
        raise FacelabError("no alignment fits the audio", field="audio")
    phones, word_of = _path_to_phones(path, network, times_s, duration_s)
    if min_pause_s is not None:
        phones, word_of = absorb_pauses(phones, word_of, min_pause_s=min_pause_s)
    if fine is not None and refine_radius_s > 0:
        phones = refine_boundaries(phones, fine.times_s, fine.values, hmm, radius_s=refine_radius_s)
    phones = split_lengthening(phones)
    if calibrate and hmm.calibration:
        phones = apply_calibration(phones, BoundaryCalibration.from_json(hmm.calibration))
    names = words or [f"w{k + 1}" for k in range(len(phones_per_word))]
    spans: dict[int, list[float]] = {}
    for iv, w in zip(phones, word_of):
        if w >= 0:
            spans.setdefault(w, [iv.start_s, iv.end_s])[1] = iv.end_s
    word_tier = tuple(Interval(float(a), float(b), names[w]) for w, (a, b) in sorted(spans.items()))
    return Alignment(phones=tuple(phones), words=word_tier, duration_s=float(duration_s))


def _path_to_phones(path: np.ndarray, network: Network, times_s: np.ndarray,
                    duration_s: float) -> tuple[list[Interval], list[int]]:
    """The phone intervals of a Viterbi path, and the word index of each (-1: sil, sp)."""
    edges = np.concatenate([[0.0], (times_s[1:] + times_s[:-1]) / 2.0, [duration_s]])
    owner = np.empty(network.n_positions, dtype=np.int64)
    for k, (_, _, first, size) in enumerate(network.instances):
        owner[first:first + size] = k
    inst = owner[path]
    change = np.flatnonzero(np.diff(inst)) + 1
    starts, ends = np.concatenate([[0], change]), np.concatenate([change, [path.size]])
    phones, word_of = [], []
    for s, e in zip(starts, ends):
        label, w, _, _ = network.instances[inst[s]]
        phones.append(Interval(float(edges[s]), float(edges[e]), label))
        word_of.append(w)
    return phones, word_of


def absorb_pauses(phones: Sequence[Interval], word_of: Sequence[int], *,
                  min_pause_s: float = MIN_PAUSE_S) -> tuple[list[Interval], list[int]]:
    """Drop the short pauses (``sp``) that are no pauses: a stop's closure, a brief gap.

    The silence before a stop's (or affricate's) burst is its closure, whether or not a word
    boundary falls there, so an ``sp`` just before a stop becomes the start of the stop; an
    ``sp`` shorter than ``min_pause_s`` is shared evenly by the phones on either side. The
    other pauses, and the first and last intervals, stay.

    Parameters
    ----------
    phones
        A tier covering the utterance without gaps.
    word_of
        The word index of each phone (-1 for ``sil`` and ``sp``), as the tier.

    Returns
    -------
    (phones, word_of)
        The tier without those pauses, and the word indices of what is left.
    """
    out, words = list(phones), list(word_of)
    k = 1
    while k < len(out) - 1:
        pause, before, after = out[k], out[k - 1], out[k + 1]
        if pause.label != SHORT_PAUSE or before.label in PAUSES or after.label in PAUSES:
            k += 1
            continue
        if after.label in STOPS:
            split = pause.start_s
        elif pause.end_s - pause.start_s < min_pause_s:
            split = (pause.start_s + pause.end_s) / 2.0
        else:
            k += 1
            continue
        out[k - 1:k + 2] = [Interval(before.start_s, split, before.label),
                            Interval(split, after.end_s, after.label)]
        del words[k]
    return out, words


def fine_features(audio, settings: dict | None = None, *, hop_s: float = REFINE_HOP_S):
    """The static cepstra of a model's feature settings at a finer hop, for the refinement.

    Parameters
    ----------
    audio
        ``Audio`` at 16 kHz (or an (n,) array of 16 kHz samples).
    settings
        The model's feature settings (``hmm.features``); None: :data:`FEATURES`.
    hop_s
        Frame hop, seconds.

    Returns
    -------
    Features
        ``values`` (F, n_ceps): the static columns of the model's features (mean-normalised
        like them when the model's are).
    """
    settings = {k: v for k, v in (settings or FEATURES).items() if k != "kind"}
    settings.update(hop_s=hop_s, deltas=False)
    return mfcc_features(audio, **settings)


def refine_boundaries(phones: Sequence[Interval], times_s: np.ndarray, x: np.ndarray,
                      hmm: HMMSet, *, radius_s: float = REFINE_RADIUS_S,
                      min_phone_s: float = MIN_REFINED_PHONE_S) -> list[Interval]:
    """Move each boundary to where the static cepstra change best from one phone to the next.

    A boundary-refinement pass after Viterbi (whose frames are 10 ms apart and whose deltas
    look ±40 ms around each frame): on the finer frames ``x`` (F, d) at ``times_s`` (F,),
    holding the first d (static) feature columns, the boundary between phones L and R moves,
    within ±``radius_s`` of where Viterbi put it, to the frame edge that maximises
    Σ log p(x_f | last state of L) before it + Σ log p(x_f | first state of R) after it (the
    states' mixtures marginalised to the static columns). Boundaries are taken in time order;
    every phone keeps at least ``min_phone_s``. The first and last edges (0, duration) stay.
    """
    phones = list(phones)
    if len(phones) < 2 or x.shape[0] < 2:
        return phones
    bounds = np.array([iv.end_s for iv in phones[:-1]])
    hop = float(np.median(np.diff(times_s)))
    width = int(np.ceil(4 * radius_s / hop)) + 2
    first = np.searchsorted(times_s, bounds - 2 * radius_s)
    frames = np.minimum(first[:, None] + np.arange(width)[None], x.shape[0] - 1)   # (K, W)
    left = np.array([hmm.state(iv.label, N_STATES - 1) for iv in phones[:-1]])
    right = np.array([hmm.state(iv.label, 0) for iv in phones[1:]])
    ll_left, ll_right = (_static_log_likelihoods(hmm, x[frames], rows) for rows in (left, right))
    # candidate j of boundary k: frames[k, :j] to the left phone, frames[k, j:] to the right one
    zero = np.zeros((len(bounds), 1))
    score = np.hstack([zero, np.cumsum(ll_left, 1)]) + \
        (ll_right.sum(1, keepdims=True) - np.hstack([zero, np.cumsum(ll_right, 1)]))
    mids = np.concatenate([[-np.inf], (times_s[1:] + times_s[:-1]) / 2.0, [np.inf]])
    at = mids[np.hstack([frames, frames[:, -1:] + 1])]
    at[:, 1:-1][np.diff(frames, axis=1) == 0] = np.nan          # clipped at the last frame
    for k in range(len(bounds)):
        lo = max(bounds[k] - radius_s, phones[k].start_s + min_phone_s) - 1e-9
        hi = min(bounds[k] + radius_s, phones[k + 1].end_s - min_phone_s) + 1e-9
        ok = np.flatnonzero((at[k] >= lo) & (at[k] <= hi))
        if ok.size:
            best = float(at[k, ok[np.argmax(score[k, ok])]])
            phones[k] = Interval(phones[k].start_s, best, phones[k].label)
            phones[k + 1] = Interval(best, phones[k + 1].end_s, phones[k + 1].label)
    return phones


def _static_log_likelihoods(hmm: HMMSet, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(K, W) log p(x[k, w] | state rows[k]) of frames x (K, W, d), mixtures on the first d dims."""
    d = x.shape[2]
    mu, var, w = hmm.means[rows, :, :d], hmm.variances[rows, :, :d], hmm.weights[rows]
    with np.errstate(divide="ignore"):
        const = np.log(w) - 0.5 * (d * np.log(2 * np.pi) + np.log(var).sum(2))     # (K, M)
    quad = (((x[:, :, None, :] - mu[:, None]) ** 2) / var[:, None]).sum(3)         # (K, W, M)
    comp = const[:, None] - 0.5 * quad
    peak = comp.max(2, keepdims=True)
    return (peak + np.log(np.exp(comp - peak).sum(2, keepdims=True)))[..., 0]


def split_lengthening(phones: Sequence[Interval]) -> list[Interval]:
    """Share a lengthened vowel evenly between the vowel and its ğ (FORMATS.md §7).

    After a vowel, ``G1`` (ğ) is no sound of its own but the vowel's lengthening ("dağ",
    "soğuk"), except between two front vowels (e i ö ü: "değil", "eğer"), where it is the
    glide [j]. A lengthened vowel has no acoustic boundary inside it, so the vowel and its
    ``G1`` — with the next phone too when that is the same vowel ("ağabey") — get equal parts
    of the span the aligner found for them together. Other phones are returned as they are.
    """
    out = list(phones)
    k = 1
    while k < len(out):
        prev, this = out[k - 1], out[k]
        after = out[k + 1].label if k + 1 < len(out) else ""
        if this.label != "G1" or prev.label not in VOWELS or \
                (prev.label in FRONT_VOWELS and after in FRONT_VOWELS):
            k += 1
            continue
        last = k + 1 if after == prev.label else k
        edges = np.linspace(prev.start_s, out[last].end_s, last - k + 3)
        for j, (a, b) in enumerate(zip(edges, edges[1:])):
            out[k - 1 + j] = Interval(float(a), float(b), out[k - 1 + j].label)
        k = last + 1
    return out


def transcript_phones(text: str, *, path: str | PathLike | None = None):
    """(words, phones_per_word) of a transcript by :func:`pipeline.speech.g2p.transcribe`."""
    tr = transcribe(text, path=path)
    return tuple(tr.words), tuple(tuple(p) for p in tr.phones_per_word)


def words_of_alignment(alignment: Alignment):
    """(words, phones_per_word) of an alignment: the non-pause phones inside each word interval.

    Without a ``words`` tier the phones between pauses make the words.
    """
    phones = [iv for iv in alignment.phones if iv.label not in PAUSES]
    if alignment.words:
        mids = np.array([(iv.start_s + iv.end_s) / 2 for iv in phones])
        groups = [tuple(p.label for p, m in zip(phones, mids) if w.start_s <= m < w.end_s)
                  for w in alignment.words]
        names = [w.label for w, g in zip(alignment.words, groups) if g]
        return tuple(names), tuple(g for g in groups if g)
    groups = []
    current: list[str] = []
    for iv in alignment.phones:
        if iv.label in PAUSES:
            if current:
                groups.append(tuple(current))
            current = []
        else:
            current.append(iv.label)
    if current:
        groups.append(tuple(current))
    return tuple(f"w{k + 1}" for k in range(len(groups))), tuple(groups)


def align_utterance(audio, hmm: HMMSet, *, transcript: str | None = None,
                    phones_per_word: Sequence[Sequence[str]] | None = None,
                    words: Sequence[str] | None = None, optional_sp: bool = True,
                    refine: bool = True, calibrate: bool = True,
                    min_pause_s: float | None = MIN_PAUSE_S) -> Alignment:
    """Force-align one utterance.

    Parameters
    ----------
    audio
        ``Audio`` at 16 kHz (or an (n,) array of 16 kHz samples).
    hmm
        Trained phone models.
    transcript
        Turkish text, turned into phones by :func:`pipeline.speech.g2p.transcribe`; or give
        ``phones_per_word`` (and the ``words`` they spell) instead.
    optional_sp
        Allow a short pause (``sp``, possibly of zero length) between words.
    refine
        Refine the Viterbi boundaries on finer frames (:func:`refine_boundaries`).
    calibrate
        Apply the model's boundary calibration when it has one.
    min_pause_s
        The shortest pause between words kept (:func:`absorb_pauses`); None keeps them all.

    Returns
    -------
    Alignment
        ``phones`` covering [0, duration] without gaps, ``words`` with the words' spans.
    """
    if transcript is not None and phones_per_word is None:
        words, phones_per_word = transcript_phones(transcript)
    elif transcript is not None or phones_per_word is None:
        raise FacelabError("give either a transcript or phones_per_word", field="phones")
    feats = model_features(audio, hmm)
    samples = getattr(audio, "samples", audio)
    return align_features(feats.times_s, feats.values, hmm, phones_per_word, words=words,
                          duration_s=len(samples) / getattr(audio, "rate_hz", RATE_HZ),
                          optional_sp=optional_sp, calibrate=calibrate, min_pause_s=min_pause_s,
                          fine=fine_features(audio, hmm.features) if refine else None)


# --- a corpus ------------------------------------------------------------------------------

@dataclass(frozen=True)
class SkippedUtterance:
    """An utterance that could not be aligned, and why."""
    speaker: str
    uid: str
    message: str


@dataclass(frozen=True)
class AlignSummary:
    """What :func:`align_corpus` did.

    Attributes
    ----------
    out_dir : where the TextGrids are (``OUT/spkNN/uNNN.TextGrid``).
    n_utterances, n_aligned : utterances in the corpus and TextGrids written.
    skipped : the utterances left out, with the reason.
    audio_s : seconds of audio aligned; train_s, align_s : wall-clock seconds spent.
    trained : whether a model was trained on the corpus; model_path : where it was saved.
    notes : warnings met on the way (clipped audio).
    calibration : the boundary calibration learned from labelled utterances (``calibrate_from``),
        or None; its ``utterances`` are the ones it was learned from.
    """
    out_dir: Path
    n_utterances: int
    n_aligned: int
    skipped: tuple[SkippedUtterance, ...]
    audio_s: float
    train_s: float
    align_s: float
    trained: bool
    model_path: Path | None
    notes: tuple[str, ...]
    calibration: object = None


@dataclass(frozen=True)
class _Prepared:
    speaker: str
    uid: str
    times_s: np.ndarray
    values: np.ndarray
    words: tuple[str, ...]
    phones_per_word: tuple[tuple[str, ...], ...]
    duration_s: float
    fine: object = None


def _prepare(corpus, speaker: str, uid: str, phones_dir: Path | None, notes: list,
             hmm: HMMSet | None, refine: bool) -> _Prepared:

    paths = corpus.utterance_paths(speaker, uid)
    if phones_dir is not None:
        words, phones = words_of_alignment(read_textgrid(phones_dir / speaker / f"{uid}.TextGrid"))
    else:
        words, phones = transcript_phones(paths.txt.read_text(encoding="utf-8"), path=paths.txt)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        audio = load_audio(paths.wav, rate_hz=RATE_HZ)
    notes.extend(f"{paths.wav}: {w.message}" for w in caught)
    model_features = hmm.features if hmm is not None and hmm.features else FEATURES
    feats = mfcc_features(audio, **{k: v for k, v in model_features.items() if k != "kind"})
    fine = fine_features(audio, model_features) if refine else None
    return _Prepared(speaker, uid, feats.times_s, feats.values, words, phones, audio.duration_s, fine)


def _resolve_model(model, train: bool) -> HMMSet | None:
    if model is not None and train:
        raise FacelabError("give either a model or train=True (training starts from scratch), "
                           "not both", field="model")
    if model is None or isinstance(model, HMMSet):
        return model
    return load_hmm(model)


def align_corpus(corpus_dir: str | PathLike, out_dir: str | PathLike, *,
                 model: HMMSet | str | PathLike | None = None, train: bool = False,
                 save_model: str | PathLike | None = None, phones_dir: str | PathLike | None = None,
                 optional_sp: bool = True, schedule=None, refine: bool = True,
                 calibrate_from: str | PathLike | None = None,
                 calibrate_utterances: Collection[str] | None = None, progress: ProgressFn | None = None,
                 cancel: CancelFn | None = None) -> AlignSummary:
    """Align every utterance of every speaker of a corpus and write its TextGrid.

    Parameters
    ----------
    corpus_dir
        A corpus folder (FORMATS.md §6).
    out_dir
        Receives ``SPEAKER/UID.TextGrid`` for every utterance aligned.
    model
        Trained models (an :class:`HMMSet` or a model file). None: train on the corpus itself
        (all speakers, all utterances), as does ``train=True``.
    save_model
        Write the trained models there (``NAME.json`` + ``NAME.npz``).
    phones_dir
        Take each utterance's phone sequence from ``phones_dir/SPEAKER/UID.TextGrid`` (e.g. known
        phones) instead of its transcript through grapheme-to-phoneme conversion.
    optional_sp
        Allow a short pause between words.
    schedule
        Training schedule (see :func:`pipeline.speech.hmm.train_hmm`).
    refine
        Refine the Viterbi boundaries on finer frames (:func:`refine_boundaries`).
    calibrate_from
        A folder of labelled TextGrids (``SPEAKER/UID.TextGrid``, e.g. hand-corrected in Praat)
        for some utterances of the corpus: the models align those utterances, the boundary
        offsets to their labels are learned (:func:`pipeline.speech.boundary_calibration.learn_calibration`)
        and stored in the models (and in ``save_model``), and every utterance is then aligned with
        them. A model that already has a calibration keeps it when this is None.
    calibrate_utterances
        Learn only from these labelled utterances (``SPEAKER/UID``); None: every one that has a
        TextGrid in ``calibrate_from``.

    Returns
    -------
    AlignSummary
        A bad utterance (letters outside Turkish, unreadable audio, audio too short for its
        phones) is listed in ``skipped`` and never stops the run.
    """

    report = progress or no_progress
    hmm = _resolve_model(model, train)
    corpus = read_corpus(corpus_dir)
    out_dir = Path(out_dir)
    phones_dir = None if phones_dir is None else Path(phones_dir)
    items = [(s, u) for s, ids in corpus.speakers.items() for u in ids]
    prep_end, train_end = (0.1, 0.8) if hmm is None else (0.3, 0.3)
    skipped: list[SkippedUtterance] = []
    notes: list[str] = []
    prepared: list[_Prepared] = []
    for k, (speaker, uid) in enumerate(items):
        check_cancel(cancel)
        try:
            prepared.append(_prepare(corpus, speaker, uid, phones_dir, notes, hmm, refine))
        except FacelabError as exc:
            skipped.append(SkippedUtterance(speaker, uid, str(exc)))
        report(prep_end * (k + 1) / max(len(items), 1), f"features {speaker}/{uid}")
    started = time.perf_counter()
    trained = hmm is None
    if hmm is None:
        if not prepared:
            raise FacelabError("has no utterance that can be used for training", path=corpus_dir)
        utts = [TrainingUtterance(p.values, p.phones_per_word, p.times_s, name=f"{p.speaker}/{p.uid}")
                for p in prepared]
        hmm = train_hmm(utts, schedule=schedule or DEFAULT_SCHEDULE, optional_sp=optional_sp,
                        features=FEATURES, cancel=cancel,
                        progress=lambda f, m: report(prep_end + (train_end - prep_end) * f, m))
    calibration = None
    if calibrate_from is not None:
        hmm, calibration = _calibrate(hmm, prepared, Path(calibrate_from), calibrate_utterances,
                                      optional_sp, notes, cancel)
    train_s = time.perf_counter() - started
    model_path = save_hmm(hmm, save_model) if save_model is not None else None
    started, audio_s, n_aligned = time.perf_counter(), 0.0, 0
    for k, p in enumerate(prepared):
        check_cancel(cancel)
        try:
            alignment = align_features(p.times_s, p.values, hmm, p.phones_per_word, words=p.words,
                                       duration_s=p.duration_s, optional_sp=optional_sp,
                                       fine=p.fine)
        except FacelabError as exc:
            skipped.append(SkippedUtterance(p.speaker, p.uid, str(exc)))
        else:
            write_textgrid(alignment, out_dir / p.speaker / f"{p.uid}.TextGrid")
            n_aligned += 1
            audio_s += p.duration_s
        report(train_end + (1 - train_end) * (k + 1) / len(prepared), f"aligning {p.speaker}/{p.uid}")
    report(1.0, "done")
    order = {item: i for i, item in enumerate(items)}
    skipped.sort(key=lambda s: order[(s.speaker, s.uid)])
    return AlignSummary(out_dir=out_dir, n_utterances=len(items), n_aligned=n_aligned,
                        skipped=tuple(skipped), audio_s=audio_s, train_s=train_s,
                        align_s=time.perf_counter() - started, trained=trained,
                        model_path=model_path, notes=tuple(notes), calibration=calibration)


def _calibrate(hmm: HMMSet, prepared: Sequence[_Prepared], folder: Path,
               only: Collection[str] | None, optional_sp: bool, notes: list, cancel):
    """(models with the calibration learned from the labelled utterances, the calibration)."""


    if not folder.is_dir():
        raise FacelabError("is not a folder (expected labelled SPEAKER/UID.TextGrid files)",
                           path=folder)
    wanted = None if only is None else set(only)
    pairs = []
    for p in prepared:
        name = f"{p.speaker}/{p.uid}"
        path = folder / p.speaker / f"{p.uid}.TextGrid"
        if (wanted is not None and name not in wanted) or not path.is_file():
            continue
        check_cancel(cancel)
        try:
            labelled = read_textgrid(path)
            automatic = align_features(p.times_s, p.values, hmm, p.phones_per_word, words=p.words,
                                       duration_s=p.duration_s, optional_sp=optional_sp,
                                       fine=p.fine, calibrate=False)
        except FacelabError as exc:
            notes.append(f"{path}: not used for the calibration: {exc}")
            continue
        pairs.append((name, labelled, automatic))
    if not pairs:
        raise FacelabError("holds no labelled TextGrid of an utterance of the corpus "
                           "(expected SPEAKER/UID.TextGrid)", path=folder)
    calibration = learn_calibration(pairs)
    return replace(hmm, calibration=calibration.to_json()), calibration
