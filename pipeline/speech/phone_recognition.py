"""Transcript-free phone recognition with the aligner's HMMs (phone loop, fixed-lag Viterbi).

Consumes MFCC+delta feature frames (the settings the :class:`~pipeline.speech.hmm.HMMSet` was trained
with, :data:`pipeline.speech.alignment.FEATURES`) or 16 kHz audio, the phone models, and optionally a
phone bigram (:class:`PhoneBigram`, from a corpus's TextGrids); produces a phone label per
10 ms frame and, offline, an :class:`~pipeline.formats.textgrid.Alignment` (``phones`` tier only).

The network is a *phone loop*: the 29 phone models, ``sil`` (3 states, skip and back
transitions as trained) and ``sp`` (its one state tied to sil's middle state) in parallel; the
exit of any unit leads to the entry of any unit with the log score
``exit + lm_weight · log P(next | previous) + insertion_penalty`` (P uniform without a bigram).
The first frame enters any unit as if preceded by ``sil``.

Decoding is token passing over the loop's 91 positions with back-pointers kept for the last
``lag + 1`` frames only (``lag = round(lookahead_s / hop)``). After frame t is pushed, the best
position at t is traced back ``lag`` frames and the phone of frame ``t − lag`` is emitted; it is
never revised. :meth:`StreamingRecogniser.flush` traces the last ``lag`` frames back from the
best final position. Offline recognition (:func:`recognise_phones`) *is* this decoder run to
the end, so the two agree frame by frame; with a look-ahead as long as the utterance it is the
exact Viterbi path of the loop.

Bigram file (:func:`save_bigram` / :func:`load_bigram`): JSON, ``format =
"facelab-phone-bigram/1"``, ``labels`` (the 31 tr29 labels incl. ``sil`` and ``sp``),
``counts`` (31 × 31, row = previous label, column = next), ``smoothing`` (additive constant α:
``P(n | p) = (c_pn + α) / (Σ_n c_pn + 31 α)``), ``utterances`` (how many sequences were
counted), ``source``, ``feature_mean`` (39 numbers or null: the mean of the un-normalised
MFCC+delta frames of the counted utterances, the prior of the live path's running CMN) and
``feature_settings`` (the ``mfcc_features`` settings of that mean; the live path uses the mean
only with HMMs of the same settings).
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.audio import load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.corpus import read_corpus
from pipeline.formats.phoneset import SHORT_PAUSE, SILENCE, TR29_PHONES
from pipeline.formats.textgrid import Alignment, Interval, read_textgrid
from pipeline.formats.versioned import read_json_document, write_json_document
from pipeline.speech.alignment import FEATURES, RATE_HZ, model_features
from pipeline.speech.hmm import N_STATES, HMMSet
from pipeline.speech.mfcc import mfcc_features

#: The kind of the bigram file: ``format = "facelab-phone-bigram/1"``.
KIND = "phone-bigram"
#: The bigram's file name beside a study's model (``STUDY/results/model/phone_bigram.json``).
BIGRAM_FILE = "phone_bigram.json"
#: Log score added at every phone entry (balances insertions against deletions).
INSERTION_PENALTY = -8.0
#: Weight of the bigram's log probabilities against the acoustic log-likelihoods.
LM_WEIGHT = 4.0
#: Default look-ahead of the streaming decision, s.
LOOKAHEAD_S = 0.05
HOP_S = 0.010


@dataclass(frozen=True)
class PhoneBigram:
    """Phone transition probabilities.

    Attributes
    ----------
    labels : (L,) unit labels (the HMM set's models, then ``sp``).
    counts : (L, L) transitions counted, row = previous label, column = next.
    smoothing : additive constant α.
    utterances : sequences counted.
    source : where the counts came from.
    feature_mean : (D,) mean of the un-normalised MFCC+delta frames of the counted utterances
        (the mean of their per-utterance means), the prior of streaming CMN; or None.
    feature_settings : the ``mfcc_features`` settings ``feature_mean`` was computed with.
    """
    labels: tuple[str, ...]
    counts: np.ndarray
    smoothing: float = 0.5
    utterances: int = 0
    source: str = ""
    feature_mean: np.ndarray | None = None
    feature_settings: dict | None = None

    def cmn_prior(self, settings: dict | None) -> np.ndarray | None:
        """``feature_mean`` when it was computed with ``settings`` (an HMM's features), else None."""
        if self.feature_mean is None or self.feature_settings is None:
            return None
        same = _comparable(self.feature_settings) == _comparable(settings or {})
        return self.feature_mean if same else None

    @property
    def log_probs(self) -> np.ndarray:
        """(L, L) ``log P(next | previous)``, rows sum (in probability) to 1."""
        c = np.asarray(self.counts, dtype=float) + self.smoothing
        return np.log(c / c.sum(axis=1, keepdims=True))

    def for_labels(self, labels: tuple[str, ...]) -> np.ndarray:
        """(U, U) log probabilities reordered to ``labels`` (FacelabError naming a missing one)."""
        index = {lab: i for i, lab in enumerate(self.labels)}
        missing = [lab for lab in labels if lab not in index]
        if missing:
            raise FacelabError(f"has no label {', '.join(missing)}", field="labels")
        order = [index[lab] for lab in labels]
        return self.log_probs[np.ix_(order, order)]


def _comparable(settings: dict) -> dict:
    return {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
            for k, v in settings.items() if k not in ("kind", "cmn")}


def unit_labels(hmm: HMMSet) -> tuple[str, ...]:
    """The loop's units: the HMM set's models (tr29 phones, ``sil``) then ``sp``."""
    return tuple(hmm.models) + (SHORT_PAUSE,)


def bigram_from_sequences(sequences, *, labels: tuple[str, ...], smoothing: float = 0.5,
                          source: str = "") -> PhoneBigram:
    """Count label bigrams over ``sequences`` (each an iterable of labels; repeats merged)."""
    if not smoothing > 0:
        raise FacelabError(f"smoothing is {smoothing!r}; expected > 0", field="smoothing")
    index = {lab: i for i, lab in enumerate(labels)}
    counts = np.zeros((len(labels), len(labels)))
    n = 0
    for seq in sequences:
        seq = [lab for lab in seq if lab in index]
        seq = [lab for k, lab in enumerate(seq) if k == 0 or lab != seq[k - 1]]
        for a, b in zip(seq, seq[1:]):
            counts[index[a], index[b]] += 1
        n += 1
    return PhoneBigram(labels=tuple(labels), counts=counts, smoothing=float(smoothing),
                       utterances=n, source=source)


def train_bigram(corpus_dir: str | PathLike, *, utterance_ids=None, smoothing: float = 0.5,
                 feature_mean: bool = True, features: dict | None = None, progress: ProgressFn | None = None,
                 cancel: CancelFn | None = None) -> PhoneBigram:
    """Phone bigram of a corpus's ``phones`` tiers (every speaker; the train split by default).

    Parameters
    ----------
    corpus_dir
        A corpus folder (FORMATS.md §6) with TextGrids.
    utterance_ids
        Utterances to count; None: the corpus's train split (the test sentences stay unseen).
    smoothing
        Additive constant α.
    feature_mean
        Also average the un-normalised MFCC+delta frames (without CMN) of those utterances'
        audio: the prior of the live path's running CMN.
    features
        The feature settings for ``feature_mean``: those of the HMMs it will be used with
        (``hmm.features``); None: :data:`pipeline.speech.alignment.FEATURES`.
    progress, cancel
        ``progress(fraction, message)``; ``cancel() -> bool``.

    Raises
    ------
    FacelabError
        No TextGrid of the chosen utterances exists.
    """

    corpus = read_corpus(corpus_dir)
    ids = set(corpus.train_ids if utterance_ids is None else utterance_ids)
    chosen = [corpus.utterance_paths(s, u) for s, uids in corpus.speakers.items() for u in uids
              if u in ids]
    chosen = [p for p in chosen if p.has_textgrid]
    if not chosen:
        raise FacelabError("has no TextGrid of the chosen utterances to count phone bigrams in "
                           "(run `facelab align` first)", path=corpus.path)

    settings = {k: v for k, v in dict(features or FEATURES).items() if k not in ("kind", "cmn")}
    sequences, means = [], []
    for k, paths in enumerate(chosen):
        check_cancel(cancel)
        sequences.append([iv.label for iv in read_textgrid(paths.textgrid).phones])
        if feature_mean and paths.wav.is_file():
            means.append(_raw_feature_mean(paths.wav, settings))
        if progress is not None:
            progress((k + 1) / len(chosen), "phone bigram")
    labels = TR29_PHONES + (SILENCE, SHORT_PAUSE)
    bigram = bigram_from_sequences(sequences, labels=labels, smoothing=smoothing,
                                   source=str(corpus.path))
    mean = np.mean(means, axis=0) if means else None
    return PhoneBigram(labels=bigram.labels, counts=bigram.counts, smoothing=bigram.smoothing,
                       utterances=bigram.utterances, source=bigram.source, feature_mean=mean,
                       feature_settings=settings if mean is not None else None)


def _raw_feature_mean(wav: Path, settings: dict) -> np.ndarray:

    audio = load_audio(wav, rate_hz=settings.get("rate_hz", 16000))
    values = mfcc_features(audio, cmn=False, **settings).values
    return values.mean(axis=0) if values.shape[0] else np.zeros(values.shape[1])


def save_bigram(bigram: PhoneBigram, path: str | PathLike) -> Path:
    """Write the bigram as JSON (format in the module docstring) atomically; return the path."""
    path = Path(path)
    if path.suffix != ".json":
        path = path.with_name(path.name + ".json")
    doc = {"labels": list(bigram.labels), "smoothing": bigram.smoothing,
           "utterances": bigram.utterances, "source": bigram.source,
           "counts": np.asarray(bigram.counts).astype(int).tolist(),
           "feature_mean": None if bigram.feature_mean is None else
           [float(v) for v in bigram.feature_mean], "feature_settings": bigram.feature_settings}
    return write_json_document(path, KIND, doc)


def load_bigram(path: str | PathLike) -> PhoneBigram:
    """Read a bigram written by :func:`save_bigram` (FacelabError on anything else)."""
    path = Path(path)
    if path.suffix != ".json" and not path.is_file():
        path = path.with_name(path.name + ".json")
    doc = read_json_document(path, KIND, what="phone bigram file")
    try:
        labels = tuple(doc["labels"])
        counts = np.asarray(doc["counts"], dtype=float)
        smoothing = float(doc["smoothing"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FacelabError(f"is incomplete: {exc}", path=path) from None
    if counts.shape != (len(labels), len(labels)) or np.any(counts < 0) or not smoothing > 0:
        raise FacelabError(f"counts have shape {counts.shape} for {len(labels)} labels (or are "
                           f"negative, or smoothing {smoothing} ≤ 0)", path=path, field="counts")
    mean = doc.get("feature_mean")
    try:
        mean = None if mean is None else np.asarray(mean, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise FacelabError(f"feature_mean is {mean!r}; expected a list of numbers", path=path,
                           field="feature_mean") from None
    return PhoneBigram(labels=labels, counts=counts, smoothing=smoothing,
                       utterances=int(doc.get("utterances", 0)), source=str(doc.get("source", "")),
                       feature_mean=mean, feature_settings=doc.get("feature_settings"))


def bigram_beside(model_path: str | PathLike) -> PhoneBigram | None:
    """The :data:`BIGRAM_FILE` in the folder of a model file (``…/codebook``), or None."""
    path = Path(model_path).parent / BIGRAM_FILE
    return load_bigram(path) if path.is_file() else None


# --- the loop network ----------------------------------------------------------------------

@dataclass(frozen=True)
class LoopNetwork:
    """The phone loop as dense log-score matrices over its N emitting positions.

    Attributes
    ----------
    labels : (U,) unit labels; ``position_unit`` (N,) the unit of each position.
    states : (N,) HMM state row of each position.
    log_transitions : (N, N) log score of moving between positions in one frame (-inf: no arc);
        unit-to-unit arcs include the insertion penalty and the weighted bigram.
    log_start : (N,) log score of starting in each position at the first frame.
    """
    labels: tuple[str, ...]
    position_unit: np.ndarray
    states: np.ndarray
    log_transitions: np.ndarray
    log_start: np.ndarray


def _log(x) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(x, dtype=float))


def loop_network(hmm: HMMSet, *, bigram: PhoneBigram | None = None,
                 insertion_penalty: float = INSERTION_PENALTY, lm_weight: float = LM_WEIGHT
                 ) -> LoopNetwork:
    """Build the phone loop of ``hmm`` (module docstring)."""
    labels = unit_labels(hmm)
    lm = np.zeros((len(labels), len(labels))) if bigram is None else \
        lm_weight * bigram.for_labels(labels)
    blocks: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    states: list[int] = []
    unit_of: list[int] = []
    for u, label in enumerate(labels):
        if label == SHORT_PAUSE:
            t = hmm.sp_transitions
            inner, entry, leave = t[1:2, 1:2], t[0, 1:2] / max(t[0, 1], 1e-300), t[1:2, 2]
            rows = [hmm.state(SHORT_PAUSE, 0)]
        else:
            t = hmm.transitions[hmm.models.index(label)]
            inner, entry, leave = t[1:4, 1:4], t[0, 1:4], t[1:4, 4]
            rows = [hmm.state(label, k) for k in range(N_STATES)]
        blocks.append((len(states), _log(inner), _log(entry), _log(leave)))
        states += rows
        unit_of += [u] * len(rows)
    n = len(states)
    log_t = np.full((n, n), -np.inf)
    start = np.full(n, -np.inf)
    sil = labels.index(SILENCE)
    for first, inner, _, _ in blocks:
        size = inner.shape[0]
        log_t[first:first + size, first:first + size] = inner
    for u, (first_u, inner_u, _, leave_u) in enumerate(blocks):
        for v, (first_v, inner_v, entry_v, _) in enumerate(blocks):
            su, sv = inner_u.shape[0], inner_v.shape[0]
            arc = leave_u[:, None] + entry_v[None, :] + lm[u, v] + insertion_penalty
            block = log_t[first_u:first_u + su, first_v:first_v + sv]
            log_t[first_u:first_u + su, first_v:first_v + sv] = np.maximum(block, arc)
    for v, (first_v, inner_v, entry_v, _) in enumerate(blocks):
        start[first_v:first_v + inner_v.shape[0]] = entry_v + lm[sil, v] + insertion_penalty
    return LoopNetwork(labels=labels, position_unit=np.asarray(unit_of), states=np.asarray(states),
                       log_transitions=log_t, log_start=start)


class _Emissions:
    """:func:`pipeline.speech.hmm.state_log_likelihoods` of fixed states with the per-state constants
    computed once (a stream calls it for one or two frames at a time)."""

    def __init__(self, hmm: HMMSet, states: np.ndarray) -> None:
        mu, var, w = hmm.means[states], hmm.variances[states], hmm.weights[states]
        inv = 1.0 / var
        s, m, d = mu.shape
        with np.errstate(divide="ignore"):
            log_w = np.log(w)
        self._const = (log_w - 0.5 * (d * np.log(2 * np.pi) + np.log(var).sum(2)
                                      + (mu * mu * inv).sum(2))).reshape(-1)
        self._inv = inv.reshape(s * m, d).T.copy()
        self._mu_inv = (-2.0 * mu * inv).reshape(s * m, d).T.copy()
        self._shape = (s, m)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        comp = self._const - 0.5 * ((x * x) @ self._inv + x @ self._mu_inv)
        comp = comp.reshape(x.shape[0], *self._shape)
        peak = comp.max(axis=2, keepdims=True)
        peak = np.where(np.isfinite(peak), peak, 0.0)
        return np.log(np.exp(comp - peak).sum(axis=2)) + peak[..., 0]


class StreamingRecogniser:
    """Fixed-lag Viterbi phone recognition over a phone loop, one block of frames at a time.

    Parameters
    ----------
    hmm
        The phone models (their feature space: 39 MFCC+deltas).
    bigram
        Optional phone bigram; None: every phone follows every phone equally.
    lookahead_s
        Delay of each frame's decision, s (rounded to whole 10 ms frames).
    insertion_penalty, lm_weight
        See :func:`loop_network`.

    Notes
    -----
    ``push(features)`` takes (F, D) feature frames and returns ``[(frame_index, phone), …]`` for
    the frames whose decision is now due (frame ``t − lag`` for each pushed frame t ≥ lag);
    ``flush()`` returns the remaining frames. ``frames_pushed`` counts the input frames.
    """

    def __init__(self, hmm: HMMSet, *, bigram: PhoneBigram | None = None,
                 lookahead_s: float = LOOKAHEAD_S, insertion_penalty: float = INSERTION_PENALTY,
                 lm_weight: float = LM_WEIGHT, hop_s: float = HOP_S) -> None:
        if not (np.isfinite(lookahead_s) and lookahead_s >= 0):
            raise FacelabError(f"lookahead_s is {lookahead_s!r}; expected ≥ 0 s", field="lookahead_s")
        self.hmm = hmm
        self.network = loop_network(hmm, bigram=bigram, insertion_penalty=insertion_penalty,
                                    lm_weight=lm_weight)
        self.lag = int(round(lookahead_s / hop_s))
        net = self.network
        self._uniq, self._inverse = np.unique(net.states, return_inverse=True)
        self._emissions = _Emissions(hmm, self._uniq)
        n = net.states.shape[0]
        # predecessors of each position, padded with a dummy position n at -inf
        pred = [np.flatnonzero(np.isfinite(net.log_transitions[:, j])) for j in range(n)]
        width = max(p.size for p in pred)
        self._pred = np.full((n, width), n)
        self._pred_score = np.full((n, width), -np.inf)
        for j, p in enumerate(pred):
            self._pred[j, :p.size] = p
            self._pred_score[j, :p.size] = net.log_transitions[p, j]
        self._rows = np.arange(n)
        self._delta = np.full(n + 1, -np.inf)
        self._back = np.zeros((self.lag + 1, n), dtype=np.int64)   # ring: frame t at t % (lag+1)
        self.frames_pushed = 0
        self._emitted = 0
        self.log_score = -np.inf

    @property
    def labels(self) -> tuple[str, ...]:
        return self.network.labels

    def _label(self, position: int) -> str:
        return self.network.labels[self.network.position_unit[position]]

    def _trace(self, position: int, frames: int) -> list[int]:
        """Positions of the last ``frames`` frames (oldest first) ending in ``position``."""
        path = [position]
        t = self.frames_pushed - 1
        for _ in range(frames - 1):
            position = int(self._back[t % (self.lag + 1), position])
            path.append(position)
            t -= 1
        return path[::-1]

    def push(self, features: np.ndarray) -> list[tuple[int, str]]:
        """Decode (F, D) frames; return the decisions now due, oldest first."""
        x = np.asarray(features, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.hmm.dim:
            raise FacelabError(f"features have shape {x.shape}; expected (F, {self.hmm.dim})",
                               field="features")
        if x.shape[0] == 0:
            return []
        log_b = self._emissions(x)[:, self._inverse]
        out = []
        n = self._rows.shape[0]
        for k in range(x.shape[0]):
            t = self.frames_pushed
            if t == 0:
                self._delta[:n] = self.network.log_start + log_b[k]
                self._back[0] = self._rows
            else:
                cand = self._delta[self._pred] + self._pred_score
                best = np.argmax(cand, axis=1)
                self._back[t % (self.lag + 1)] = self._pred[self._rows, best]
                self._delta[:n] = cand[self._rows, best] + log_b[k]
            peak = self._delta[:n].max()
            self.log_score = float(peak)
            self._delta[:n] -= peak                      # keep the scores bounded
            self.frames_pushed += 1
            if t >= self.lag:
                first = self._trace(int(np.argmax(self._delta[:n])), self.lag + 1)[0]
                out.append((t - self.lag, self._label(first)))
                self._emitted += 1
        return out

    def flush(self) -> list[tuple[int, str]]:
        """Decisions for the frames still waiting for their look-ahead (traced from the end)."""
        waiting = self.frames_pushed - self._emitted
        if waiting <= 0:
            return []
        n = self._rows.shape[0]
        path = self._trace(int(np.argmax(self._delta[:n])), waiting)
        out = [(self._emitted + i, self._label(p)) for i, p in enumerate(path)]
        self._emitted = self.frames_pushed
        return out


def labels_to_alignment(labels, times_s: np.ndarray, duration_s: float) -> Alignment:
    """An Alignment from per-frame labels (T,) at frame centres ``times_s`` (T,), s.

    Frame k owns the span between the midpoints to its neighbours (as in forced alignment);
    runs of one label are one interval.
    """
    labels = list(labels)
    if not labels:
        return Alignment(phones=(Interval(0.0, float(duration_s), SILENCE),), words=None,
                         duration_s=float(duration_s))
    times_s = np.asarray(times_s, dtype=float)
    edges = np.concatenate([[0.0], (times_s[1:] + times_s[:-1]) / 2.0, [max(duration_s, times_s[-1])]])
    phones, start = [], 0
    for k in range(1, len(labels) + 1):
        if k == len(labels) or labels[k] != labels[start]:
            phones.append(Interval(float(edges[start]), float(edges[k]), labels[start]))
            start = k
    return Alignment(phones=tuple(phones), words=None, duration_s=float(edges[-1]))


def recognise_phones(audio, hmm: HMMSet, *, bigram: PhoneBigram | None = None,
                     lookahead_s: float = LOOKAHEAD_S, insertion_penalty: float = INSERTION_PENALTY,
                     lm_weight: float = LM_WEIGHT,
                     progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Alignment:
    """Phones of an utterance without its transcript: the streaming decoder run to the end.

    Parameters
    ----------
    audio
        An ``Audio`` at 16 kHz or (n,) samples at 16 kHz.
    hmm
        The aligner's phone models (STUDY/results/model/aligner).
    bigram
        Optional :class:`PhoneBigram` (e.g. :func:`train_bigram` of the training corpus).
    lookahead_s
        The decoder's decision delay, s (see :class:`StreamingRecogniser`).
    insertion_penalty, lm_weight
        See :func:`loop_network`.
    progress, cancel
        ``progress(fraction, message)``; ``cancel() -> bool``.

    Returns
    -------
    Alignment
        A ``phones`` tier covering the audio (tr29 phones, ``sil``, ``sp``), no ``words``.
    """

    feats = model_features(audio, hmm)
    samples = getattr(audio, "samples", audio)
    duration = len(samples) / getattr(audio, "rate_hz", RATE_HZ)
    decoder = StreamingRecogniser(hmm, bigram=bigram, lookahead_s=lookahead_s,
                                  insertion_penalty=insertion_penalty, lm_weight=lm_weight)
    labels: list[str] = []
    total, block = feats.values.shape[0], 200
    for first in range(0, total, block):
        check_cancel(cancel)
        labels += [lab for _, lab in decoder.push(feats.values[first:first + block])]
        if progress is not None:
            progress(min(first + block, total) / max(total, 1), "recognising phones")
    labels += [lab for _, lab in decoder.flush()]
    return labels_to_alignment(labels, feats.times_s, duration)
