"""The paper's Figure 9: PM against the number N of top context-phones, per context level C.

Consumes a corpus folder (FORMATS.md §6); trains one model on its train split (the codebook
keeps four phones of context on each side of every entry, so one codebook serves every
context level 0–4 and only the eq. 3 scores depend on C), synthesizes every train and test
utterance of the audio-visual speaker for each (C, N) and produces the sweep report::

    {"format": "facelab-sweep/1", "corpus": ..., "contexts": [C...], "tops": [N...],
     "n_pcs": K, "utterances": {"train": n, "test": n},
     "pm": {"train_raw": [[PM per N] per C], "train_smoothed": ..., "test_raw": ...,
            "test_smoothed": ...}}

PM is the paper's eq. 10, correlations per utterance over speech frames averaged with frame
weights, exactly as in :mod:`pipeline.evaluation.report`. Each utterance's audio, LSFs and measured
PCs are read once; for each C the context scores are computed once per phone and for each N
only the γ search and the weighted sums are redone (:func:`synthesize_tops`).
"""
from __future__ import annotations

import json
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.codebook.context_codebook import SILENCE_INDEX, alignment_arrays, context_windows, phone_indices
from pipeline.codebook.model import train_model
from pipeline.codebook.smoothing import smooth_pcs
from pipeline.codebook.synthesis import (
    GAMMAS,
    W_DEFAULT,
    context_scores,
    frame_phones,
    perceptual_weights,
    top_entries,
    weighted_distances,
)
from pipeline.core.atomic import write_text_atomic
from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError, check_cancel
from pipeline.evaluation.metrics import SPLITS, CorrelationPool, json_number, performance_measure
from pipeline.evaluation.report import load_measured, resolve_model
from pipeline.formats.corpus import read_corpus
from pipeline.speech.lsf import lsf_features

FORMAT = "facelab-sweep/1"


def _check_levels(values, name: str, low: int, high: int | None) -> tuple[int, ...]:
    out = tuple(values)
    bad = [v for v in out if isinstance(v, bool) or not isinstance(v, (int, np.integer))
           or v < low or (high is not None and v > high)]
    if not out or bad:
        limit = f"{low}–{high}" if high is not None else f"≥ {low}"
        raise FacelabError(f"{name} are {list(out)!r}; expected whole numbers {limit}", field=name)
    return tuple(int(v) for v in out)


def synthesize_tops(model, audio, alignment, *, context: int, tops, n_frames: int,
                    lsf: np.ndarray | None = None, knot_factor_m: int | None = None) -> dict:
    """Synthesized PCs of one utterance for several N at one context level (eq. 3–8, 3.6).

    The same computation as :func:`pipeline.codebook.synthesis.synthesize_utterance` (and equal to it),
    shared across N: the eq. 3 scores and the ranking are computed once per phone, the eq. 4
    distances once per frame to the acoustic vectors of the best ``max(tops)`` entries; for
    each N only the γ search (eq. 6–7) over the first N entries' vectors and the weighted sum
    (eq. 8) are redone.

    Parameters
    ----------
    audio : Audio; alignment : Alignment
    context : int; tops : iterable of int
    n_frames : output frames k / fps
    lsf : (n_frames, P), optional
        The utterance's LSFs at the frames, if already computed.
    knot_factor_m : smoothing knot spacing m, frames; None: the model's.

    Returns
    -------
    dict
        ``{N: (pcs_raw (T, K), pcs_smoothed (T, K))}``.
    """

    tops = tuple(tops)
    params, cb, fps = model.params, model.codebook, float(model.fps)
    times = np.arange(n_frames) / fps
    labels, _, _ = alignment_arrays(alignment)
    phones = phone_indices(labels, where="alignment")
    owner = frame_phones(alignment, times)
    if lsf is None:
        lsf = lsf_features(audio, frame_times_s=times).values
    used = np.unique(owner)
    scores = context_scores(context_windows(phones)[used], cb.contexts, model.similarity,
                            context=context, w=float(params.get("w", W_DEFAULT)))
    best = top_entries(scores, max(tops))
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
            weights = _gamma_weights(lsf[frames], cb.audio_lsf[rows[:a]], d_all[:, :a], h, GAMMAS)
            pcs[n][frames] = weights @ visual[:a]
    speech = phones[owner] != SILENCE_INDEX
    m = params["knot_factor_m"] if knot_factor_m is None else knot_factor_m
    transition = float(params.get("transition_s", 0.2))
    return {n: (pcs[n], smooth_pcs(pcs[n], speech, fps=fps, knot_factor_m=m, transition_s=transition))
            for n in tops}


def _gamma_weights(lsf, candidates, d, h, gammas) -> np.ndarray:
    """Eq. 6–7 with the incremental γ search, from precomputed distances ``d`` (F, A)."""
    d = d - d.min(axis=1, keepdims=True)
    v = np.exp(-gammas[None, :, None] * d[:, None, :])
    v /= v.sum(axis=2, keepdims=True)
    error = np.einsum("fgp,fp->fg", np.abs(v @ candidates - lsf[:, None, :]), h)
    return v[np.arange(lsf.shape[0]), np.argmin(error, axis=1)]


def sweep(corpus_dir: str | PathLike, *, contexts=(0, 1, 2, 3, 4), tops=range(1, 13), model=None,
          speakers: str = "all", n_pcs: int = 20, knot_factor_m: int | None = None,
          train_ids=None, test_ids=None, progress=None, cancel=None) -> dict:
    """PM against N for each context level C, train and test, raw and smoothed (Figure 9).

    Parameters
    ----------
    corpus_dir
        A corpus folder with the AV speaker's ``.c3d`` and TextGrids.
    contexts, tops
        Context levels C (0–4) and numbers N (≥ 1) of most similar context-phones.
    model
        A ``TrainedModel`` or model path; None trains one on the train split (``speakers``,
        ``n_pcs``).
    knot_factor_m
        Knot spacing m (frames) of the smoothing; None: the model's (the paper's 3).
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

    contexts = _check_levels(contexts, "contexts", 0, 4)
    tops = _check_levels(tops, "tops", 1, None)
    corpus = read_corpus(corpus_dir)
    report = progress or (lambda fraction, message="": None)
    trained_here = model is None
    model = resolve_model(corpus_dir, model, context=max(contexts), top_n=max(tops), n_pcs=n_pcs,
                          speakers=speakers, cancel=cancel,
                          progress=lambda f, m="": report(0.2 * f, m) if trained_here else None)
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
                                      n_frames=measured.times_s.shape[0], lsf=lsf,
                                      knot_factor_m=knot_factor_m)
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
            "knot_factor_m": int(model.params["knot_factor_m"] if knot_factor_m is None
                                 else knot_factor_m),
            "utterances": {"train": len(train_ids), "test": len(test_ids)}, "pm": pm}


def choose_on_validation(corpus_dir: str | PathLike, *, contexts=(3,), tops=(6, 12, 24, 48),
                         validation_fraction: float = 0.25, speakers: str = "all",
                         n_pcs: int = 20, progress=None, cancel=None) -> dict:
    """Choose C and N without the test split: train on the first part of the train split and
    score the last ``validation_fraction`` of it (sorted ids) with the sweep's machinery.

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
    report = progress or (lambda fraction, message="": None)
    model = train_model(corpus_dir, utterance_ids=fit, speakers=speakers, n_pcs=n_pcs, cancel=cancel,
                        progress=lambda f, m="": report(0.3 * f, m))
    result = sweep(corpus_dir, contexts=contexts, tops=tops, model=model, train_ids=(), test_ids=val,
                   cancel=cancel, progress=lambda f, m="": report(0.3 + 0.7 * f, m))
    table = np.array([[-np.inf if v is None else v for v in row] for row in result["pm"]["test_smoothed"]])
    i, j = np.unravel_index(int(np.argmax(table)), table.shape)
    return {"context": int(result["contexts"][i]), "top_n": int(result["tops"][j]),
            "pm_validation": float(table[i, j]), "sweep": result, "fit_ids": fit,
            "validation_ids": val}


def validate_sweep(obj: object, path=None) -> None:
    """Check a sweep report's shape; raise :class:`FacelabError` if bad."""
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise FacelabError(f"is not a {FORMAT} report", path=path, field="format")
    contexts, tops = obj.get("contexts"), obj.get("tops")
    if not isinstance(contexts, list) or not isinstance(tops, list):
        raise FacelabError("needs lists 'contexts' and 'tops'", path=path)
    for label in SPLITS:
        table = obj.get("pm", {}).get(label)
        if not isinstance(table, list) or len(table) != len(contexts) or any(
                not isinstance(row, list) or len(row) != len(tops) for row in table):
            raise FacelabError(f"must be {len(contexts)} rows of {len(tops)} values", path=path,
                               field=f"pm.{label}")
        for row in table:
            for value in row:
                if value is not None and not (isinstance(value, (int, float)) and -1 - 1e-9 <= value <= 1 + 1e-9):
                    raise FacelabError(f"holds {value!r}; expected a correlation or null", path=path,
                                       field=f"pm.{label}")


def write_sweep(obj: dict, path: str | PathLike) -> None:
    """Validate and write a sweep report as UTF-8 JSON, atomically."""
    validate_sweep(obj, path)
    write_text_atomic(Path(path), json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False) + "\n")


def best_top(obj: dict, *, split: str = "test_smoothed") -> list[tuple[int, int, float]]:
    """Per context level the N with the highest PM: [(C, N, PM)]."""
    out = []
    for c, row in zip(obj["contexts"], obj["pm"][split]):
        values = [-np.inf if v is None else v for v in row]
        j = int(np.argmax(values))
        out.append((c, obj["tops"][j], row[j]))
    return out
