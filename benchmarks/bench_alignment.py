"""Benchmark the HMM forced aligner (pipeline/speech/hmm.py, pipeline/speech/alignment.py): speed and accuracy.

Synthesizes speech without video, trains the models on all of it (flat start, Baum–Welch,
1 → 2 → 4 → 6 mixtures), then aligns every utterance given its true phone sequence and from its
transcript through grapheme-to-phoneme conversion (Viterbi on 10 ms frames, then the 5 ms
boundary refinement). Truth: the speech engine's tr29 phone timings (a stop's closure counted in
the stop: pipeline/speech/espeak.py). Accuracy is the share of boundaries within 20 ms, overall
and per boundary class (:func:`pipeline.speech.alignment_eval.boundary_class`: pauses, stop
closures, stop releases, fricatives, vowel–sonorant and the rest). Then the boundary calibration
(pipeline/speech/boundary_calibration.py): the truth of the first 1, 3 or 10 sentences of every
voice (a lab's hand-labelled utterances) calibrates the boundaries, and the sentences after the
10th (the same ones for every count) are scored, with and without the calibration.

Two voice sets:

- the DEVELOPMENT voices (:func:`development_voices`): the demo's audio-visual speaker and its
  first 4 audio-only voices drawn with ``SEED`` 0, as the demo draws them; the aligner may be
  tuned on them. :func:`run` measures them (40 sentences each, about 12 minutes of audio;
  ``--quick``: 10 sentences × 3 voices, calibrated on 1 and 3).
- the HELD-OUT voices (:func:`pipeline.demo.voices.held_out_voices`: wide pitch, rate and
  vocal-tract ranges, named seeds never used for tuning): only measured, by
  :func:`measure_alignment` from the held-out suite or ``python -m benchmarks.bench_alignment
  --held-out``.

Targets (issue 5): alignment ≥ 50× real time; training on the default demo corpus < 5 minutes;
≥ 85 % of boundaries within 20 ms given the true phones (stretch 91 %), ≥ 80 % from the
transcripts. Issue 15, on held-out voices: flat start ≥ 85 % within 20 ms, calibrated on 10
utterances a voice ≥ 92 %.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from benchmarks.common import Row
from pipeline.core.audio import Audio, resample
from pipeline.demo.build import AV_SPEAKER, draw_prosody
from pipeline.demo.voices import held_out_voices, other_voices
from pipeline.formats.phoneset import PAUSES
from pipeline.formats.textgrid import Alignment, Interval
from pipeline.speech.alignment import FEATURES, align_utterance, transcript_phones
from pipeline.speech.alignment_eval import (
    BOUNDARY_CLASSES,
    classified_boundary_errors,
    summarize_errors,
)
from pipeline.speech.boundary_calibration import apply_calibration, espeak_convention, learn_calibration
from pipeline.speech.espeak import Speech, VoiceSpec, synthesize
from pipeline.speech.hmm import TrainingUtterance, train_hmm
from pipeline.speech.mfcc import mfcc_features
from pipeline.speech.sentences import load_sentences

SEED = 0
#: Sentences of every voice whose truth calibrates the boundaries in the full run.
CALIBRATION_SENTENCES = 10
#: The numbers of labelled utterances per voice the calibration is measured with.
CALIBRATION_COUNTS = (1, 3, 10)


def development_voices(n: int) -> list[VoiceSpec]:
    """The voices the aligner may be tuned on: the demo's audio-visual speaker and the first
    ``n - 1`` audio-only voices the demo draws with seed ``SEED`` (default ranges)."""
    return [AV_SPEAKER] + other_voices(n - 1, np.random.default_rng(SEED))


def _synthesize(voices: Sequence[VoiceSpec], n_sentences: int, seed: int):
    """[(voice index, text, Speech, 16 kHz Audio)] of the first ``n_sentences`` sentences read by
    every voice, each with the demo's prosody draws from ``default_rng([seed, voice index])``."""
    texts = load_sentences()[:n_sentences]
    out = []
    for v, voice in enumerate(voices):
        rng = np.random.default_rng([seed, v])
        for k, text in enumerate(texts):
            spec = draw_prosody(f"u{k + 1:03d}", text, rng)
            speech = synthesize(spec.words, voice, emphasis=spec.emphasis, rate_factor=spec.rate_factor)
            audio = Audio(resample(speech.audio.astype(float), from_hz=22050, to_hz=16000), 16000)
            out.append((v, text, speech, audio))
    return out


def _truth(speech: Speech) -> Alignment:
    return Alignment(tuple(Interval(p.start_s, p.end_s, p.label) for p in speech.phones), None,
                     speech.duration_s)


def _true_phones(text: str, speech: Speech):
    words = [w.text for w in speech.words]
    groups = [tuple(p.label for p in speech.phones if p.word_index == k and p.label not in PAUSES)
              for k in range(len(words))]
    return words, groups


def _from_transcript(text: str, speech: Speech):
    return transcript_phones(text)


def _align(items, hmm, phones_of: Callable) -> tuple[list[Alignment], float]:
    """(alignments without calibration, seconds of alignment incl. features and refinement)."""
    out, wall = [], 0.0
    for _, text, speech, audio in items:
        words, phones = phones_of(text, speech)
        started = time.perf_counter()
        out.append(align_utterance(audio, hmm, phones_per_word=phones, words=words, calibrate=False))
        wall += time.perf_counter() - started
    return out, wall


@dataclass(frozen=True)
class _Errors:
    """Signed boundary errors (s) of some utterances, the boundary class and the voice index of
    each, and how many boundaries the truth of those utterances has (matched or not)."""

    errors: np.ndarray
    classes: np.ndarray
    voice: np.ndarray
    n_truth: int


def _errors(items, alignments, keep: Callable[[int], bool] = lambda k: True) -> _Errors:
    """The boundary errors of the kept utterances."""
    errors, classes, voice, n_truth = [], [], [], 0
    for k, ((v, _, speech, _), got) in enumerate(zip(items, alignments)):
        if keep(k):
            e, c = classified_boundary_errors(_truth(speech), got)
            errors.append(e)
            classes += c
            voice += [v] * len(c)
            n_truth += len(speech.phones) - 1
    return _Errors(np.concatenate(errors), np.array(classes, dtype=object), np.array(voice), n_truth)


def _calibrated(alignments: Sequence[Alignment], calibration) -> list[Alignment]:
    """The alignments with ``calibration`` applied (as the aligner applies it, last)."""
    return [Alignment(tuple(apply_calibration(a.phones, calibration)), a.words, a.duration_s)
            for a in alignments]


def _figures(prefix: str, e: _Errors, voices) -> dict[str, float]:
    """Accuracy figures of a set of errors: overall, per voice, worst and median voice."""
    errors, voice = e.errors, e.voice
    ev = summarize_errors(errors)
    out = {f"{prefix}_within_20ms": ev.within_20ms, f"{prefix}_within_10ms": ev.within_10ms,
           f"{prefix}_within_40ms": ev.within_40ms, f"{prefix}_median_abs_ms": ev.median_abs_ms,
           f"{prefix}_counted": errors.size / e.n_truth,
           f"{prefix}_within_20ms_of_all": float(np.sum(np.abs(errors) <= 0.020 + 1e-9)) / e.n_truth}
    per = [summarize_errors(errors[voice == v]).within_20ms for v in range(len(voices))]
    out.update({f"{prefix}_within_20ms@{voices[v].name}": per[v] for v in range(len(voices))})
    out[f"{prefix}_within_20ms_worst_voice"] = min(per)
    out[f"{prefix}_within_20ms_median_voice"] = statistics.median(per)
    return out


def calibration_split(n_voices: int, n_sentences: int,
                      counts: Sequence[int]) -> tuple[dict[int, list[int]], list[int]]:
    """Which utterances calibrate and which are scored, for utterances ordered voice by voice
    (utterance ``v · n_sentences + k`` is sentence k of voice v).

    Returns
    -------
    labelled : count N → the utterances of the first N sentences of every voice.
    scored : the utterances after the largest count in every voice (the same for every N, so
        the figures of different counts compare).

    Raises
    ------
    ValueError
        No count, a count below 1, or one that leaves no sentence to score.
    """
    counts = sorted(set(int(c) for c in counts))
    if n_voices < 1 or not counts or counts[0] < 1 or counts[-1] >= n_sentences:
        raise ValueError(f"need 1 <= every count < n_sentences = {n_sentences} and a voice; "
                         f"got counts {counts} for {n_voices} voices")
    sentence = [k % n_sentences for k in range(n_voices * n_sentences)]
    labelled = {n: [k for k, s in enumerate(sentence) if s < n] for n in counts}
    return labelled, [k for k, s in enumerate(sentence) if s >= counts[-1]]


def measure_alignment(voices: Sequence[VoiceSpec], *, n_sentences: int, seed: int,
                      calibration_counts: Sequence[int] = CALIBRATION_COUNTS) -> dict[str, float]:
    """Train the aligner from a flat start on ``voices`` reading sentences and measure it.

    Parameters
    ----------
    voices
        The speakers (e.g. :func:`pipeline.demo.voices.held_out_voices`).
    n_sentences
        Each voice reads the first ``n_sentences`` sentences of the shipped list; must be more
        than the largest calibration count.
    seed
        Seed of the prosody draws (voice v reads with ``default_rng([seed, v])``).
    calibration_counts
        Labelled utterances per voice (its first sentences) the calibration is learned from.

    Returns
    -------
    dict of str to float
        Fractions in [0, 1] unless the key ends in ``_ms``, ``_s`` or ``_x``. "Flat" is the
        flat-start aligner without calibration; the true phone sequences are given unless the key
        says ``transcripts`` (grapheme-to-phoneme). Keys:

        - ``flat_within_20ms`` (all utterances; of the boundaries counted, those between phones
          matched on both sides, as README reports it), ``flat_counted`` (the share of the
          truth's boundaries counted), ``flat_within_20ms_of_all`` (boundaries within 20 ms
          over all the truth's, an uncounted one a miss), ``flat_within_20ms_transcripts``,
          and ``flat_within_20ms[CLASS]`` / ``flat_boundaries[CLASS]`` (count) for every class
          of :data:`pipeline.speech.alignment_eval.BOUNDARY_CLASSES` that occurs;
        - ``convention_...``: the same figures with the speech engine's documented convention
          applied to the flat-start boundaries
          (:func:`pipeline.speech.boundary_calibration.espeak_convention`; no labelled data);
        - on the scored utterances (those after the largest count in every voice):
          ``scored_flat_within_{10,20,40}ms``, ``scored_flat_median_abs_ms``, and the same with
          ``calibrated_N`` for every count N (``calibrated_N_within_20ms_transcripts`` too);
        - per voice: ``..._within_20ms@NAME``, and ``..._within_20ms_worst_voice`` /
          ``..._median_voice`` over the voices, for ``scored_flat`` and every ``calibrated_N``,
          and ``flat_within_20ms_worst_voice`` / ``_median_voice``;
        - ``train_s``, ``align_speed_x`` (audio seconds per alignment second), ``audio_s``,
          ``n_utterances``, ``n_scored_utterances``.
    """
    labelled, scored_items = calibration_split(len(voices), n_sentences, calibration_counts)
    items = _synthesize(voices, n_sentences, seed)
    settings = {k: v for k, v in FEATURES.items() if k != "kind"}
    started = time.perf_counter()
    utts = []
    for _, text, _, audio in items:
        f = mfcc_features(audio, **settings)
        utts.append(TrainingUtterance(f.values, transcript_phones(text)[1], f.times_s))
    hmm = train_hmm(utts, features=FEATURES)
    out: dict[str, float] = {"train_s": time.perf_counter() - started, "n_utterances": len(items),
                             "audio_s": sum(s.duration_s for _, _, s, _ in items)}
    got_true, wall = _align(items, hmm, _true_phones)
    got_g2p, _ = _align(items, hmm, _from_transcript)
    out["align_speed_x"] = out["audio_s"] / wall
    flat = _errors(items, got_true)
    out.update(_figures("flat", flat, voices))
    out["flat_within_20ms_transcripts"] = summarize_errors(_errors(items, got_g2p).errors).within_20ms
    for c in BOUNDARY_CLASSES:
        if np.any(flat.classes == c):
            out[f"flat_within_20ms[{c}]"] = summarize_errors(flat.errors[flat.classes == c]).within_20ms
            out[f"flat_boundaries[{c}]"] = float(np.sum(flat.classes == c))
    convention = _errors(items, _calibrated(got_true, espeak_convention()))
    out.update(_figures("convention", convention, voices))
    for c in BOUNDARY_CLASSES:
        if np.any(convention.classes == c):
            out[f"convention_within_20ms[{c}]"] = \
                summarize_errors(convention.errors[convention.classes == c]).within_20ms
    scored = set(scored_items).__contains__
    out["n_scored_utterances"] = len(scored_items)
    out.update(_figures("scored_flat", _errors(items, got_true, scored), voices))
    for n, labelled_items in labelled.items():
        calibration = learn_calibration([(f"{k}", _truth(items[k][2]), got_true[k])
                                         for k in labelled_items])
        out.update(_figures(f"calibrated_{n}", _errors(items, _calibrated(got_true, calibration), scored),
                            voices))
        out[f"calibrated_{n}_within_20ms_transcripts"] = summarize_errors(
            _errors(items, _calibrated(got_g2p, calibration), scored).errors).within_20ms
    return out


def run(quick: bool) -> list[Row]:
    """The development voices' rows (see the module docstring)."""
    n_voices, n_sentences = (3, 10) if quick else (5, 40)
    counts = (1, 3) if quick else CALIBRATION_COUNTS
    m = measure_alignment(development_voices(n_voices), n_sentences=n_sentences, seed=SEED,
                          calibration_counts=counts)
    n_cal = counts[-1]
    size = f"{int(m['n_utterances'])} utt., {m['audio_s'] / 60:.1f} min"
    held = f"{int(m['n_scored_utterances'])} held-out utt."
    pct = lambda key: 100 * m[key]                  # noqa: E731
    rows = [
        Row(f"align: training ({size})", m["train_s"], "s", "< 300 s (40 × 5 voices)",
            None if quick else m["train_s"] < 300),
        Row(f"align: alignment speed ({size})", m["align_speed_x"], "× real time", "≥ 50×",
            m["align_speed_x"] >= 50),
        Row("align: within 20 ms, true phones, no calibration", pct("flat_within_20ms"), "%"),
        Row("align: within 20 ms, from transcripts, no calibration",
            pct("flat_within_20ms_transcripts"), "%"),
        Row(f"align: within 20 ms, true phones, no calibration ({held})",
            pct("scored_flat_within_20ms"), "%"),
        Row(f"align: within 20 ms, true phones, calibrated on {n_cal} utt./voice ({held})",
            pct(f"calibrated_{n_cal}_within_20ms"), "%", "≥ 85 % (stretch 91 %)",
            None if quick else m[f"calibrated_{n_cal}_within_20ms"] >= 0.85),
        Row(f"align: within 20 ms, from transcripts, calibrated ({held})",
            pct(f"calibrated_{n_cal}_within_20ms_transcripts"), "%", "≥ 80 %",
            None if quick else m[f"calibrated_{n_cal}_within_20ms_transcripts"] >= 0.80),
        *[Row(f"align: {what}, true phones, {how} (held-out)", scale * m[f"{key}_{field}"], unit)
          for what, field, scale, unit in (("within 10 ms", "within_10ms", 100, "%"),
                                           ("within 40 ms", "within_40ms", 100, "%"),
                                           ("median abs. error", "median_abs_ms", 1, "ms"))
          for how, key in (("no calibration", "scored_flat"), ("calibrated", f"calibrated_{n_cal}"))],
        Row("align: within 20 ms, true phones, no calibration, worst voice",
            pct("flat_within_20ms_worst_voice"), "%"),
        Row("align: boundaries counted (phones matched on both sides), no calibration",
            pct("flat_counted"), "%"),
        Row("align: within 20 ms of all true boundaries (uncounted = missed), no calibration",
            pct("flat_within_20ms_of_all"), "%"),
        Row("align: within 20 ms, true phones, engine convention (no labelled utt.)",
            pct("convention_within_20ms"), "%"),
    ]
    rows += [Row(f"align: within 20 ms, no calibration, {c} boundaries "
                 f"({int(m[f'flat_boundaries[{c}]'])})", pct(f"flat_within_20ms[{c}]"), "%")
             for c in BOUNDARY_CLASSES if f"flat_within_20ms[{c}]" in m]
    rows += [Row(f"align: within 20 ms, true phones, calibrated on {n} utt./voice ({held})",
                 pct(f"calibrated_{n}_within_20ms"), "%") for n in counts if n != n_cal]
    return rows


def held_out_rows(quick: bool) -> list[Row]:
    """Rows of the held-out voices (:func:`pipeline.demo.voices.held_out_voices`): flat start
    and calibrated, median and worst voice (25 sentences each: 200 utterances, as many as the
    development run; ``quick``: 6 voices, 10 sentences). Measure only; never tune on these."""
    n_sentences, counts = (10, (1, 3)) if quick else (25, CALIBRATION_COUNTS)
    voices = held_out_voices(6 if quick else 8)
    m = measure_alignment(voices, n_sentences=n_sentences, seed=SEED, calibration_counts=counts)
    tag = f"{len(voices)} held-out voices"
    rows = [Row(f"align ({tag}): within 20 ms, no calibration", 100 * m["flat_within_20ms"], "%",
                "≥ 85 %", None if quick else m["flat_within_20ms"] >= 0.85),
            Row(f"align ({tag}): within 20 ms, no calibration, worst voice",
                100 * m["flat_within_20ms_worst_voice"], "%"),
            Row(f"align ({tag}): within 20 ms, no calibration, median voice",
                100 * m["flat_within_20ms_median_voice"], "%"),
            Row(f"align ({tag}): within 20 ms, from transcripts, no calibration",
                100 * m["flat_within_20ms_transcripts"], "%"),
            Row(f"align ({tag}): boundaries counted, no calibration", 100 * m["flat_counted"], "%"),
            Row(f"align ({tag}): within 20 ms of all true boundaries, no calibration",
                100 * m["flat_within_20ms_of_all"], "%"),
            Row(f"align ({tag}): within 20 ms, engine convention (no labelled utt.)",
                100 * m["convention_within_20ms"], "%"),
            Row(f"align ({tag}): within 20 ms, engine convention, worst voice",
                100 * m["convention_within_20ms_worst_voice"], "%")]
    rows += [Row(f"align ({tag}): within 20 ms, no calibration, {c} boundaries",
                 100 * m[f"flat_within_20ms[{c}]"], "%")
             for c in BOUNDARY_CLASSES if f"flat_within_20ms[{c}]" in m]
    for n in counts:
        key = f"calibrated_{n}_within_20ms"
        rows += [Row(f"align ({tag}): within 20 ms, calibrated on {n} utt./voice", 100 * m[key], "%",
                     "≥ 92 %" if n == 10 else "", None if n != 10 else m[key] >= 0.92),
                 Row(f"align ({tag}): within 20 ms, calibrated on {n} utt./voice, worst voice",
                     100 * m[f"{key}_worst_voice"], "%")]
    return rows


def main(argv=None) -> int:
    """``python -m benchmarks.bench_alignment [--quick] [--held-out]``: print the rows."""
    from benchmarks.__main__ import print_table  # deferred: the suite's table printer imports this

    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_alignment")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--held-out", action="store_true", help="measure the held-out voices instead")
    args = parser.parse_args(argv)
    print_table(held_out_rows(args.quick) if args.held_out else run(args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
