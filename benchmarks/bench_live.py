"""Live pipeline (issue 9): PM with recognised phones vs aligned phones, streaming speed, and
the loopback latency from a bilabial release to the lip opening on the face.

Uses the demo study at ``$FACELAB_BENCH_STUDY`` (default .bench/demo60, made by
``facelab demo --utterances 60 --voices 3 --seed 8``) when it holds a trained model
(``results/model/codebook``) and an aligner (``results/model/aligner``); otherwise it builds a
small demo study (6 sentences) and trains both on it (minutes).

What is measured:

* PM (eq. 10, :mod:`pipeline.evaluation.report`) on the corpus's test split of the audio-visual speaker,
  over the speech frames of the *aligned* TextGrid for every variant, of synthesis with the
  aligned phones (the paper's setting), with phones recognised offline (phone loop + bigram of
  the train split's TextGrids, B-spline smoothing) and streaming (:class:`LiveSynthesizer` with
  its defaults: 10 ms look-ahead, running CMN with the bigram's prior, causal smoothing);
* streaming speed: seconds of audio per second of wall-clock, one process, 10 ms blocks;
* loopback latency: each test recording is played through ``VirtualInput(realtime=False)`` into a
  ``LiveSynthesizer``. For every bilabial (/p/ /b/ /m/) followed by a vowel in the aligned
  TextGrid the acoustic onset is the vowel's start. The lip opening (distance of the upper and
  lower mid-lip markers) of the emitted frames is followed from the last frame before the onset;
  the first frame whose opening has risen by a quarter of the rise to its maximum in the
  next 200 ms counts as "the face moved". Its emission time is the input-clock time of the
  last sample consumed when it was emitted plus the compute time of that push; the latency is
  that minus the onset (median and 90th percentile over releases), at the live default
  look-ahead (10 ms) and at the recogniser's 50 ms. The lip opening is followed from the
  synthesized closure (the smallest opening within 100 ms before the onset), so a face that
  opens before the acoustic onset counts from then. Not included: audio driver buffering and
  the display (the GUI's render time).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from benchmarks import common
from benchmarks.common import Row

BILABIALS = frozenset({"p", "b", "m"})
#: Look-aheads at which the loopback latency is measured (the live default first).
LOOKAHEADS_S = (0.01, 0.05)


def _study(quick: bool) -> Path:
    study = common.bench_study()
    if (study / "results" / "model" / "codebook.json").is_file() and \
            (study / "results" / "model" / "aligner.json").is_file():
        return study
    import tempfile

    from pipeline.demo.build import build_demo
    from pipeline.study.workflow import run_all_stages

    study = Path(tempfile.mkdtemp(prefix="bench-live-")) / "study"
    build_demo(study, utterances=6 if quick else 20, voices=1, seed=11)
    run_all_stages(study)
    return study


def _pool_pm(pool, eigenvalues) -> float:
    from pipeline.evaluation.metrics import performance_measure
    return performance_measure(pool.mean(), eigenvalues)


def pm_comparison(corpus_dir, model, hmm, *, bigram=None, ids=None, streaming: bool = True,
                  live_options: dict | None = None) -> dict[str, float]:
    """PM of aligned / recognised-offline / streaming synthesis, raw and smoothed, on ``ids``
    (default the test split) of the corpus's audio-visual speaker."""
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.evaluation.metrics import CorrelationPool
    from pipeline.evaluation.report import load_measured
    from pipeline.formats.corpus import read_corpus
    from pipeline.live.streaming import frames_to_arrays, synthesize_streaming, synthesize_transcript_free

    corpus = read_corpus(corpus_dir)
    kinds = ["aligned", "recognised"] + (["streaming"] if streaming else [])
    pools = {(k, s): CorrelationPool() for k in kinds for s in ("raw", "smoothed")}
    for uid in corpus.test_ids if ids is None else ids:
        m = load_measured(corpus, corpus.av_speaker, uid, model)
        n = m.times_s.shape[0]
        ref = synthesize_utterance(model, m.audio_path, m.alignment, n_frames=n)
        rec = synthesize_transcript_free(model, hmm, m.audio_path, bigram=bigram, n_frames=n)
        outputs = {"aligned": (ref.pcs_raw, ref.pcs_smoothed),
                   "recognised": (rec.pcs_raw, rec.pcs_smoothed)}
        if streaming:
            arr = frames_to_arrays(synthesize_streaming(model, hmm, m.audio_path, bigram=bigram,
                                                        **(live_options or {})))
            fps = float((live_options or {}).get("fps") or model.fps)
            pick = np.minimum(np.round(m.times_s * fps).astype(int), arr["pcs"].shape[0] - 1)
            outputs["streaming"] = (arr["pcs"][pick], arr["pcs_smoothed"][pick])
        for kind, (raw, smooth) in outputs.items():
            pools[(kind, "raw")].add(raw, m.pcs, mask=m.speech)
            pools[(kind, "smoothed")].add(smooth, m.pcs, mask=m.speech)
    e = np.asarray(model.pca.eigenvalues, dtype=float)
    return {f"{k}_{s}": _pool_pm(pool, e) for (k, s), pool in pools.items()}


def streaming_speed(model, hmm, audio_paths, *, bigram=None, repeats: int = 3) -> tuple[float, float]:
    """Best of ``repeats``: seconds of audio synthesized per second of (wall-clock, CPU) time,
    10 ms blocks. The CPU figure (this process's CPU time, all its threads) is the one that
    means "on one core" on a machine shared with other work."""
    from pipeline.core.audio import load_audio
    from pipeline.live.streaming import synthesize_streaming

    audios = [load_audio(p) for p in audio_paths]
    total = sum(a.duration_s for a in audios)
    wall = cpu = np.inf
    for _ in range(repeats):
        started, started_cpu = time.perf_counter(), time.process_time()
        for a in audios:
            synthesize_streaming(model, hmm, a, bigram=bigram)
        wall = min(wall, time.perf_counter() - started)
        cpu = min(cpu, time.process_time() - started_cpu)
    return total / wall, total / cpu


def lip_opening(model, layout, positions_mm: np.ndarray) -> np.ndarray:
    """(T,) distance between the upper (8.1) and lower (8.2) mid-lip markers, mm."""
    names = tuple(model.layout_names)
    upper, lower = layout.by_fdp("8.1").name, layout.by_fdp("8.2").name
    return np.linalg.norm(positions_mm[:, names.index(upper)] - positions_mm[:, names.index(lower)],
                          axis=1)


def loopback_releases(model, hmm, wav_path, alignment, *, bigram=None, layout=None,
                      lookahead_s: float = 0.01, fps: float | None = None,
                      rise_fraction: float = 0.25, window_s: float = 0.2) -> list[float]:
    """Latencies (s) from each bilabial release's acoustic onset to the emission of the first
    frame whose lip opening rose (module docstring), for one recording."""
    from pipeline.formats.phoneset import VOWELS
    from pipeline.live.session import VirtualInput
    from pipeline.live.streaming import LiveSynthesizer

    synth = LiveSynthesizer(model, hmm, bigram=bigram, layout=layout, lookahead_s=lookahead_s,
                            fps=fps)
    layout = synth.layout
    emitted: list[tuple[float, np.ndarray, float]] = []      # (time_s, positions, emitted_at_s)

    def on_block(block):
        started = time.perf_counter()
        frames = synth.push(block)
        clock = synth.samples_pushed / synth.rate_hz + time.perf_counter() - started
        emitted.extend((f.time_s, f.positions_mm, clock) for f in frames)

    VirtualInput(wav_path, realtime=False, block_s=0.01, callback=on_block).run()
    on_block(np.zeros(0))
    frames = synth.flush()
    emitted.extend((f.time_s, f.positions_mm, synth.samples_pushed / synth.rate_hz) for f in frames)
    times = np.array([e[0] for e in emitted])
    opening = lip_opening(model, layout, np.stack([e[1] for e in emitted]))
    at = np.array([e[2] for e in emitted])
    latencies = []
    for a, b in zip(alignment.phones, alignment.phones[1:]):
        if a.label not in BILABIALS or b.label not in VOWELS:
            continue
        onset = b.start_s
        closure = np.flatnonzero((times >= max(a.start_s, onset - 0.1)) & (times <= onset))
        after = np.flatnonzero((times > onset) & (times <= onset + window_s))
        if not closure.size or not after.size:
            continue
        low = closure[np.argmin(opening[closure])]              # the closure, as synthesized
        base, peak = opening[low], opening[after].max()
        if peak - base < 0.5:                                 # no visible opening (< 0.5 mm)
            continue
        later = np.arange(low + 1, after[-1] + 1)
        risen = later[opening[later] >= base + rise_fraction * (peak - base)]
        latencies.append(float(at[risen[0]] - onset))
    return latencies


def run(quick: bool) -> list[Row]:
    from pipeline.codebook.model import load_model
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.speech.hmm import load_hmm
    from pipeline.speech.phone_recognition import train_bigram

    study = _study(quick)
    corpus_dir = study / "corpus"
    model = load_model(study / "results" / "model" / "codebook")
    hmm = load_hmm(study / "results" / "model" / "aligner")
    bigram = train_bigram(corpus_dir, features=hmm.features)
    corpus = read_corpus(corpus_dir)
    ids = corpus.test_ids[:4] if quick else corpus.test_ids
    pm = pm_comparison(corpus_dir, model, hmm, bigram=bigram, ids=ids)
    rows = [Row(f"live: PM test {k.replace('_', ' ')}", v, "PM",
                "≥ 0.75" if k == "recognised_smoothed" else "",
                bool(v >= 0.75) if k == "recognised_smoothed" else None) for k, v in pm.items()]
    paths = [corpus.utterance_paths(corpus.av_speaker, u).wav for u in ids]
    wall, cpu = streaming_speed(model, hmm, paths, bigram=bigram, repeats=2 if quick else 3)
    rows += [Row("live: streaming synthesis speed (CPU time, one process)", cpu, "× real time",
                 "≥ 10", bool(cpu >= 10)),
             Row("live: streaming synthesis speed (wall clock, shared machine)", wall,
                 "× real time")]
    for lookahead in LOOKAHEADS_S:
        latencies = []
        for u in ids:
            p = corpus.utterance_paths(corpus.av_speaker, u)
            latencies += loopback_releases(model, hmm, p.wav, read_textgrid(p.textgrid),
                                           bigram=bigram, lookahead_s=lookahead)
        if not latencies:
            continue
        med, p90 = np.median(latencies) * 1000, np.percentile(latencies, 90) * 1000
        ms = f"{1000 * lookahead:.0f} ms look-ahead"
        rows += [Row(f"live: loopback latency ({ms}), median of {len(latencies)} bilabial "
                     f"releases", med, "ms", "≤ 100", bool(med <= 100)),
                 Row(f"live: loopback latency ({ms}), 90th percentile", p90, "ms")]
    return rows
