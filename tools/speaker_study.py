"""Multi- against single-speaker codebook on held-out voices (the Codebook issue's speaker test).

    .venv/bin/python -m tools.speaker_study --seeds 1,2,3 --utterances 200 --voices 3 \\
        --work /tmp/speakers --json /tmp/speakers/speaker_study.json
    .venv/bin/python -m tools.speaker_study --corpus /tmp/final60/corpus --json out.json

Consumes demo studies built from seeds (or existing corpora whose audio-only speakers have
visual truth ``.c3d``, see :func:`pipeline.study.workflow.add_visual_truth`); produces a table on
stdout and a JSON report (``facelab-speaker-study/1``). For every corpus and every audio-only
voice V with visual truth ("held out"):

* a **multi-speaker** codebook is trained on the train split with the audio-visual speaker and
  every other audio-only voice except V (``CodebookParams(speakers=[…])``);
* a **single-speaker** codebook with the audio-visual speaker alone (``speakers="av"``);
* both synthesize V's test utterances from V's own audio and alignment; PM (eq. 10, smoothed
  and raw, on the model's PCA, identical for both models) is measured against V's visual truth.

Shortcut (``--seeds``): each seed builds a *truth corpus* instead of running ``facelab demo``
and its stages: the same sentences, voices, prosody and facial motion as
``facelab demo --seed S`` (the same random draws in the same order), but no video is rendered
and nothing is tracked or aligned; the audio-visual speaker's trajectories are the demo's
head-frame truth (no tracking noise) and every alignment is the speech engine's true phone
timing. The output says so. This saves the rendering, tracking and alignment CPU time (tens of
minutes per seed on a 2-core machine); the comparison is between two codebooks on the same
data, which the shortcut does not favour either way.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

FORMAT = "facelab-speaker-study/1"
SHORTCUT = ("truth corpus: demo truth trajectories instead of tracking, true phone timings "
            "instead of forced alignment, no video rendered")


# ----------------------------------------------------------------------------- truth corpus
def build_truth_corpus(out: str | Path, *, utterances: int = 200, voices: int = 3, seed: int = 0,
                       progress=None, cancel=None) -> Path:
    """Write a corpus (FORMATS.md §6) of demo truth for ``seed``, without video; return it.

    Mirrors :func:`pipeline.demo.build._build_into`'s random draws (sentences, voices, prosody,
    takes, facial motion) so the data equal what ``facelab demo --seed`` simulates, when both
    run in a fresh process (:func:`build_in_fresh_process`). The
    audio-visual speaker's ``.wav`` is cut from the take's microphone signal at the utterance
    (as ``facelab corpus`` cuts it), its ``.c3d`` is the head-frame truth, ``neutral.c3d`` the
    layout's neutral face; every ``.TextGrid`` is the true phone timing; the audio-only voices'
    ``.c3d`` are their visual truth (used only as evaluation truth).
    """
    import shutil

    import soundfile as sf

    from pipeline.core.atomic import atomic_folder, atomic_path, write_text_atomic
    from pipeline.core.errors import FacelabError, check_cancel
    from pipeline.demo import takes as take_sim
    from pipeline.demo.build import AV_SPEAKER, UTTERANCES_PER_TAKE, draw_prosody
    from pipeline.demo.lab_config import DEFAULT_OCCLUDERS
    from pipeline.demo.rig import true_rig
    from pipeline.demo.truth import truth_alignment
    from pipeline.demo.voices import other_voices
    from pipeline.formats.corpus import default_split, write_corpus_manifest, write_split
    from pipeline.formats.markers import read_markers
    from pipeline.formats.textgrid import write_textgrid
    from pipeline.formats.trajectories import Trajectories, write_c3d
    from pipeline.speech.espeak import synthesize
    from pipeline.speech.sentences import load_sentences
    from resources import resource_path

    report = progress or (lambda f, m="": None)
    out = Path(out).resolve()
    if out.exists() and any(out.iterdir()):
        raise FacelabError("the folder exists and is not empty", path=out)
    rng = np.random.default_rng(seed)
    sentences = load_sentences()
    if not 1 <= utterances <= len(sentences):
        raise FacelabError(f"utterances must be 1–{len(sentences)}, got {utterances}",
                           field="utterances")
    texts = [sentences[i] for i in sorted(rng.permutation(len(sentences))[:utterances])]
    uids = [f"u{k + 1:03d}" for k in range(utterances)]
    layout = read_markers(resource_path("markers.toml"))
    spoken = other_voices(voices, rng)
    calibration = true_rig(np.random.default_rng([seed, 1]))

    def wav(path: Path, audio: np.ndarray, rate: int) -> None:
        with atomic_path(path) as tmp:
            sf.write(str(tmp), np.asarray(audio, dtype=np.float32), rate, subtype="PCM_16")

    def utterance(folder: Path, uid: str, text: str, audio, rate, speech, positions) -> None:
        wav(folder / f"{uid}.wav", audio, rate)
        write_text_atomic(folder / f"{uid}.txt", text + "\n")
        duration = len(audio) / rate
        write_textgrid(truth_alignment(speech.phones, speech.words, duration), folder / f"{uid}.TextGrid")
        write_c3d(Trajectories(layout.names, positions, 30.0), folder / f"{uid}.c3d")

    with atomic_folder(out) as work:
        av_specs = [draw_prosody(u, t, rng) for u, t in zip(uids, texts)]
        av_speech = []
        for k, spec in enumerate(av_specs):
            check_cancel(cancel)
            av_speech.append(synthesize(spec.words, AV_SPEAKER, emphasis=spec.emphasis,
                                        rate_factor=spec.rate_factor))
            report(0.4 * (k + 1) / len(av_specs), f"voice {AV_SPEAKER.name}")
        plans = take_sim.plan_takes(av_specs, av_speech, per_take=UTTERANCES_PER_TAKE,
                                    rng=np.random.default_rng([seed, 3]))
        style = take_sim.av_style(seed)
        av_dir = work / AV_SPEAKER.name
        for i, plan in enumerate(plans):
            check_cancel(cancel)
            job = take_sim.simulate_take(plan, layout=layout, style=style,
                                         occluders=DEFAULT_OCCLUDERS if i == 1 else (),
                                         rng=np.random.default_rng([seed, 4, i]),
                                         calibration=calibration)
            for u in plan.utterances:
                a = int(round(u.start_s * plan.sample_rate))
                b = int(round(u.end_s * plan.sample_rate))
                n = int(np.ceil((b - a) / plan.sample_rate * 30.0))
                utterance(av_dir, u.spec.uid, u.spec.text, plan.audio[a:b], plan.sample_rate,
                          u.speech, job.markers_head_mm[u.start_frame:u.start_frame + n])
        write_c3d(Trajectories(layout.names, layout.neutral_mm[None], 30.0), av_dir / "neutral.c3d")
        for v, voice in enumerate(spoken):
            vrng = np.random.default_rng([seed, 5, v])
            for spec in av_specs:
                check_cancel(cancel)
                mine = draw_prosody(spec.uid, spec.text, vrng)
                speech = synthesize(mine.words, voice, emphasis=mine.emphasis,
                                    rate_factor=mine.rate_factor)
                motion = take_sim.simulate_utterance(speech, mine, layout=layout, style=style,
                                                     rng=vrng)
                utterance(work / voice.name, spec.uid, spec.text, speech.audio, speech.sample_rate,
                          speech, layout.neutral_mm[None] + motion.displacement_mm)
            report(0.4 + 0.6 * (v + 1) / max(len(spoken), 1), f"voice {voice.name}")
        shutil.copyfile(resource_path("markers.toml"), work / "markers.toml")
        write_corpus_manifest(work, av_speaker=AV_SPEAKER.name, fps=30.0, markers="markers.toml")
        train, test = default_split(uids)
        write_split(work, train_ids=train, test_ids=test)
    return out


def build_in_fresh_process(out: str | Path, *, utterances: int, voices: int, seed: int) -> Path:
    """:func:`build_truth_corpus` in a new Python process.

    The speech engine keeps state between syntheses in one process (seen: the same seed built
    twice in one process gives different audio and timings), so only a build in a fresh process
    reproduces what a fresh ``facelab demo --seed`` synthesizes."""
    import subprocess

    code = ("import sys; from tools.speaker_study import build_truth_corpus; "
            f"build_truth_corpus({str(out)!r}, utterances={int(utterances)}, voices={int(voices)}, "
            f"seed={int(seed)})")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1])
    if proc.returncode != 0:
        from pipeline.core.errors import FacelabError

        raise FacelabError(f"building the truth corpus failed: {proc.stderr.strip()[-800:]}",
                           path=out)
    return Path(out)


# ----------------------------------------------------------------------------- the study
def held_out_pm(model, corpus, speaker: str) -> dict:
    """PM (raw and smoothed) of ``model`` on ``speaker``'s test utterances against its truth."""
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.evaluation.metrics import CorrelationPool, performance_measure
    from pipeline.evaluation.report import load_measured

    raw, smooth = CorrelationPool(), CorrelationPool()
    for uid in corpus.test_ids:
        paths = corpus.utterance_paths(speaker, uid)
        if not (paths.has_c3d and paths.has_textgrid):
            continue
        measured = load_measured(corpus, speaker, uid, model)
        synth = synthesize_utterance(model, measured.audio_path, measured.alignment,
                                     n_frames=measured.times_s.shape[0])
        raw.add(synth.pcs_raw, measured.pcs, mask=measured.speech)
        smooth.add(synth.pcs_smoothed, measured.pcs, mask=measured.speech)
    e = np.asarray(model.pca.eigenvalues, dtype=float)
    return {"pm_test_raw": performance_measure(raw.mean(), e),
            "pm_test_smoothed": performance_measure(smooth.mean(), e),
            "utterances": raw.utterances}


def corpus_study(corpus_dir: str | Path, *, progress=None, cancel=None) -> dict:
    """Hold out each audio-only voice with visual truth in turn; see the module docstring."""
    from pipeline.codebook.model import train_model
    from pipeline.codebook.params import CodebookParams
    from pipeline.core.errors import FacelabError, check_cancel
    from pipeline.formats.corpus import read_corpus

    report = progress or (lambda f, m: None)
    corpus = read_corpus(corpus_dir)
    av = corpus.av_speaker
    voices = [s for s in corpus.speakers if s != av and any(
        corpus.utterance_paths(s, u).has_c3d for u in corpus.test_ids)]
    if not voices:
        raise FacelabError("no audio-only speaker has visual truth (.c3d) for the test "
                           "utterances; nothing to hold out", path=corpus.path)
    started = time.perf_counter()
    single = train_model(corpus_dir, params=CodebookParams(speakers="av"), cancel=cancel)
    rows = {}
    for k, held in enumerate(voices):
        check_cancel(cancel)
        others = [s for s in corpus.speakers if s not in (av, held)]
        multi = train_model(corpus_dir, params=CodebookParams(speakers=[av] + others), cancel=cancel)
        rows[held] = {"multi": held_out_pm(multi, corpus, held),
                      "single": held_out_pm(single, corpus, held),
                      "multi_speakers": list(multi.codebook.speakers)}
        report((k + 1) / len(voices), f"held out {held}")
    gains = [r["multi"]["pm_test_smoothed"] - r["single"]["pm_test_smoothed"] for r in rows.values()]
    return {"corpus": str(corpus.path), "train": len(corpus.train_ids), "test": len(corpus.test_ids),
            "held_out": rows,
            "mean_multi": float(np.mean([r["multi"]["pm_test_smoothed"] for r in rows.values()])),
            "mean_single": float(np.mean([r["single"]["pm_test_smoothed"] for r in rows.values()])),
            "mean_gain": float(np.mean(gains)), "seconds": time.perf_counter() - started}


def summarize(studies: list[dict]) -> dict:
    """Across corpora (seeds): mean gain, its seed-to-seed spread, and the verdict.

    The spread is the range (max − min) over seeds of the per-seed mean PM of either model and
    of the per-seed gain; the multi-speaker codebook passes when the mean gain is positive,
    positive in every seed, and larger than every one of these ranges.
    """
    def span(values):
        return float(np.max(values) - np.min(values)) if len(values) > 1 else float("nan")

    multi = [s["mean_multi"] for s in studies]
    single = [s["mean_single"] for s in studies]
    gains = [s["mean_gain"] for s in studies]
    spread = max([v for v in (span(multi), span(single), span(gains)) if np.isfinite(v)],
                 default=float("nan"))
    mean_gain = float(np.mean(gains))
    passed = bool(mean_gain > 0 and min(gains) > 0 and (not np.isfinite(spread) or mean_gain > spread))
    return {"mean_multi": float(np.mean(multi)), "mean_single": float(np.mean(single)),
            "mean_gain": mean_gain, "spread_multi": span(multi), "spread_single": span(single),
            "spread_gain": span(gains), "passed": passed}


def format_table(result: dict) -> str:
    lines = [f"Multi- vs single-speaker codebook on held-out voices (test PM, smoothed; "
             f"raw in brackets). Data: {result['data']}", "",
             f"{'corpus':<28} {'held out':<9} {'multi':>16} {'single':>16} {'gain':>7}"]
    for study in result["studies"]:
        name = Path(study["corpus"]).parent.name + "/" + Path(study["corpus"]).name
        for held, r in study["held_out"].items():
            m, s = r["multi"], r["single"]
            lines.append(f"{name:<28} {held:<9} {m['pm_test_smoothed']:7.4f} ({m['pm_test_raw']:.4f}) "
                         f"{s['pm_test_smoothed']:7.4f} ({s['pm_test_raw']:.4f}) "
                         f"{m['pm_test_smoothed'] - s['pm_test_smoothed']:+7.4f}")
        lines.append(f"{name:<28} {'mean':<9} {study['mean_multi']:7.4f}{'':9} "
                     f"{study['mean_single']:7.4f}{'':9} {study['mean_gain']:+7.4f}")
    s = result["summary"]
    lines += ["", f"over {len(result['studies'])} corpora: multi {s['mean_multi']:.4f}, single "
              f"{s['mean_single']:.4f}, gain {s['mean_gain']:+.4f}; seed-to-seed range: multi "
              f"{s['spread_multi']:.4f}, single {s['spread_single']:.4f}, gain {s['spread_gain']:.4f}"
              f" -> {'PASS' if s['passed'] else 'FAIL'} (gain > 0 in every corpus and > every range)"]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="", help="comma-separated demo seeds (truth corpora)")
    parser.add_argument("--utterances", type=int, default=200)
    parser.add_argument("--voices", type=int, default=3)
    parser.add_argument("--work", type=Path, default=Path("/tmp/speaker_study"),
                        help="where the truth corpora are built (reused when present)")
    parser.add_argument("--corpus", type=Path, action="append", default=[],
                        help="an existing corpus with visual truth for its audio-only voices")
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args(argv)
    from pipeline.core.atomic import write_text_atomic

    corpora, data = list(args.corpus), []
    if args.corpus:
        data.append("given corpora (their own trajectories and alignments)")
    for seed in [int(s) for s in args.seeds.split(",") if s.strip()]:
        folder = args.work / f"seed{seed}_u{args.utterances}_v{args.voices}"
        if not (folder / "corpus.toml").is_file():
            started = time.perf_counter()
            build_in_fresh_process(folder, utterances=args.utterances, voices=args.voices, seed=seed)
            print(f"built {folder} in {time.perf_counter() - started:.0f} s", file=sys.stderr)
        corpora.append(folder)
    if args.seeds:
        data.append(SHORTCUT)
    studies = []
    for corpus in corpora:
        studies.append(corpus_study(corpus))
        print(f"{corpus}: {studies[-1]['seconds']:.0f} s", file=sys.stderr)
    result = {"format": FORMAT, "data": "; ".join(data), "studies": studies,
              "summary": summarize(studies)}
    write_text_atomic(args.json, json.dumps(result, indent=2) + "\n")
    print(format_table(result))
    print(f"written to {args.json.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
