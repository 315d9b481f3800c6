"""Codebook training and synthesis speed (the Codebook issue: training a paper-sized corpus
under 60 s, alignment excluded; synthesis ≥ 100× real time with the γ search).

Uses the demo study at ``$FACELAB_BENCH_STUDY`` (default /tmp/cb1, made by
``facelab demo --out /tmp/cb1 --utterances 60 --voices 3 --seed 8``) when its corpus is aligned;
otherwise a synthetic corpus (tests/test_model.make_corpus). Training time is extrapolated to
150 training utterances × 17 speakers in proportion to the speaker-utterances read.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.common import Row


def _corpus(quick: bool) -> Path:
    study = Path(os.environ.get("FACELAB_BENCH_STUDY", "/tmp/cb1"))
    corpus = study / "corpus"
    if (corpus / "corpus.toml").is_file() and any(corpus.glob("*/u001.TextGrid")):
        return corpus
    from tests.test_model import make_corpus

    return make_corpus(Path(tempfile.mkdtemp(prefix="bench-codebook-")) / "corpus",
                       n_utts=12 if quick else 40, n_speakers=4)


def run(quick: bool) -> list[Row]:
    from pipeline.audio import load_audio
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.model import synthesize_utterance, train_model

    corpus_dir = _corpus(quick)
    corpus = read_corpus(corpus_dir)
    started = time.perf_counter()
    model = train_model(corpus_dir)
    train_s = time.perf_counter() - started
    n_read = len(model.params["utterances"]) * len(model.codebook.speakers)
    paper = train_s * (150 * 17) / n_read
    audio_s = synth_s = 0.0
    for uid in corpus.test_ids[: 5 if quick else None]:
        paths = corpus.utterance_paths(corpus.av_speaker, uid)
        audio, alignment = load_audio(paths.wav), read_textgrid(paths.textgrid)
        started = time.perf_counter()
        synthesize_utterance(model, audio, alignment)
        synth_s += time.perf_counter() - started
        audio_s += audio.duration_s
    return [Row("codebook: train (measured corpus)", train_s, "s"),
            Row("codebook: train, extrapolated to 150 utt × 17 voices", paper, "s", "< 60",
                paper < 60),
            Row("codebook: entries", model.codebook.n_entries, "entries"),
            Row("codebook: synthesis speed", audio_s / synth_s, "× real time", "≥ 100",
                audio_s / synth_s >= 100)]
