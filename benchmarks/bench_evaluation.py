"""Benchmark ``facelab evaluate`` and the Figure 9 sweep (pipeline/evaluation/report.py, pipeline/evaluation/sweep.py).

Runs on an existing demo corpus (a built and aligned demo study's ``corpus/``): the folder in
``FACELAB_EVAL_CORPUS``, else the paper-sized bench study's corpus (``.bench/paper200/corpus``),
else the 60-sentence one's (``.bench/demo60/corpus``), where they exist; without one it reports
nothing. The accuracy targets are the paper-sized study's: on a smaller corpus the rows are
reported without them. Measures the evaluation (training included) and the full sweep (C 0–4 × N 1–12; with
``--quick`` C 3 × N 1, 6, 12), and extrapolates the sweep linearly in utterances to the
paper-sized 200-utterance corpus (target: under 10 minutes). Also reports the test PM
(smoothed) and its margin over the per-phone baseline (targets ≥ 0.80 and ≥ 0.05).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from benchmarks import common
from benchmarks.common import Row

PAPER_UTTERANCES = 200


def _corpus() -> Path | None:
    from pipeline.formats.corpus import MANIFEST
    from pipeline.study.layout import StudyLayout

    for candidate in (os.environ.get("FACELAB_EVAL_CORPUS"),
                      str(StudyLayout(common.paper_study()).corpus_dir),
                      str(StudyLayout(common.bench_study()).corpus_dir)):
        if candidate and (Path(candidate) / MANIFEST).is_file():
            return Path(candidate)
    return None


def run(quick: bool) -> list[Row]:
    from pipeline.codebook.model import train_model
    from pipeline.evaluation.report import evaluate_corpus
    from pipeline.evaluation.sweep import sweep

    corpus = _corpus()
    if corpus is None:
        return []
    started = time.perf_counter()
    report = evaluate_corpus(corpus)
    evaluate_s = time.perf_counter() - started
    n_utt = report["utterances"]["train"] + report["utterances"]["test"]
    model = train_model(corpus)
    contexts, tops = ((3,), (1, 6, 12)) if quick else ((0, 1, 2, 3, 4), tuple(range(1, 13)))
    started = time.perf_counter()
    sweep(corpus, contexts=contexts, tops=tops, model=model)
    sweep_s = time.perf_counter() - started
    full = sweep_s * (5 * 12) / (len(contexts) * len(tops)) * PAPER_UTTERANCES / n_utt
    pm = report["pm"]["test_smoothed"]
    margin = pm - report["baselines"]["phone_mean"]["test_smoothed"]
    paper = n_utt >= PAPER_UTTERANCES
    return [
        Row(f"evaluate incl. training ({n_utt} utterances)", evaluate_s, "s"),
        Row(f"sweep {len(contexts)}x{len(tops)} ({n_utt} utterances)", sweep_s, "s"),
        Row("full sweep extrapolated to 200 utterances", full, "s", "< 600", full < 600),
        Row(f"test PM smoothed (C3, N6; {n_utt} utterances)", pm, "", ">= 0.80" if paper else "",
            pm >= 0.80 if paper else None),
        Row(f"test PM margin over phone mean (smoothed; {n_utt} utterances)", margin, "",
            ">= 0.05" if paper else "", margin >= 0.05 if paper else None),
    ]
