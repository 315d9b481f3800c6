"""Codebook training, synthesis and Figure 9 sweep speed (the Codebook issue: training a
paper-sized corpus under 60 s, alignment excluded; synthesis ≥ 100× real time with the γ
search; the whole Figure 9 sweep, contexts 0–4 × N 1–12, under 10 minutes).

Corpus, first found: ``$FACELAB_BENCH_CORPUS`` (a corpus folder), the corpus of the study at
``$FACELAB_BENCH_PAPER`` (default .bench/paper200, made by ``facelab demo --out .bench/paper200
--utterances 200 --voices 3 --seed 8``), or a synthetic corpus (tests/fixtures/av_corpus.make_corpus).
Training is timed on the corpus as it is (best of ``repeats``); when the corpus has fewer than
150 training utterances it is also extrapolated to 150 in proportion to the speaker-utterances
read. The sweep is timed on the full grid only when not ``quick`` (quick: contexts 0 and 3,
N 1–12, scaled to five contexts).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks import common
from benchmarks.common import Row


def _corpus(quick: bool) -> Path:
    from pipeline.formats.corpus import MANIFEST
    from pipeline.study.layout import StudyLayout

    candidates = [os.environ.get("FACELAB_BENCH_CORPUS")]
    candidates.append(str(StudyLayout(common.paper_study()).corpus_dir))
    for candidate in filter(None, candidates):
        corpus = Path(candidate)
        if (corpus / MANIFEST).is_file() and any(corpus.glob("*/u001.TextGrid")):
            return corpus
    from tests.fixtures.av_corpus import make_corpus

    return make_corpus(Path(tempfile.mkdtemp(prefix="bench-codebook-")) / "corpus",
                       n_utts=12 if quick else 40, n_speakers=4)


def _best(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        started = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - started)
    return best, out


def run(quick: bool) -> list[Row]:
    from pipeline.codebook.model import train_model
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.core.audio import load_audio
    from pipeline.evaluation.sweep import sweep
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.textgrid import read_textgrid

    corpus_dir = _corpus(quick)
    corpus = read_corpus(corpus_dir)
    repeats = 1 if quick else 2
    train_s, model = _best(lambda: train_model(corpus_dir), repeats)
    n_train = len(model.record.utterances)
    rows = [Row(f"codebook: train ({n_train} utt × {len(model.codebook.speakers)} voices)", train_s,
                "s", "< 60" if n_train >= 150 else "", train_s < 60 if n_train >= 150 else None)]
    if n_train < 150:
        paper = train_s * 150 / n_train
        rows.append(Row("codebook: train, extrapolated to 150 utt", paper, "s", "< 60", paper < 60))
    rows.append(Row("codebook: entries", model.codebook.n_entries, "entries"))
    inputs = []
    for uid in corpus.test_ids[: 5 if quick else None]:
        paths = corpus.utterance_paths(corpus.av_speaker, uid)
        inputs.append((load_audio(paths.wav), read_textgrid(paths.textgrid)))
    audio_s = sum(a.duration_s for a, _ in inputs)
    synth_s, _ = _best(lambda: [synthesize_utterance(model, a, al) for a, al in inputs], repeats + 1)
    rows.append(Row("codebook: synthesis speed (N=6, C=3)", audio_s / synth_s, "× real time", "≥ 100",
                    audio_s / synth_s >= 100))
    contexts = (0, 3) if quick else (0, 1, 2, 3, 4)
    sweep_s, _ = _best(lambda: sweep(corpus_dir, contexts=contexts, tops=range(1, 13), model=model), 1)
    full = sweep_s * 5 / len(contexts)
    rows.append(Row(f"codebook: Figure 9 sweep, C 0–4 × N 1–12 ({n_train + len(corpus.test_ids)} utt"
                    f"{', scaled from 2 contexts' if quick else ''})", full, "s", "< 600", full < 600))
    return rows
