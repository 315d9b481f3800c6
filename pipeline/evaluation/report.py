"""Objective evaluation of synthesized trajectories (paper section 5, eq. 10, Tables 1 and 2).

Consumes a corpus folder (FORMATS.md §6), a trained model (``pipeline.codebook.model``, trained
here on the corpus's train split when none is given) and the synthesis settings
(:class:`pipeline.codebook.params.CodebookParams`, by default the model's); produces the
evaluation report of FORMATS.md §9 as a ``dict`` (written by :func:`pipeline.formats.evaluation.write_evaluation`).

Conventions (FORMATS.md §9):

- a correlation is computed **per utterance over its speech frames** (frames inside a phone
  other than ``sil`` of the utterance's alignment, the frames synthesis treats as speech) and
  then averaged over utterances, weighted by the number of frames it used; frames where the
  measurement (or the prediction) is missing (NaN) are left out; an utterance on which a signal is constant contributes
  nothing to that signal's average (its correlation is undefined);
- the measured trajectories are projected onto the model's PCs after subtracting the model's
  neutral face (``neutral.c3d``), the synthesized PCs are the model's raw and smoothed ones;
- PM (eq. 10) is the eigenvalue-weighted mean of the per-PC correlations;
- face points (Table 2) are head-frame coordinates found through the layout's ``fdp`` ids.

The metrics (correlations, PM, RMSE) are :mod:`pipeline.evaluation.metrics`; the report's
diagnostics beyond §9 (``face_point_motion``, ``smoothing_knots``) are
:mod:`pipeline.evaluation.diagnostics`.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.codebook.model import TrainedModel, load_model, train_model
from pipeline.codebook.params import CodebookParams
from pipeline.codebook.pca import displacements_of, to_pcs
from pipeline.codebook.smoothing import smooth_pcs
from pipeline.codebook.synthesis import positions_from_pcs, synthesize_utterance
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.evaluation.baselines import KINDS, fit_phone_means, predict
from pipeline.evaluation.diagnostics import (
    KNOT_FACTORS,
    MotionStats,
    add_face_points,
    face_point_motion_report,
    fill_gaps,
    smoothing_knots_report,
)
from pipeline.evaluation.metrics import (
    FACE_POINTS,
    SPLITS,
    CorrelationPool,
    SplitScores,
    face_point_columns,
    json_number,
    performance_measure,
    speech_mask,
)
from pipeline.formats.corpus import Corpus, read_corpus
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import Alignment, read_textgrid
from pipeline.formats.trajectories import read_c3d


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
    alignment: Alignment
    times_s: np.ndarray
    positions_mm: np.ndarray
    pcs: np.ndarray
    speech: np.ndarray


def load_measured(corpus: Corpus, speaker: str, uid: str, model: TrainedModel) -> MeasuredUtterance:
    """Read an utterance's ``.c3d`` and TextGrid and project its displacements on ``model``'s PCs.

    Raises
    ------
    FacelabError
        No ``.c3d`` or no TextGrid, or a ``.c3d`` lacking one of the model's speech markers.
    """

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


# ----------------------------------------------------------------------------- the report
def resolve_model(corpus_dir: str | PathLike, model: TrainedModel | str | PathLike | None, *,
                  params: CodebookParams | None = None, progress: ProgressFn | None = None,
                  cancel: CancelFn | None = None) -> TrainedModel:
    """A ``TrainedModel``: the one given, one loaded from a path, or (None) one trained on the
    corpus's train split with ``params`` (None: the paper's)."""
    if model is None:
        return train_model(corpus_dir, params=params, progress=progress, cancel=cancel)
    if isinstance(model, (str, PathLike)):
        return load_model(model)
    return model


def _split_label(split: str, kind: str) -> str:
    return f"{split}_{kind}"


def evaluate_corpus(corpus_dir: str | PathLike, *, model: TrainedModel | str | PathLike | None = None,
                    params: CodebookParams | None = None, progress: ProgressFn | None = None,
                    cancel: CancelFn | None = None) -> dict:
    """Evaluate codebook synthesis on a corpus (paper section 5; FORMATS.md §9).

    Parameters
    ----------
    corpus_dir
        A corpus folder (FORMATS.md §6) whose audio-visual speaker has ``.c3d`` trajectories
        and TextGrids for its train and test utterances.
    model
        A ``TrainedModel``, a model file path, or None: train on the corpus's train split with
        ``params`` (``n_pcs``, ``speakers``, ``v``).
    params
        The synthesis settings: context level C, the number N of most similar context-phones,
        the knot spacing m (frames) of the smoothing spline, also used for the smoothed
        baselines, … (:class:`pipeline.codebook.params.CodebookParams`); None: the model's own
        (``model.settings``; the paper's when training here).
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

    corpus = read_corpus(corpus_dir)
    trained_here = model is None
    report_progress = progress or no_progress
    model = resolve_model(corpus_dir, model, params=params, cancel=cancel,
                          progress=lambda f, m: report_progress(0.4 * f, m) if trained_here else None)
    start = 0.4 if trained_here else 0.0
    settings = params if params is not None and not trained_here else model.settings
    m_used = settings.knot_factor_m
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
    measured_train: list[MeasuredUtterance] = []
    measured_test: list[MeasuredUtterance] = []
    for done, (split, speaker, uid) in enumerate(jobs):
        check_cancel(cancel)
        measured = load_measured(corpus, speaker, uid, model)
        synth = synthesize_utterance(model, measured.audio_path, measured.alignment, params=settings,
                                     n_frames=measured.times_s.shape[0])
        if split in ("train", "test"):
            (measured_train if split == "train" else measured_test).append(measured)
            for kind, pcs, pos in (("raw", synth.pcs_raw, synth.positions_raw_mm),
                                   ("smoothed", synth.pcs_smoothed, synth.positions_mm)):
                scores[_split_label(split, kind)].add(
                    pcs_pred=pcs, pcs_meas=measured.pcs, pos_pred=pos, pos_meas=measured.positions_mm,
                    mask=measured.speech, face_columns=face_columns, speech_idx=speech_idx)
            for m in KNOT_FACTORS:
                smoothed = _smooth_m(model, settings, synth.pcs_raw, synth.speech, m)
                knots[(split, m)].add(smoothed, measured.pcs, mask=measured.speech)
            if split == "test":
                raw_pcs_test.add(synth.pcs_raw, measured.pcs, mask=measured.speech)
                filled = fill_gaps(measured.pcs)
                for m in KNOT_FACTORS:
                    knots[("measured", m)].add(_smooth_m(model, settings, filled, measured.speech, m),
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
        for utt in measured_test:
            predicted = predict(means, utt.alignment.phones, utt.times_s, kind=kind)
            raw.add(predicted, utt.pcs, mask=utt.speech)
            smoothed = _smooth_m(model, settings, predicted, utt.speech, m_used)
            smooth.add(smoothed, utt.pcs, mask=utt.speech)
            if kind == "phone_mean":
                add_face_points(baseline_face, positions_from_pcs(model, smoothed), utt, face_columns)
        baselines[kind] = {"test_raw": json_number(performance_measure(raw.mean(), eigenvalues)),
                           "test_smoothed": json_number(performance_measure(smooth.mean(), eigenvalues))}
    report_progress(1.0, "evaluated")
    out = _report(corpus, model, context=settings.context, top_n=settings.top_n, scores=scores,
                  knots=knots, speaker_pools=speaker_pools, baselines=baselines,
                  eigenvalues=eigenvalues)
    out["knot_factor_m"] = m_used
    out["cc_pc"]["test_raw"] = [json_number(c) for c in raw_pcs_test.mean()]
    out["face_point_motion"] = face_point_motion_report(motion, baseline_face)
    return out


def _smooth_m(model: TrainedModel, settings: CodebookParams, pcs: np.ndarray, speech: np.ndarray,
              m: int) -> np.ndarray:
    return smooth_pcs(pcs, speech, fps=float(model.fps), knot_factor_m=m,
                      transition_s=settings.transition_s)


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
