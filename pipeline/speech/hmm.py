"""HMM phone models for Turkish forced alignment (the paper's section 3.3): model, training, file.

Consumes MFCC features (:mod:`pipeline.speech.mfcc`) of utterances with their tr29 phone sequences
(one tuple of phones per word); produces an :class:`HMMSet` and reads / writes it as a model file.

Topology (the paper's, after HTK's Turkish / TIMIT recipes):

- 29 tr29 phone models, each 3 emitting states left to right (self loop or next state);
- ``sil``: 3 emitting states, left to right plus a skip 1 → 3 and a back transition 3 → 1;
- ``sp``: 1 emitting state *tied* to sil's middle state, with a "tee" transition so it may take
  zero frames (a word boundary without a pause);
- every state is a diagonal-covariance Gaussian mixture of up to 6 components.

Transition matrices use HTK's layout: row / column 0 is the non-emitting entry state, the last
one the non-emitting exit; emitting states are 1..3 (sp: 1). An utterance is the concatenation
sil + word₁ [sp] word₂ [sp] … + sil (:func:`build_network`), a left-to-right network whose
positions are emitting states.

Training (:func:`train_hmm`): a flat start (every state gets the global variance and the mean of
an equal-duration segmentation of its utterances, or the mean of its frames in given
alignments), then embedded Baum–Welch re-estimation over each utterance's network (scaled
forward–backward, vectorised over states; the likelihoods of a state set come from one matrix
product), with mixture splitting 1 → 2 → 4 → 6 and re-estimation after each split. Variances are
floored at ``VARIANCE_FLOOR`` × the global variance.

Model file (:func:`save_hmm`, :func:`load_hmm`; a JSON header with npz arrays of
:mod:`pipeline.formats.versioned`): ``NAME.json`` holds ``format = "facelab-hmm/1"``, the model
names, the topology, the feature settings, the training report, the name of the array file
``NAME.npz`` beside it and the arrays' shapes (numpy arrays only, read with
``allow_pickle=False``; a header without ``array_shapes``, from before they were listed, is
still read): ``means`` (S, M, D), ``variances`` (S, M, D), ``weights`` (S, M),
``transitions`` (n_models, 5, 5), ``sp_transitions`` (3, 3), ``variance_floor`` (D,); state s of
model m is row ``3 m + s``. An optional ``boundary_calibration`` object in the json holds the
boundary offsets learned from labelled utterances (:mod:`pipeline.speech.boundary_calibration`,
``format = "facelab-boundary-calibration/1"``); the aligner applies them to its boundaries.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import logsumexp

from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.phoneset import SHORT_PAUSE, SILENCE, TR29_PHONES
from pipeline.formats.textgrid import Alignment
from pipeline.formats.versioned import (
    pair_paths,
    read_json_with_arrays,
    write_json_with_arrays,
)
from pipeline.speech.boundary_calibration import BoundaryCalibration

#: The kind of the model file: ``format = "facelab-hmm/1"``.
KIND = "hmm"
N_STATES = 3
MODELS: tuple[str, ...] = TR29_PHONES + (SILENCE,)
VARIANCE_FLOOR = 0.01
#: Emission log-likelihoods this far below the best state of a frame are clipped (scaled domain).
LOG_LIKELIHOOD_RANGE = 700.0
MIN_STATE_OCCUPANCY = 3.0
MIN_COMPONENT_OCCUPANCY = 1.0
MIN_WEIGHT = 1e-3
SPLIT_OFFSET = 0.2
DEFAULT_SCHEDULE: tuple[tuple[int, int], ...] = ((1, 5), (2, 2), (4, 2), (6, 3))


@dataclass(frozen=True, eq=False)
class HMMSet:
    """Phone HMMs sharing one feature space.

    Attributes
    ----------
    models : model names, ``MODELS`` (tr29 phones then ``sil``); ``sp`` is tied to sil.
    means, variances : (3 · n_models, M, D) per-state mixture means and diagonal variances.
    weights : (3 · n_models, M) mixture weights, rows summing to 1.
    transitions : (n_models, 5, 5) HTK-style transition probabilities (entry, 3 states, exit).
    sp_transitions : (3, 3) entry, sp state, exit; ``[0, 2]`` is the skip ("tee") probability.
    variance_floor : (D,) the smallest variance a state may get.
    features : feature settings the model was trained on (``mfcc_features`` keywords).
    report : training history (json-able).
    calibration : boundary offsets learned from labelled utterances, in the json form of
        :class:`pipeline.speech.boundary_calibration.BoundaryCalibration` ({}: none).
    """
    models: tuple[str, ...]
    means: np.ndarray
    variances: np.ndarray
    weights: np.ndarray
    transitions: np.ndarray
    sp_transitions: np.ndarray
    variance_floor: np.ndarray
    features: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)

    @property
    def n_mixtures(self) -> int:
        return self.means.shape[1]

    @property
    def dim(self) -> int:
        return self.means.shape[2]

    def state(self, model: str, k: int) -> int:
        """Row of emitting state ``k`` (0-based) of ``model``; ``sp`` is sil's middle state."""
        if model == SHORT_PAUSE:
            return N_STATES * self.models.index(SILENCE) + 1
        return N_STATES * self.models.index(model) + k


# --- topology ------------------------------------------------------------------------------

def initial_transitions(n_models: int, *, sil_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Default transition matrices: self loop 0.6 in phones, sil with skip and back, sp tee 0.5."""
    t = np.zeros((n_models, 5, 5))
    t[:, 0, 1] = 1.0
    for s in (1, 2, 3):
        t[:, s, s], t[:, s, s + 1] = 0.6, 0.4
    t[sil_index, 1] = [0, 0.6, 0.3, 0.1, 0]
    t[sil_index, 3] = [0, 0.1, 0, 0.6, 0.3]
    sp = np.array([[0.0, 0.5, 0.5], [0.0, 0.6, 0.4], [0.0, 0.0, 0.0]])
    return t, sp


@dataclass(frozen=True)
class Network:
    """The concatenated HMM of one utterance (structure only; probabilities from an HMMSet).

    Attributes
    ----------
    states : (N,) state row of each emitting position.
    arc_from, arc_to : (A,) arcs between positions; ``arc_to == N`` is the network exit.
    arc_params : (A, 3) indices into :func:`transition_parameters` whose product is the arc's
        probability (padding points at the constant 1).
    instances : per model instance ``(label, word_index, first_position, n_positions)``;
        word_index is -1 for sil and sp.
    min_frames : the fewest frames a path through the network takes.
    """
    states: np.ndarray
    arc_from: np.ndarray
    arc_to: np.ndarray
    arc_params: np.ndarray
    instances: tuple[tuple[str, int, int, int], ...]
    min_frames: int

    @property
    def n_positions(self) -> int:
        return self.states.shape[0]


def transition_parameters(hmm: HMMSet) -> np.ndarray:
    """All transition probabilities as one vector: models' 5×5, sp's 3×3, then the constant 1."""
    return np.concatenate([hmm.transitions.ravel(), hmm.sp_transitions.ravel(), [1.0]])


def build_network(hmm: HMMSet, phones_per_word: Sequence[Sequence[str]], *,
                  optional_sp: bool = True) -> Network:
    """The network sil + word₁ [sp] word₂ … + sil for one utterance.

    Raises
    ------
    FacelabError
        A phone the model set has no model for.
    """
    seq: list[tuple[str, int]] = [(SILENCE, -1)]
    for w, phones in enumerate(phones_per_word):
        if w and optional_sp:
            seq.append((SHORT_PAUSE, -1))
        for p in phones:
            if p not in hmm.models:
                raise FacelabError(f"has no model for phone {p!r}", field="phones")
            seq.append((p, w))
    seq.append((SILENCE, -1))
    n_t, sp_base, one = hmm.transitions[0].size, hmm.transitions.size, hmm.transitions.size + 9
    m_index = {m: i for i, m in enumerate(hmm.models)}

    def tp(model: str, i: int, j: int) -> int:    # parameter index of model's transition i → j
        return sp_base + 3 * i + j if model == SHORT_PAUSE else m_index[model] * n_t + 5 * i + j

    starts, pos = [], 0
    for label, _ in seq:
        starts.append(pos)
        pos += 1 if label == SHORT_PAUSE else N_STATES
    n = pos
    arcs: list[tuple[int, int, tuple[int, ...]]] = []
    exit_of = lambda lab: 2 if lab == SHORT_PAUSE else 4  # noqa: E731
    size_of = lambda lab: 1 if lab == SHORT_PAUSE else N_STATES  # noqa: E731
    for k, (label, _) in enumerate(seq):
        size = size_of(label)
        for i, j in _inner_arcs(label):
            arcs.append((starts[k] + i - 1, starts[k] + j - 1, (tp(label, i, j),)))
        leave = (tp(label, size, exit_of(label)),)
        _entries(arcs, seq, starts, k + 1, starts[k] + size - 1, leave, tp, n)
    states = np.array([hmm.state(lab, s) for lab, _ in seq for s in range(size_of(lab))])
    params = np.full((len(arcs), 3), one)
    for a, arc in enumerate(arcs):
        params[a, :len(arc[2])] = arc[2]
    instances = tuple((lab, w, starts[k], size_of(lab)) for k, (lab, w) in enumerate(seq))
    min_frames = sum(2 if lab == SILENCE else 0 if lab == SHORT_PAUSE else N_STATES for lab, _ in seq)
    return Network(states=states, arc_from=np.array([a[0] for a in arcs]),
                   arc_to=np.array([a[1] for a in arcs]), arc_params=params,
                   instances=instances, min_frames=min_frames)


def _inner_arcs(label: str) -> tuple[tuple[int, int], ...]:
    """The emitting-to-emitting transitions (HTK indices) a model allows."""
    if label == SHORT_PAUSE:
        return ((1, 1),)
    arcs = ((1, 1), (1, 2), (2, 2), (2, 3), (3, 3))
    return arcs + ((1, 3), (3, 1)) if label == SILENCE else arcs


def _entries(arcs, seq, starts, k: int, src: int, via: tuple, tp, n: int) -> None:
    """Arcs from position ``src`` into instance ``k`` (through sp's tee to ``k + 1``)."""
    if k == len(seq):
        arcs.append((src, n, via))
        return
    label = seq[k][0]
    if label == SHORT_PAUSE:
        arcs.append((src, starts[k], via + (tp(label, 0, 1),)))
        _entries(arcs, seq, starts, k + 1, src, via + (tp(label, 0, 2),), tp, n)
    else:
        arcs.append((src, starts[k], via + (tp(label, 0, 1),)))


def network_matrix(network: Network, hmm: HMMSet) -> np.ndarray:
    """(N, N + 1) transition probabilities between positions; the last column is the exit."""
    probs = transition_parameters(hmm)[network.arc_params].prod(axis=1)
    a = np.zeros((network.n_positions, network.n_positions + 1))
    np.add.at(a, (network.arc_from, network.arc_to), probs)
    return a


# --- emissions -----------------------------------------------------------------------------

def component_log_likelihoods(hmm: HMMSet, x: np.ndarray, states: np.ndarray) -> np.ndarray:
    """log (w_m N(x_t; μ_sm, Σ_sm)) for each frame, state of ``states`` and component: (T, S, M)."""
    mu, var, w = hmm.means[states], hmm.variances[states], hmm.weights[states]
    inv = 1.0 / var
    with np.errstate(divide="ignore"):
        log_w = np.log(w)
    const = log_w - 0.5 * (mu.shape[2] * np.log(2 * np.pi) + np.log(var).sum(2) + (mu * mu * inv).sum(2))
    s, m, d = mu.shape
    quad = (x * x) @ inv.reshape(s * m, d).T - 2.0 * x @ (mu * inv).reshape(s * m, d).T
    return const[None] - 0.5 * quad.reshape(-1, s, m)


def state_log_likelihoods(hmm: HMMSet, x: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(T, S) log-likelihood of each frame in each state of ``states``."""
    return logsumexp(component_log_likelihoods(hmm, x, states), axis=2)


# --- forward-backward ----------------------------------------------------------------------

def forward_backward(log_b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """State posteriors and expected transition counts of a network that starts in position 0.

    Parameters
    ----------
    log_b : (T, N) emission log-likelihoods of the positions.
    a : (N, N + 1) transition probabilities, last column the exit.

    Returns
    -------
    gamma : (T, N) posterior of each position at each frame (rows sum to 1).
    counts : (N, N + 1) expected number of times each transition is taken (exit included).
    log_likelihood : log P(x | network); ``-inf`` when no path fits in T frames.
    """
    t_len, n = log_b.shape
    peak = log_b.max(axis=1, keepdims=True)
    b = np.exp(np.maximum(log_b - peak, -LOG_LIKELIHOOD_RANGE))
    inner, leave = a[:, :n], a[:, n]
    alpha, c = np.zeros((t_len, n)), np.zeros(t_len)
    row = np.zeros(n)
    row[0] = b[0, 0]
    for t in range(t_len):
        if t:
            row = (alpha[t - 1] @ inner) * b[t]
        c[t] = row.sum()
        if c[t] <= 0.0:
            return np.zeros((t_len, n)), np.zeros_like(a), -np.inf
        alpha[t] = row / c[t]
    z = float(alpha[-1] @ leave)
    if z <= 0.0:
        return np.zeros((t_len, n)), np.zeros_like(a), -np.inf
    beta = np.empty((t_len, n))                 # each row scaled to sum 1
    beta[-1] = leave / leave.sum()
    weight = np.empty(t_len - 1)               # 1 / P(transition at t | x), up to beta's scale
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        for t in range(t_len - 2, -1, -1):
            raw = inner @ (b[t + 1] * beta[t + 1])
            weight[t] = 1.0 / (alpha[t] @ raw)
            beta[t] = raw / raw.sum()
        gamma = alpha * beta
        norm = gamma.sum(axis=1, keepdims=True)
    if not (np.all(np.isfinite(weight)) and np.all(norm > 0)):
        return forward_backward_log(log_b, a)  # the scaled products underflowed: rare, slow
    gamma /= norm
    counts = np.zeros_like(a)
    counts[:, :n] = inner * ((alpha[:-1] * weight[:, None]).T @ (b[1:] * beta[1:]))
    counts[:, n] = alpha[-1] * leave / z
    log_likelihood = float(np.log(c).sum() + np.log(z) + peak.sum())
    return gamma, counts, log_likelihood


def forward_backward_log(log_b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`forward_backward` entirely in the log domain (no clipping; slower)."""
    t_len, n = log_b.shape
    with np.errstate(divide="ignore"):
        log_a = np.log(a)
    inner, leave = log_a[:, :n], log_a[:, n]
    la = np.full((t_len, n), -np.inf)
    la[0, 0] = log_b[0, 0]
    for t in range(1, t_len):
        la[t] = logsumexp(la[t - 1][:, None] + inner, axis=0) + log_b[t]
    log_p = float(logsumexp(la[-1] + leave))
    if not np.isfinite(log_p):
        return np.zeros((t_len, n)), np.zeros_like(a), -np.inf
    lb = np.empty((t_len, n))
    lb[-1] = leave
    for t in range(t_len - 2, -1, -1):
        lb[t] = logsumexp(inner + (log_b[t + 1] + lb[t + 1])[None, :], axis=1)
    gamma = np.exp(la + lb - log_p)
    counts = np.zeros_like(a)
    fwd, bwd = la[:-1] - log_p, log_b[1:] + lb[1:]
    with np.errstate(invalid="ignore"):
        xi = logsumexp(fwd[:, :, None] + inner[None] + bwd[:, None, :], axis=0)
    counts[:, :n] = np.where(np.isfinite(inner), np.exp(xi), 0.0)
    counts[:, n] = np.exp(la[-1] + leave - log_p)
    return gamma, counts, log_p


# --- training ------------------------------------------------------------------------------

@dataclass(frozen=True)
class TrainingUtterance:
    """One utterance to train on.

    Attributes
    ----------
    features : (T, D) feature frames (e.g. 39 MFCCs).
    phones_per_word : the tr29 phones of each word, in order.
    times_s : (T,) frame centre times, seconds (needed with ``alignment``).
    alignment : optional phone timings to start from (a ``pipeline.formats.textgrid.Alignment``).
    name : shown in the training report.
    """
    features: np.ndarray
    phones_per_word: tuple[tuple[str, ...], ...]
    times_s: np.ndarray | None = None
    alignment: Alignment | None = None
    name: str = ""


class _Accumulator:
    """Baum–Welch sufficient statistics over a pass through the data."""

    def __init__(self, hmm: HMMSet) -> None:
        s, m, d = hmm.means.shape
        self.occ, self.first, self.second = np.zeros((s, m)), np.zeros((s, m, d)), np.zeros((s, m, d))
        self.trans = np.zeros(transition_parameters(hmm).size)
        self.log_likelihood, self.frames = 0.0, 0
        self.failed: list[str] = []

    def add(self, hmm: HMMSet, x: np.ndarray, network: Network, name: str) -> None:
        uniq, inverse = np.unique(network.states, return_inverse=True)
        comp = component_log_likelihoods(hmm, x, uniq)
        ll = logsumexp(comp, axis=2)
        gamma, counts, log_p = forward_backward(ll[:, inverse], network_matrix(network, hmm))
        if not np.isfinite(log_p):
            self.failed.append(name)
            return
        onehot = np.zeros((network.n_positions, uniq.size))
        onehot[np.arange(network.n_positions), inverse] = 1.0
        post = np.exp(comp - ll[..., None]) * (gamma @ onehot)[..., None]
        flat = post.reshape(x.shape[0], -1)
        u, m, d = uniq.size, hmm.n_mixtures, x.shape[1]
        self.occ[uniq] += flat.sum(0).reshape(u, m)
        self.first[uniq] += (flat.T @ x).reshape(u, m, d)
        self.second[uniq] += (flat.T @ (x * x)).reshape(u, m, d)
        arc_counts = counts[network.arc_from, network.arc_to]
        np.add.at(self.trans, network.arc_params.ravel(), np.repeat(arc_counts, 3))
        self.log_likelihood += log_p
        self.frames += x.shape[0]


def _maximise(hmm: HMMSet, acc: _Accumulator) -> HMMSet:
    """New parameters from the statistics; states and components seen too little keep theirs."""
    occ = acc.occ
    seen = (occ >= MIN_COMPONENT_OCCUPANCY) & (hmm.weights > 0)
    safe = np.where(seen, occ, 1.0)[..., None]
    means = np.where(seen[..., None], acc.first / safe, hmm.means)
    variances = np.where(seen[..., None], acc.second / safe - means ** 2, hmm.variances)
    variances = np.maximum(variances, hmm.variance_floor)
    state_ok = occ.sum(1) >= MIN_STATE_OCCUPANCY
    weights = np.where(hmm.weights > 0, np.maximum(occ, MIN_WEIGHT * occ.sum(1, keepdims=True)), 0.0)
    weights = weights / np.maximum(weights.sum(1, keepdims=True), 1e-300)
    keep = ~state_ok[:, None]
    weights = np.where(keep, hmm.weights, weights)
    means = np.where(keep[..., None], hmm.means, means)
    variances = np.where(keep[..., None], hmm.variances, variances)
    n_m = hmm.transitions.size
    trans = _normalise_rows(acc.trans[:n_m].reshape(hmm.transitions.shape), hmm.transitions)
    sp = _normalise_rows(acc.trans[n_m:n_m + 9].reshape(3, 3)[None], hmm.sp_transitions[None])[0]
    return replace(hmm, means=means, variances=variances, weights=weights, transitions=trans,
                   sp_transitions=sp)


def _normalise_rows(counts: np.ndarray, old: np.ndarray) -> np.ndarray:
    total = counts.sum(-1, keepdims=True)
    new = counts / np.where(total > 0, total, 1.0)
    return np.where(total > 1e-3, new, old)


def split_mixtures(hmm: HMMSet, n_mixtures: int) -> HMMSet:
    """Grow every state to ``n_mixtures`` components by splitting the heaviest one in two.

    The two halves get half the weight each and means ``μ ± 0.2 σ`` (HTK's ``MU`` command).
    """
    s, m, d = hmm.means.shape
    if n_mixtures <= m:
        return hmm
    means = np.concatenate([hmm.means, np.zeros((s, n_mixtures - m, d))], axis=1)
    variances = np.concatenate([hmm.variances, np.ones((s, n_mixtures - m, d))], axis=1)
    weights = np.concatenate([hmm.weights, np.zeros((s, n_mixtures - m))], axis=1)
    for state in range(s):
        for new in range(int((weights[state] > 0).sum()), n_mixtures):
            k = int(np.argmax(weights[state]))
            offset = SPLIT_OFFSET * np.sqrt(variances[state, k])
            means[state, new], variances[state, new] = means[state, k] + offset, variances[state, k]
            means[state, k] = means[state, k] - offset
            weights[state, k] /= 2.0
            weights[state, new] = weights[state, k]
    return replace(hmm, means=means, variances=variances, weights=weights)


def flat_start(utterances: Sequence[TrainingUtterance], *, features: dict | None = None) -> HMMSet:
    """Single-Gaussian models: global variance, means of an equal-duration segmentation.

    Where an utterance carries an ``alignment``, its phone intervals (split in three equal parts
    for the three states) give the segmentation instead, and the states get their own variances.
    """
    x_all = np.concatenate([u.features for u in utterances])
    g_mean, g_var = x_all.mean(0), x_all.var(0)
    sil = MODELS.index(SILENCE)
    trans, sp = initial_transitions(len(MODELS), sil_index=sil)
    shape = (N_STATES * len(MODELS), 1, x_all.shape[1])
    hmm = HMMSet(models=MODELS, means=np.broadcast_to(g_mean, shape).copy(),
                 variances=np.broadcast_to(g_var, shape).copy(), weights=np.ones(shape[:2]),
                 transitions=trans, sp_transitions=sp, variance_floor=VARIANCE_FLOOR * g_var,
                 features=dict(features or {}))
    sums, sq, counts = np.zeros(shape[::2]), np.zeros(shape[::2]), np.zeros(shape[0])
    for u in utterances:
        states = _initial_states(hmm, u)
        if states is None:
            continue
        np.add.at(sums, states, u.features)
        np.add.at(sq, states, u.features ** 2)
        counts += np.bincount(states, minlength=shape[0])
    have = counts > 0
    means = hmm.means.copy()
    means[have, 0] = sums[have] / counts[have, None]
    variances = hmm.variances.copy()
    if any(u.alignment is not None for u in utterances):
        rich = counts >= 10
        variances[rich, 0] = np.maximum(sq[rich] / counts[rich, None] - means[rich, 0] ** 2,
                                        hmm.variance_floor)
    return replace(hmm, means=means, variances=variances)


def _initial_states(hmm: HMMSet, u: TrainingUtterance) -> np.ndarray | None:
    """State row of every frame in the initial segmentation, or None when it does not fit."""
    t_len = u.features.shape[0]
    if u.alignment is None:
        states = build_network(hmm, u.phones_per_word, optional_sp=False).states
        if t_len < states.size:
            return None
        return states[(np.arange(t_len) * states.size) // t_len]
    times_s = u.times_s
    if times_s is None:
        raise FacelabError("has an alignment but no frame times (give times_s with an alignment)",
                           field=f"utterance {u.name!r}")
    out = np.full(t_len, -1)
    for iv in u.alignment.phones:
        inside = np.flatnonzero((times_s >= iv.start_s) & (times_s < iv.end_s))
        if inside.size and iv.label in hmm.models + (SHORT_PAUSE,):
            n = 1 if iv.label == SHORT_PAUSE else N_STATES
            part = (np.arange(inside.size) * n) // inside.size
            out[inside] = [hmm.state(iv.label, int(k)) for k in part]
    return out if np.all(out >= 0) else None


def train_hmm(utterances: Sequence[TrainingUtterance], *, schedule=DEFAULT_SCHEDULE,
              optional_sp: bool = True, initial: HMMSet | None = None, features: dict | None = None,
              progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> HMMSet:
    """Train the phone models by embedded Baum–Welch re-estimation with mixture splitting.

    Parameters
    ----------
    utterances
        Feature frames and phone sequences (and optionally alignments to start from).
    schedule
        ``(n_mixtures, iterations)`` steps: split every state to ``n_mixtures`` components, then
        re-estimate ``iterations`` times. Default 1 → 2 → 4 → 6 components, 12 passes.
    optional_sp
        Put a skippable ``sp`` between words.
    initial
        Start from these models instead of a flat start.
    features
        Feature settings to store in the model.

    Returns
    -------
    HMMSet
        With ``report`` holding the mean log-likelihood per frame after every pass and the
        utterances that could not be used (audio too short for their phones).
    """
    if not utterances:
        raise FacelabError("no utterances to train on", field="utterances")
    hmm = initial if initial is not None else flat_start(utterances, features=features)
    networks = [build_network(hmm, u.phones_per_word, optional_sp=optional_sp) for u in utterances]
    usable = [(u, n) for u, n in zip(utterances, networks) if u.features.shape[0] >= n.min_frames]
    skipped = [u.name for u, n in zip(utterances, networks) if u.features.shape[0] < n.min_frames]
    history, n_passes, done = [], sum(k for _, k in schedule), 0
    for n_mix, iterations in schedule:
        hmm = split_mixtures(hmm, n_mix)
        for _ in range(iterations):
            acc = _Accumulator(hmm)
            for k, (u, network) in enumerate(usable):
                check_cancel(cancel)
                acc.add(hmm, u.features, network, u.name)
                if progress is not None:
                    progress((done + (k + 1) / len(usable)) / n_passes,
                             f"training: {n_mix} mixture(s), pass {done + 1}/{n_passes}")
            if acc.frames == 0:
                raise FacelabError("no utterance fits its phone models (all audio too short?)",
                                   field="utterances")
            hmm = _maximise(hmm, acc)
            done += 1
            history.append({"mixtures": n_mix, "log_likelihood_per_frame": acc.log_likelihood / acc.frames,
                            "failed": len(acc.failed)})
    report = {"passes": history, "skipped": skipped, "utterances": len(usable),
              "frames": int(sum(u.features.shape[0] for u, _ in usable))}
    return replace(hmm, report=report, features=dict(features or hmm.features))


# --- model file ----------------------------------------------------------------------------

_ARRAYS = ("means", "variances", "weights", "transitions", "sp_transitions", "variance_floor")


def save_hmm(hmm: HMMSet, path: str | PathLike) -> Path:
    """Write ``NAME.json`` and ``NAME.npz`` (see the module docstring); return the json path."""
    header: dict[str, Any] = {
        "models": list(hmm.models), "sp_tied_to": [SILENCE, 1],
        "topology": {"states_per_model": N_STATES, "mixtures": hmm.n_mixtures, "dim": hmm.dim,
                     "covariance": "diagonal",
                     "transitions": "HTK layout: entry, emitting states, exit"},
        "features": hmm.features, "report": hmm.report}
    if hmm.calibration:
        header["boundary_calibration"] = hmm.calibration
    arrays = {name: np.asarray(getattr(hmm, name), dtype=np.float64) for name in _ARRAYS}
    return write_json_with_arrays(Path(path).with_suffix(".json"), KIND, header, arrays)


def load_hmm(path: str | PathLike) -> HMMSet:
    """Read a model written by :func:`save_hmm` (give the ``.json`` or the ``.npz``).

    Raises
    ------
    FacelabError
        Missing or unreadable files, another kind or a newer major version, or arrays of the
        wrong shape.
    """
    header_path, arrays_path = pair_paths(Path(path).with_suffix(".json"))
    header, arrays = read_json_with_arrays(header_path, KIND, what="model")
    missing = [name for name in _ARRAYS if name not in arrays]
    if missing:
        raise FacelabError(f"lacks the model's arrays {', '.join(missing)}", path=arrays_path)
    arrays = {name: np.asarray(arrays[name], dtype=np.float64) for name in _ARRAYS}
    models = tuple(header.get("models", ()))
    s, m, d = arrays["means"].shape
    expected = {"variances": (s, m, d), "weights": (s, m), "transitions": (len(models), 5, 5),
                "sp_transitions": (3, 3), "variance_floor": (d,)}
    bad = [f"{k} {arrays[k].shape} (expected {v})" for k, v in expected.items() if arrays[k].shape != v]
    if s != N_STATES * len(models) or SILENCE not in models or bad:
        detail = "; ".join(bad) or f"means {(s, m, d)}"
        raise FacelabError(f"arrays do not fit {len(models)} models of {N_STATES} states: {detail}",
                           path=arrays_path)
    calibration = header.get("boundary_calibration") or {}
    try:
        BoundaryCalibration.from_json(calibration, where="boundary_calibration")
    except FacelabError as exc:
        raise FacelabError(exc.message, path=header_path, field=exc.field) from None
    return HMMSet(models=models, features=dict(header.get("features", {})),
                  report=dict(header.get("report", {})), calibration=dict(calibration), **arrays)
