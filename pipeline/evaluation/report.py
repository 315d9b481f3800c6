"""Objective evaluation of synthesized trajectories (paper section 5, eq. 10, Tables 1 and 2).

Consumes a corpus folder (FORMATS.md §6) and a trained model (``pipeline.codebook.model``, trained here
on the corpus's train split when none is given); produces the evaluation report of
FORMATS.md §9 as a ``dict`` (written by :func:`pipeline.formats.evaluation.write_evaluation`).

Conventions (FORMATS.md §9):

- a correlation is computed **per utterance over its speech frames** (frames inside a phone
  other than ``sil`` of the utterance's alignment, the frames synthesis treats as speech) and then averaged over utterances,
  weighted by the number of frames it used; frames where the measurement (or the prediction)
  is missing (NaN) are left out; an utterance on which a signal is constant contributes
  nothing to that signal's average (its correlation is undefined);
- the measured trajectories are projected onto the model's PCs after subtracting the model's
  neutral face (``neutral.c3d``), the synthesized PCs are the model's raw and smoothed ones;
- PM (eq. 10) is the eigenvalue-weighted mean of the per-PC correlations;
- face points (Table 2) are head-frame coordinates found through the layout's ``fdp`` ids.

The report's diagnostics beyond §9 (``face_point_motion``, ``smoothing_knots``,
:class:`MotionStats`, :data:`KNOT_FACTORS`) are computed in :mod:`pipeline.evaluation.diagnostics`
and re-exported here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError, check_cancel
from pipeline.evaluation.diagnostics import (
    KNOT_FACTORS,
    MotionStats,
    add_face_points,
    fill_gaps,
    face_point_motion_report,
    smoothing_knots_report,
)
from pipeline.formats.phoneset import SILENCE

#: Labels that are not speech: as in synthesis, only ``sil`` (a short pause ``sp`` between words
#: lies inside the speech region that the smoothing spans and the codebook models).
SILENT_LABELS = frozenset({SILENCE})
SPLITS = ("train_raw", "train_smoothed", "test_raw", "test_smoothed")
#: Table 2's face points: name -> (fdp ids or a prefix ending in ".", axis 0=x 1=y 2=z).
FACE_POINTS = {
    "upper_lip_y": (("8.1",), 1),
    "lower_lip_y": (("8.2",), 1),
    "lip_z": (("8.",), 2),
    "lip_corners_x": (("8.3", "8.4"), 0),
}


# ----------------------------------------------------------------------------- metrics
def correlation_columns(predicted: np.ndarray, measured: np.ndarray, *,
                        mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation of each column of two trajectories of one utterance.

    Parameters
    ----------
    predicted, measured : (T, C) or (T,)
        Synthesized and measured signals; NaN = missing.
    mask : (T,) bool, optional
        Frames to use (the speech frames); all frames when omitted.

    Returns
    -------
    cc : (C,)
        Correlation per column over the frames where ``mask`` holds and both values are
        finite; NaN where it is undefined (fewer than 2 frames or a constant signal).
    n : (C,) int
        Frames used per column (0 where ``cc`` is NaN), the weight of this utterance.
    """
    p = np.asarray(predicted, dtype=float)
    m = np.asarray(measured, dtype=float)
    if p.ndim == 1:
        p, m = p[:, None], m[:, None]
    if p.shape != m.shape or p.ndim != 2:
        raise FacelabError(f"predicted shape {p.shape} and measured shape {m.shape} differ; "
                           "expected two (T, C) arrays")
    valid = np.isfinite(p) & np.isfinite(m)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (p.shape[0],):
            raise FacelabError(f"mask has shape {mask.shape}; expected ({p.shape[0]},)")
        valid &= mask[:, None]
    n = valid.sum(axis=0)
    safe_n = np.maximum(n, 1)
    p0, m0 = np.where(valid, p, 0.0), np.where(valid, m, 0.0)
    dp = np.where(valid, p - p0.sum(axis=0) / safe_n, 0.0)
    dm = np.where(valid, m - m0.sum(axis=0) / safe_n, 0.0)
    sxy, sxx, syy = (dp * dm).sum(axis=0), (dp * dp).sum(axis=0), (dm * dm).sum(axis=0)
    scale = np.sqrt(sxx * syy)
    tiny = 1e-12 * np.maximum(np.sqrt(sxx), 1e-300) * np.maximum(np.sqrt(syy), 1e-300) + 1e-300
    defined = (n >= 2) & (scale > tiny) & (sxx > 1e-20 * safe_n) & (syy > 1e-20 * safe_n)
    cc = np.where(defined, sxy / np.where(defined, scale, 1.0), np.nan)
    return np.clip(cc, -1.0, 1.0), np.where(defined, n, 0).astype(int)


@dataclass
class CorrelationPool:
    """Accumulates per-utterance correlations, weighted by frame count (FORMATS.md §9)."""
    weighted_sum: np.ndarray | None = None
    weights: np.ndarray | None = None
    utterances: int = 0

    def add(self, predicted: np.ndarray, measured: np.ndarray, *, mask=None) -> np.ndarray:
        """Add one utterance; return its per-column correlations (C,)."""
        cc, n = correlation_columns(predicted, measured, mask=mask)
        if self.weighted_sum is None:
            self.weighted_sum, self.weights = np.zeros(cc.shape), np.zeros(cc.shape)
        self.weighted_sum += np.where(n > 0, cc * n, 0.0)
        self.weights += n
        self.utterances += 1
        return cc

    def mean(self) -> np.ndarray:
        """(C,) frame-count-weighted mean correlation; NaN where no utterance defined one."""
        if self.weights is None:
            return np.array([])
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.weights > 0, self.weighted_sum / np.maximum(self.weights, 1), np.nan)


def performance_measure(cc_per_pc: np.ndarray, eigenvalues: np.ndarray) -> float:
    """The paper's PM (eq. 10): ``Σ e_k P_k / Σ e_k``.

    Parameters
    ----------
    cc_per_pc : (K,)
        Correlation P_k of synthesized and measured PC k; NaN (undefined) PCs are left out of
        both sums.
    eigenvalues : (K,)
        PCA eigenvalues e_k (variance of PC k, mm²).

    Returns
    -------
    float
        PM in [−1, 1]; NaN when no PC has a defined correlation.
    """
    cc = np.asarray(cc_per_pc, dtype=float)
    e = np.asarray(eigenvalues, dtype=float)
    if cc.shape != e.shape or cc.ndim != 1:
        raise FacelabError(f"{cc.shape[0] if cc.ndim else cc} correlations for "
                           f"{e.shape} eigenvalues; expected one per PC")
    if np.any(e < 0) or not np.all(np.isfinite(e)):
        raise FacelabError(f"eigenvalues must be finite and ≥ 0, got {e}")
    ok = np.isfinite(cc)
    total = e[ok].sum()
    return float(np.dot(e[ok], cc[ok]) / total) if total > 0 else float("nan")


def face_point_columns(names: tuple[str, ...] | list[str], fdps: dict[str, str]
                       ) -> dict[str, list[tuple[int, int]]]:
    """Table 2's coordinates as (marker index, axis) pairs, found through ``fdp`` ids.

    Parameters
    ----------
    names : (M,)
        Marker names in the order of the position arrays.
    fdps : dict
        Marker name -> MPEG-4 feature point id (``""`` for none), e.g. from ``markers.toml``.

    Returns
    -------
    dict
        ``upper_lip_y`` = y of 8.1, ``lower_lip_y`` = y of 8.2, ``lip_z`` = z of every 8.x,
        ``lip_corners_x`` = x of 8.3 and 8.4; a face point whose markers are absent maps to [].
    """
    columns: dict[str, list[tuple[int, int]]] = {}
    for point, (ids, axis) in FACE_POINTS.items():
        picks = []
        for index, name in enumerate(names):
            fdp = fdps.get(name, "")
            if any(fdp.startswith(i) if i.endswith(".") else fdp == i for i in ids) and fdp:
                picks.append((index, axis))
        columns[point] = picks
    return columns


def speech_mask(phones, times_s: np.ndarray, *, pauses=SILENT_LABELS) -> np.ndarray:
    """(T,) bool: frames at ``times_s`` that fall inside a phone whose label is not in
    ``pauses`` (default: ``sil`` only, as synthesis and smoothing define speech).

    ``phones`` is a sequence of intervals with ``start_s``, ``end_s``, ``label``
    (``Alignment.phones``); a frame at a boundary belongs to the later phone.
    """
    times_s = np.asarray(times_s, dtype=float)
    if not phones:
        return np.zeros(times_s.shape, dtype=bool)
    starts = np.array([p.start_s for p in phones])
    ends = np.array([p.end_s for p in phones])
    is_speech = np.array([p.label not in pauses for p in phones])
    index = np.clip(np.searchsorted(starts, times_s, side="right") - 1, 0, len(phones) - 1)
    return is_speech[index] & (times_s >= starts[0]) & (times_s < ends[-1])


def rmse_accumulate(predicted_mm: np.ndarray, measured_mm: np.ndarray, mask: np.ndarray
                    ) -> tuple[float, int]:
    """Sum of squared 3-D distances and the number of (frame, marker) samples used.

    ``predicted_mm``, ``measured_mm``: (T, S, 3) positions of the speech markers, mm;
    ``mask`` (T,) bool speech frames. Samples with any NaN coordinate are left out.
    """
    d2 = np.sum((np.asarray(predicted_mm) - np.asarray(measured_mm)) ** 2, axis=2)
    ok = np.isfinite(d2) & np.asarray(mask, dtype=bool)[:, None]
    return float(d2[ok].sum()), int(ok.sum())


# ----------------------------------------------------------------------------- report pieces
@dataclass
class SplitScores:
    """Correlation pools of one split (train or test) and one kind (raw or smoothed)."""
    pcs: CorrelationPool = field(default_factory=CorrelationPool)
    face: dict = field(default_factory=lambda: {k: CorrelationPool() for k in FACE_POINTS})
    squared_error_mm2: float = 0.0
    samples: int = 0

    def add(self, *, pcs_pred, pcs_meas, pos_pred, pos_meas, mask, face_columns, speech_idx) -> None:
        """Add one utterance: PCs (T, K), positions (T, M, 3), speech mask (T,)."""
        self.pcs.add(pcs_pred, pcs_meas, mask=mask)
        for point, cols in face_columns.items():
            if cols:
                idx = np.array(cols)
                self.face[point].add(pos_pred[:, idx[:, 0], idx[:, 1]],
                                     pos_meas[:, idx[:, 0], idx[:, 1]], mask=mask)
        se, n = rmse_accumulate(pos_pred[:, speech_idx], pos_meas[:, speech_idx], mask)
        self.squared_error_mm2 += se
        self.samples += n

    def pm(self, eigenvalues) -> float:
        cc = self.pcs.mean()
        return performance_measure(cc, eigenvalues) if cc.size else float("nan")

    def face_point(self, point: str) -> float:
        cc = self.face[point].mean()
        return float(np.nanmean(cc)) if cc.size and np.any(np.isfinite(cc)) else float("nan")

    def rmse_mm(self) -> float:
        return float(np.sqrt(self.squared_error_mm2 / self.samples)) if self.samples else float("nan")


def json_number(value: float) -> float | None:
    """A float for JSON: NaN (undefined) becomes ``None`` (null)."""
    value = float(value)
    return None if not np.isfinite(value) else round(value, 6)



# ----------------------------------------------------------------------------- corpus data
@dataclass(frozen=True)
class MeasuredUtterance:
    """One utterance's evaluation inputs, in the model's marker order.

    Attributes
    ----------
    speaker, uid : who said it and its id.
    audio_path : its ``.wav``.
    alignment : its phone segmentation (``Alignment``).
    times_s : (T,) video frame times k / fps, s.
    positions_mm : (T, M, 3) measured head-frame positions, mm, NaN = missing.
    pcs : (T, K) the measured speech-marker displacements projected on the model's PCs.
    speech : (T,) bool speech frames (see :func:`speech_mask`).
    """
    speaker: str
    uid: str
    audio_path: Path
    alignment: object
    times_s: np.ndarray
    positions_mm: np.ndarray
    pcs: np.ndarray
    speech: np.ndarray


def load_measured(corpus, speaker: str, uid: str, model) -> MeasuredUtterance:
    """Read an utterance's ``.c3d`` and TextGrid and project its displacements on ``model``'s PCs.

    Raises
    ------
    FacelabError
        No ``.c3d`` or no TextGrid, or a ``.c3d`` lacking one of the model's speech markers.
    """
    from pipeline.codebook.pca import displacements_of, to_pcs
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.formats.trajectories import read_c3d

    paths = corpus.utterance_paths(speaker, uid)
    if not paths.has_c3d:
        raise FacelabError(f"{speaker}/{uid} has no trajectories ({paths.c3d.name}) to evaluate "
                           "against", path=paths.c3d)
    if not paths.has_textgrid:
        raise FacelabError(f"{speaker}/{uid} has no phone alignment; run `facelab align` on the "
                           "corpus first", path=paths.textgrid)
    traj = read_c3d(paths.c3d)
    names = tuple(model.layout_names)
    column = {label: i for i, label in enumerate(traj.labels)}
    speech_idx = np.asarray(model.speech_indices, dtype=int)
    lacking = [names[i] for i in speech_idx if names[i] not in column]
    if lacking:
        raise FacelabError(f"lacks the model's speech markers {', '.join(lacking)}", path=paths.c3d,
                           field="POINT:LABELS")
    positions = np.full((traj.positions_mm.shape[0], len(names), 3), np.nan)
    for i, name in enumerate(names):
        if name in column:
            positions[:, i] = traj.positions_mm[:, column[name]]
    neutral = np.asarray(model.neutral_mm, dtype=float)
    pcs = to_pcs(model.pca, displacements_of(positions[:, speech_idx], neutral[speech_idx]))
    times = np.arange(positions.shape[0]) / float(model.fps)
    alignment = read_textgrid(paths.textgrid)
    return MeasuredUtterance(speaker, uid, paths.wav, alignment, times, positions, pcs,
                             speech_mask(alignment.phones, times))


def smooth_like_model(model, pcs: np.ndarray, speech: np.ndarray) -> np.ndarray:
    """Smooth a PC trajectory (T, K) exactly as the model's synthesis does (paper 3.6)."""
    return _smooth_m(model, pcs, speech, model.params.get("knot_factor_m", 3))


# ----------------------------------------------------------------------------- the report
def resolve_model(corpus_dir, model, *, context: int, top_n: int, n_pcs: int, speakers: str,
                  progress=None, cancel=None):
    """A ``TrainedModel``: the one given, one loaded from a path, or one trained on the split."""
    from pipeline.codebook import model as model_module
    if model is None:
        return model_module.train_model(corpus_dir, context=context, top_n=top_n, n_pcs=n_pcs,
                                        speakers=speakers, progress=progress, cancel=cancel)
    if isinstance(model, (str, PathLike)):
        return model_module.load_model(model)
    return model


def _split_label(split: str, kind: str) -> str:
    return f"{split}_{kind}"


def evaluate_corpus(corpus_dir: str | PathLike, *, model=None, context: int = 3, top_n: int = 6,
                    n_pcs: int = 20, speakers: str = "all", knot_factor_m: int | None = None,
                    progress=None, cancel=None) -> dict:
    """Evaluate codebook synthesis on a corpus (paper section 5; FORMATS.md §9).

    Parameters
    ----------
    corpus_dir
        A corpus folder (FORMATS.md §6) whose audio-visual speaker has ``.c3d`` trajectories
        and TextGrids for its train and test utterances.
    model
        A ``TrainedModel``, a model file path, or None: train on the corpus's train split with
        ``context``, ``top_n``, ``n_pcs`` and ``speakers``.
    context, top_n
        Context level C and the number N of most similar context-phones used in synthesis.
    n_pcs
        PCs kept when training here (a given model keeps its own).
    speakers
        ``"all"`` (multi-speaker codebook) or ``"av"`` (single speaker), when training here.
    knot_factor_m
        Knot spacing m (frames) of the smoothing spline, for the synthesis and the smoothed
        baselines; None: the model's (the paper's 3).
    progress, cancel
        ``progress(fraction, message)``; ``cancel() -> bool``.

    Returns
    -------
    dict
        The report of FORMATS.md §9 (``pm`` eq. 10, ``cc_pc``, ``face_points``, ``rmse_mm``,
        ``speakers``, ``baselines``), plus keys beyond §9: ``knot_factor_m``; ``cc_pc.test_raw``;
        ``smoothing_knots`` (test and train PM of the raw synthesis re-smoothed with a knot
        every m frames, and ``measured_test``: PM of the *measured* test PCs smoothed the same
        way against themselves, the motion a knot spacing removes from the truth itself);
        ``face_point_motion`` (per Table 2 point: :class:`MotionStats` of the measured test
        coordinates and the phone-mean baseline's test correlation, which tell a coordinate
        that barely moves with speech from a synthesis failure); ``frames`` (speech frames).
    """
    from pipeline.codebook.synthesis import positions_from_pcs, synthesize_utterance
    from pipeline.evaluation.baselines import KINDS, fit_phone_means, predict
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.markers import read_markers

    corpus = read_corpus(corpus_dir)
    trained_here = model is None
    report_progress = progress or (lambda fraction, message="": None)
    model = resolve_model(corpus_dir, model, context=context, top_n=top_n, n_pcs=n_pcs,
                          speakers=speakers, cancel=cancel,
                          progress=lambda f, m="": report_progress(0.4 * f, m) if trained_here else None)
    start = 0.4 if trained_here else 0.0
    m_used = int(model.params.get("knot_factor_m", 3) if knot_factor_m is None else knot_factor_m)
    layout = read_markers(corpus.markers_path)
    face_columns = face_point_columns(model.layout_names, {m.name: m.fdp for m in layout.markers})
    speech_idx = np.asarray(model.speech_indices, dtype=int)
    eigenvalues = np.asarray(model.pca.eigenvalues, dtype=float)
    av = corpus.av_speaker
    others = [s for s in corpus.speakers if s != av and any(
        corpus.utterance_paths(s, u).has_c3d and corpus.utterance_paths(s, u).has_textgrid
        for u in corpus.test_ids if u in corpus.speakers[s])]
    jobs = [("train", av, u) for u in corpus.train_ids] + [("test", av, u) for u in corpus.test_ids]
    jobs += [(s, s, u) for s in others for u in corpus.test_ids if u in corpus.speakers[s]
             and corpus.utterance_paths(s, u).has_c3d and corpus.utterance_paths(s, u).has_textgrid]
    if not corpus.train_ids or not corpus.test_ids:
        raise FacelabError(f"has {len(corpus.train_ids)} train and {len(corpus.test_ids)} test "
                           "utterances; evaluation needs both", path=corpus.path)
    scores = {label: SplitScores() for label in SPLITS}
    knots = {(split, m): CorrelationPool() for split in ("train", "test", "measured")
             for m in KNOT_FACTORS}
    raw_pcs_test = CorrelationPool()
    motion = {point: MotionStats() for point in FACE_POINTS}
    speaker_pools = {s: CorrelationPool() for s in others}
    measured_train, measured_test = [], []
    for done, (split, speaker, uid) in enumerate(jobs):
        check_cancel(cancel)
        measured = load_measured(corpus, speaker, uid, model)
        synth = synthesize_utterance(model, measured.audio_path, measured.alignment, top_n=top_n,
                                     context=context, knot_factor_m=m_used,
                                     n_frames=measured.times_s.shape[0])
        if split in ("train", "test"):
            (measured_train if split == "train" else measured_test).append(measured)
            for kind, pcs, pos in (("raw", synth.pcs_raw, synth.positions_raw_mm),
                                   ("smoothed", synth.pcs_smoothed, synth.positions_mm)):
                scores[_split_label(split, kind)].add(
                    pcs_pred=pcs, pcs_meas=measured.pcs, pos_pred=pos, pos_meas=measured.positions_mm,
                    mask=measured.speech, face_columns=face_columns, speech_idx=speech_idx)
            for m in KNOT_FACTORS:
                smoothed = _smooth_m(model, synth.pcs_raw, synth.speech, m)
                knots[(split, m)].add(smoothed, measured.pcs, mask=measured.speech)
            if split == "test":
                raw_pcs_test.add(synth.pcs_raw, measured.pcs, mask=measured.speech)
                filled = fill_gaps(measured.pcs)
                for m in KNOT_FACTORS:
                    knots[("measured", m)].add(_smooth_m(model, filled, measured.speech, m),
                                               measured.pcs, mask=measured.speech)
                for point, cols in face_columns.items():
                    if cols:
                        idx = np.array(cols)
                        motion[point].add(measured.positions_mm[:, idx[:, 0], idx[:, 1]],
                                          measured.speech)
        else:
            speaker_pools[speaker].add(synth.pcs_smoothed, measured.pcs, mask=measured.speech)
        report_progress(start + (1 - start) * 0.95 * (done + 1) / len(jobs), f"{speaker}/{uid}")
    means = fit_phone_means((m.alignment.phones, m.times_s, m.pcs) for m in measured_train)
    baselines = {}
    baseline_face = {point: CorrelationPool() for point in FACE_POINTS}
    for kind in KINDS:
        raw, smooth = CorrelationPool(), CorrelationPool()
        for m in measured_test:
            predicted = predict(means, m.alignment.phones, m.times_s, kind=kind)
            raw.add(predicted, m.pcs, mask=m.speech)
            smoothed = _smooth_m(model, predicted, m.speech, m_used)
            smooth.add(smoothed, m.pcs, mask=m.speech)
            if kind == "phone_mean":
                add_face_points(baseline_face, positions_from_pcs(model, smoothed), m, face_columns)
        baselines[kind] = {"test_raw": json_number(performance_measure(raw.mean(), eigenvalues)),
                           "test_smoothed": json_number(performance_measure(smooth.mean(), eigenvalues))}
    report_progress(1.0, "evaluated")
    out = _report(corpus, model, context=context, top_n=top_n, scores=scores, knots=knots,
                  speaker_pools=speaker_pools, baselines=baselines, eigenvalues=eigenvalues)
    out["knot_factor_m"] = m_used
    out["cc_pc"]["test_raw"] = [json_number(c) for c in raw_pcs_test.mean()]
    out["face_point_motion"] = face_point_motion_report(motion, baseline_face)
    return out


def _smooth_m(model, pcs: np.ndarray, speech: np.ndarray, m: int) -> np.ndarray:
    from pipeline.codebook.smoothing import smooth_pcs

    return smooth_pcs(pcs, speech, fps=float(model.fps), knot_factor_m=m,
                      transition_s=model.params.get("transition_s", 0.2))


def _report(corpus, model, *, context, top_n, scores, knots, speaker_pools, baselines,
            eigenvalues) -> dict:
    cc_test = scores["test_smoothed"].pcs.mean()
    return {
        "format": "facelab-eval/1",
        "corpus": str(corpus.path),
        "context_level": int(context),
        "top_n": int(top_n),
        "n_pcs": int(eigenvalues.shape[0]),
        "utterances": {"train": scores["train_raw"].pcs.utterances,
                       "test": scores["test_raw"].pcs.utterances},
        "pm": {label: json_number(scores[label].pm(eigenvalues)) for label in SPLITS},
        "cc_pc": {"test_smoothed": [json_number(c) for c in cc_test]},
        "face_points": {point: {label: json_number(scores[label].face_point(point)) for label in SPLITS}
                        for point in FACE_POINTS},
        "rmse_mm": {"test_smoothed": json_number(scores["test_smoothed"].rmse_mm()) or 0.0},
        "speakers": {s: {"pm_test_smoothed": json_number(performance_measure(p.mean(), eigenvalues))}
                     for s, p in speaker_pools.items()},
        "baselines": baselines,
        "smoothing_knots": smoothing_knots_report(knots, eigenvalues),
        "frames": {"train": int(np.nansum(scores["train_raw"].pcs.weights[:1])) if
                   scores["train_raw"].pcs.weights is not None else 0,
                   "test": int(np.nansum(scores["test_raw"].pcs.weights[:1])) if
                   scores["test_raw"].pcs.weights is not None else 0},
        "explained_variance": [json_number(r) for r in np.cumsum(model.pca.explained_ratio)],
    }
