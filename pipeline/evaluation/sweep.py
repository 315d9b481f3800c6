"""The paper's Figure 9: PM against the number N of top context-phones, per context level C.

Consumes a corpus folder (FORMATS.md §6); trains one model on its train split (the codebook
keeps four phones of context on each side of every entry, so one codebook serves every
context level 0–4 and only the eq. 3 scores depend on C), synthesizes every train and test
utterance of the audio-visual speaker for each (C, N) and produces the sweep report::

    {"format": "facelab-sweep/1", "corpus": ..., "contexts": [C...], "tops": [N...],
     "n_pcs": K, "knot_factor_m": m, "utterances": {"train": n, "test": n},
     "pm": {"train_raw": [[PM per N] per C], "train_smoothed": ..., "test_raw": ...,
            "test_smoothed": ...}}

The other synthesis settings (w, γ, the smoothing) are a
:class:`pipeline.codebook.params.CodebookParams`, by default the model's. The report is a
versioned JSON document (:mod:`pipeline.formats.versioned`, kind ``sweep``):
:func:`write_sweep`, :func:`read_sweep`.

PM is the paper's eq. 10, correlations per utterance over speech frames averaged with frame
weights, exactly as in :mod:`pipeline.evaluation.report`. Each utterance's audio, LSFs and measured
PCs are read once; for each C the context scores are computed once per phone and for each N
only the γ search and the weighted sums are redone (:func:`synthesize_tops`).
"""
from __future__ import annotations

from collections.abc import Iterable
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.codebook.context_codebook import (
    MAX_CONTEXT,
    SILENCE_INDEX,
    alignment_arrays,
    context_windows,
    phone_indices,
)
from pipeline.codebook.model import TrainedModel, train_model
from pipeline.codebook.params import CodebookParams
from pipeline.codebook.smoothing import smooth_pcs
from pipeline.codebook.synthesis import (
    context_scores,
    frame_phones,
    perceptual_weights,
    top_entries,
    weighted_distances,
)
from pipeline.core.audio import Audio, load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.evaluation.metrics import SPLITS, CorrelationPool, json_number, performance_measure
from pipeline.evaluation.report import load_measured, resolve_model
from pipeline.formats.common import format_string
from pipeline.formats.corpus import read_corpus
from pipeline.formats.textgrid import Alignment
from pipeline.formats.versioned import read_json_document, write_json_document
from pipeline.speech.lsf import lsf_features

KIND = "sweep"
FORMAT = format_string(KIND)


def _check_levels(values: Iterable[int], name: str, low: int, high: int | None) -> tuple[int, ...]:
    out = tuple(values)
    bad = [v for v in out if isinstance(v, bool) or not isinstance(v, (int, np.integer))
           or v < low or (high is not None and v > high)]
    if not out or bad:
        limit = f"{low}–{high}" if high is not None else f"≥ {low}"
        raise FacelabError(f"{name} are {list(out)!r}; expected whole numbers {limit}", field=name)
    return tuple(int(v) for v in out)


def synthesize_tops(model: TrainedModel, audio: Audio, alignment: Alignment, *, context: int,
                    tops: Iterable[int], n_frames: int, lsf: np.ndarray | None = None,
                    params: CodebookParams | None = None
                    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Synthesized PCs of one utterance for several N at one context level (eq. 3–8, 3.6).

    The same computation as :func:`pipeline.codebook.synthesis.synthesize_utterance` (and equal to it),
    shared across N: the eq. 3 scores and the ranking are computed once per phone, the eq. 4
    distances once per frame to the acoustic vectors of the best ``max(tops)`` entries; for
    each N only the γ search (eq. 6–7) over the first N entries' vectors and the weighted sum
    (eq. 8) are redone.

    Parameters
    ----------
    model, audio, alignment
        The trained model, the utterance's audio and its phone alignment.
    context, tops
        The context level C and the numbers N synthesized.
    n_frames
        Output frames k / fps.
    lsf : (n_frames, P), optional
        The utterance's LSFs at the frames, if already computed.
    params
        The other settings (``w``, the γ search, the smoothing's ``knot_factor_m`` and
        ``transition_s``; its ``context`` and ``top_n`` are not used); None: the model's.

    Returns
    -------
    dict
        ``{N: (pcs_raw (T, K), pcs_smoothed (T, K))}``.
    """
    tops = tuple(tops)
    settings = model.settings if params is None else params
    cb, fps = model.codebook, float(model.fps)
    times = np.arange(n_frames) / fps
    labels, _, _ = alignment_arrays(alignment)
    phones = phone_indices(labels, where="alignment")
    owner = frame_phones(alignment, times)
    if lsf is None:
        lsf = lsf_features(audio, frame_times_s=times).values
    used = np.unique(owner)
    scores = context_scores(context_windows(phones)[used], cb.contexts, model.similarity,
                            context=context, w=settings.w)
    best = top_entries(scores, max(tops))
    gammas = settings.gammas
    pcs = {n: np.zeros((n_frames, cb.visual_pcs.shape[2])) for n in tops}
    for row, phone in enumerate(used):
        frames = np.flatnonzero(owner == phone)
        sizes = np.diff(cb.entry_start)[best[row]]
        rows = np.concatenate([np.arange(cb.entry_start[e], cb.entry_start[e + 1]) for e in best[row]])
        h = perceptual_weights(lsf[frames])
        d_all = weighted_distances(lsf[frames], cb.audio_lsf[rows], h)          # (F, A_max)
        visual = cb.visual_pcs[cb.audio_entry[rows], cb.audio_location[rows]]    # (A_max, K)
        for n in tops:
            a = int(sizes[:n].sum())
            weights = _gamma_weights(lsf[frames], cb.audio_lsf[rows[:a]], d_all[:, :a], h, gammas)
            pcs[n][frames] = weights @ visual[:a]
    speech = phones[owner] != SILENCE_INDEX
    return {n: (pcs[n], smooth_pcs(pcs[n], speech, fps=fps, knot_factor_m=settings.knot_factor_m,
                                   transition_s=settings.transition_s))
            for n in tops}


def _gamma_weights(lsf: np.ndarray, candidates: np.ndarray, d: np.ndarray, h: np.ndarray,
                   gammas: np.ndarray) -> np.ndarray:
    """Eq. 6–7 with the incremental γ search, from precomputed distances ``d`` (F, A)."""
    d = d - d.min(axis=1, keepdims=True)
    v = np.exp(-gammas[None, :, None] * d[:, None, :])
    v /= v.sum(axis=2, keepdims=True)
    error = np.einsum("fgp,fp->fg", np.abs(v @ candidates - lsf[:, None, :]), h)
    return v[np.arange(lsf.shape[0]), np.argmin(error, axis=1)]


def sweep(corpus_dir: str | PathLike, *, contexts: Iterable[int] = (0, 1, 2, 3, 4),
          tops: Iterable[int] = range(1, 13), model: TrainedModel | str | PathLike | None = None,
          params: CodebookParams | None = None, train_ids: Iterable[str] | None = None,
          test_ids: Iterable[str] | None = None, progress: ProgressFn | None = None,
          cancel: CancelFn | None = None) -> dict[str, Any]:
    """PM against N for each context level C, train and test, raw and smoothed (Figure 9).

    Parameters
    ----------
    corpus_dir
        A corpus folder with the AV speaker's ``.c3d`` and TextGrids.
    contexts, tops
        Context levels C (0–4) and numbers N (≥ 1) of most similar context-phones.
    model
        A ``TrainedModel`` or model path; None trains one on the train split with ``params``
        (``n_pcs``, ``speakers``, ``v``).
    params
        The other synthesis settings (``w``, the γ search, the knot spacing m of the smoothing,
        ``transition_s``); None: the model's (the paper's when training here).
    train_ids, test_ids
        The utterances scored as "train" and "test"; None: the corpus's splits (see
        :func:`choose_on_validation`, which scores part of the train split as "test").
    progress, cancel
        ``progress(fraction, message)``; ``cancel() -> bool``.

    Returns
    -------
    dict
        The sweep report (module docstring); ``pm[split][i][j]`` is for ``contexts[i]``,
        ``tops[j]``.
    """
    contexts = _check_levels(contexts, "contexts", 0, MAX_CONTEXT)
    tops = _check_levels(tops, "tops", 1, None)
    corpus = read_corpus(corpus_dir)
    report = progress or no_progress
    trained_here = model is None
    model = resolve_model(corpus_dir, model, params=params, cancel=cancel,
                          progress=lambda f, m: report(0.2 * f, m) if trained_here else None)
    settings = params if params is not None and not trained_here else model.settings
    start = 0.2 if trained_here else 0.0
    eigenvalues = np.asarray(model.pca.eigenvalues, dtype=float)
    train_ids = tuple(corpus.train_ids if train_ids is None else train_ids)
    test_ids = tuple(corpus.test_ids if test_ids is None else test_ids)
    jobs = [("train", u) for u in train_ids] + [("test", u) for u in test_ids]
    pools = {(label, c, n): CorrelationPool() for label in SPLITS for c in contexts for n in tops}
    for done, (split, uid) in enumerate(jobs):
        check_cancel(cancel)
        measured = load_measured(corpus, corpus.av_speaker, uid, model)
        audio = load_audio(measured.audio_path)
        lsf = lsf_features(audio, frame_times_s=measured.times_s).values
        for c in contexts:
            check_cancel(cancel)
            results = synthesize_tops(model, audio, measured.alignment, context=c, tops=tops,
                                      n_frames=measured.times_s.shape[0], lsf=lsf, params=settings)
            for n in tops:
                raw, smoothed = results[n]
                pools[(f"{split}_raw", c, n)].add(raw, measured.pcs, mask=measured.speech)
                pools[(f"{split}_smoothed", c, n)].add(smoothed, measured.pcs, mask=measured.speech)
        report(start + (1 - start) * (done + 1) / len(jobs), f"{corpus.av_speaker}/{uid}")
    pm = {label: [[json_number(performance_measure(pools[(label, c, n)].mean(), eigenvalues))
                   if pools[(label, c, n)].utterances else None
                   for n in tops] for c in contexts] for label in SPLITS}
    return {"format": FORMAT, "corpus": str(corpus.path), "contexts": list(contexts),
            "tops": list(tops), "n_pcs": int(eigenvalues.shape[0]),
            "knot_factor_m": settings.knot_factor_m,
            "utterances": {"train": len(train_ids), "test": len(test_ids)}, "pm": pm}


def choose_on_validation(corpus_dir: str | PathLike, *, contexts: Iterable[int] = (3,),
                         tops: Iterable[int] = (6, 12, 24, 48), validation_fraction: float = 0.25,
                         params: CodebookParams | None = None, progress: ProgressFn | None = None,
                         cancel: CancelFn | None = None) -> dict[str, Any]:
    """Choose C and N without the test split: train on the first part of the train split and
    score the last ``validation_fraction`` of it (sorted ids) with the sweep's machinery.

    ``params`` are the training and the other synthesis settings (None: the paper's).

    Returns
    -------
    dict
        ``{"context": C, "top_n": N, "pm_validation": PM, "sweep": the validation sweep report
        ("test" there is the validation part), "fit_ids": [...], "validation_ids": [...]}``;
        the best (C, N) by smoothed validation PM, ties to the smaller N and C.
    """
    ids = sorted(read_corpus(corpus_dir).train_ids)
    n_val = int(round(len(ids) * validation_fraction))
    if not 0 < n_val < len(ids):
        raise FacelabError(f"a validation fraction of {validation_fraction} of {len(ids)} train "
                           "utterances leaves nothing to fit or to validate", field="validation_fraction")
    fit, val = ids[:-n_val], ids[-n_val:]
    report = progress or no_progress
    model = train_model(corpus_dir, params=params, utterance_ids=fit, cancel=cancel,
                        progress=lambda f, m: report(0.3 * f, m))
    result = sweep(corpus_dir, contexts=contexts, tops=tops, model=model, train_ids=(), test_ids=val,
                   cancel=cancel, progress=lambda f, m: report(0.3 + 0.7 * f, m))
    table = np.array([[-np.inf if v is None else v for v in row] for row in result["pm"]["test_smoothed"]])
    i, j = np.unravel_index(int(np.argmax(table)), table.shape)
    return {"context": int(result["contexts"][i]), "top_n": int(result["tops"][j]),
            "pm_validation": float(table[i, j]), "sweep": result, "fit_ids": fit,
            "validation_ids": val}


def validate_sweep(obj: object, path: str | PathLike | None = None) -> None:
    """Check a sweep report's format and shape; raise :class:`FacelabError` naming ``path`` and
    the field if bad."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise FacelabError(f"is not a {FORMAT} report", path=path, field="format")
    _check_tables(obj, path)


def _check_tables(obj: dict[str, Any], path: str | PathLike | None) -> None:
    contexts, tops, pm = obj.get("contexts"), obj.get("tops"), obj.get("pm")
    if not isinstance(contexts, list):
        raise FacelabError(f"is {contexts!r}; expected a list of context levels", path=path,
                           field="contexts")
    if not isinstance(tops, list):
        raise FacelabError(f"is {tops!r}; expected a list of numbers N", path=path, field="tops")
    if not isinstance(pm, dict):
        raise FacelabError(f"is {pm!r}; expected an object of PM tables", path=path, field="pm")
    for label in SPLITS:
        table = pm.get(label)
        if not isinstance(table, list) or len(table) != len(contexts) or any(
                not isinstance(row, list) or len(row) != len(tops) for row in table):
            raise FacelabError(f"must be {len(contexts)} rows of {len(tops)} values", path=path,
                               field=f"pm.{label}")
        for row in table:
            for value in row:
                if value is not None and not (isinstance(value, (int, float)) and -1 - 1e-9 <= value <= 1 + 1e-9):
                    raise FacelabError(f"holds {value!r}; expected a correlation or null", path=path,
                                       field=f"pm.{label}")


def write_sweep(obj: dict[str, Any], path: str | PathLike) -> Path:
    """Validate and write a sweep report (``facelab-sweep/1`` JSON), atomically; return the path."""
    validate_sweep(obj, path)
    return write_json_document(path, KIND, obj)


def read_sweep(path: str | PathLike) -> dict[str, Any]:
    """Read and validate a sweep report written by :func:`write_sweep` (any ``facelab-sweep/1.x``).

    Raises
    ------
    FacelabError
        The file is missing, not UTF-8 JSON, of another kind or a newer major version, or a
        field is missing or malformed (named with the file).
    """
    report = read_json_document(path, KIND, what="sweep report")
    _check_tables(report, path)
    return report


def best_top(obj: dict, *, split: str = "test_smoothed") -> list[tuple[int, int, float]]:
    """Per context level the N with the highest PM: [(C, N, PM)]."""
    out = []
    for c, row in zip(obj["contexts"], obj["pm"][split]):
        values = [-np.inf if v is None else v for v in row]
        j = int(np.argmax(values))
        out.append((c, obj["tops"][j], row[j]))
    return out
