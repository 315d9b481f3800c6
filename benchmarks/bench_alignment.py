"""Benchmark the HMM forced aligner (pipeline/speech/hmm.py, pipeline/speech/alignment.py): speed and accuracy.

Synthesizes the default demo corpus's speech without its video (the demo's voices: the
audio-visual speaker and 4 audio-only voices, 40 sentences each with the demo's prosody draws,
about 12 minutes of audio; ``--quick``: 10 sentences × 3 voices), trains the models on all of it
(flat start, Baum–Welch, 1 → 2 → 4 → 6 mixtures), then aligns every utterance given its true phone
sequence and from its transcript through grapheme-to-phoneme conversion (Viterbi on 10 ms frames,
then the 5 ms boundary refinement). Truth: the speech
engine's tr29 phone timings (a stop's closure counted in the stop: pipeline/speech/espeak.py).
Then the boundary calibration (pipeline/speech/boundary_calibration.py): the truth of the first
``CALIBRATION_SENTENCES`` sentences of every voice (a lab's hand-labelled utterances) calibrates
the boundaries, and the *other* sentences are scored, with and without the calibration.
Targets (issue 5): alignment ≥ 50× real time; training on the default demo corpus < 5 minutes;
≥ 85 % of boundaries within 20 ms given the true phones (stretch 91 %), ≥ 80 % from the transcripts.
"""
from __future__ import annotations

import time

import numpy as np

from benchmarks.common import Row

SEED = 0
#: Sentences of every voice whose truth calibrates the boundaries (the rest are scored).
CALIBRATION_SENTENCES = 10


def _speech(n_sentences: int, n_voices: int):
    from pipeline.core.audio import Audio, resample
    from pipeline.demo.build import AV_SPEAKER, draw_prosody, other_voices
    from pipeline.speech.espeak import synthesize
    from pipeline.speech.sentences import load_sentences

    rng = np.random.default_rng(SEED)
    texts = load_sentences()[:n_sentences]
    voices = [AV_SPEAKER] + other_voices(n_voices - 1, rng)
    out = []
    for v, voice in enumerate(voices):
        vrng = np.random.default_rng([SEED, v])
        for k, text in enumerate(texts):
            spec = draw_prosody(f"u{k + 1:03d}", text, vrng)
            speech = synthesize(spec.words, voice, emphasis=spec.emphasis, rate_factor=spec.rate_factor)
            out.append((text, speech, Audio(resample(speech.audio.astype(float), from_hz=22050,
                                                      to_hz=16000), 16000)))
    return out


def _truth(speech):
    from pipeline.formats.textgrid import Alignment, Interval
    return Alignment(tuple(Interval(p.start_s, p.end_s, p.label) for p in speech.phones), None,
                     speech.duration_s)


def _align(items, hmm, phones_of, *, calibrate: bool = True):
    """(alignments, seconds of alignment incl. features and refinement) of all utterances."""
    from pipeline.speech.alignment import align_utterance

    out, wall = [], 0.0
    for text, speech, audio in items:
        words, phones = phones_of(text, speech)
        started = time.perf_counter()
        out.append(align_utterance(audio, hmm, phones_per_word=phones, words=words,
                                   calibrate=calibrate))
        wall += time.perf_counter() - started
    return out, wall


def _score(items, alignments, keep=None):
    from pipeline.speech.alignment_eval import boundary_errors, summarize_errors
    errors = [boundary_errors(_truth(speech), got)[0]
              for k, ((_, speech, _), got) in enumerate(zip(items, alignments))
              if keep is None or keep(k)]
    return summarize_errors(np.concatenate(errors))


def run(quick: bool) -> list[Row]:
    from pipeline.formats.phoneset import PAUSES
    from pipeline.speech.alignment import FEATURES, transcript_phones
    from pipeline.speech.hmm import TrainingUtterance, train_hmm
    from pipeline.speech.mfcc import mfcc_features

    n_voices = 3 if quick else 5
    n_cal = 3 if quick else CALIBRATION_SENTENCES
    items = _speech(10, n_voices) if quick else _speech(40, n_voices)
    audio_s = sum(s.duration_s for _, s, _ in items)
    settings = {k: v for k, v in FEATURES.items() if k != "kind"}

    def true_phones(text, speech):
        words = [w.text for w in speech.words]
        groups = [tuple(p.label for p in speech.phones if p.word_index == k and p.label not in PAUSES)
                  for k in range(len(words))]
        return words, groups

    started = time.perf_counter()
    utts = []
    for text, _, audio in items:
        f = mfcc_features(audio, **settings)
        utts.append(TrainingUtterance(f.values, transcript_phones(text)[1], f.times_s))
    hmm = train_hmm(utts, features=FEATURES)
    train_s = time.perf_counter() - started
    got_true, wall = _align(items, hmm, true_phones)
    got_g2p, _ = _align(items, hmm, lambda text, speech: transcript_phones(text))
    ev_true, ev_g2p = _score(items, got_true), _score(items, got_g2p)
    acc_true, acc_g2p = ev_true.within_20ms, ev_g2p.within_20ms

    # calibration on the first sentences of every voice; the others are scored
    from dataclasses import replace

    from pipeline.speech.boundary_calibration import learn_calibration
    n_sent = len(items) // n_voices
    labelled = [k for k in range(len(items)) if k % n_sent < n_cal]
    calibration = learn_calibration([(f"{k}", _truth(items[k][1]), got_true[k]) for k in labelled])
    calibrated = replace(hmm, calibration=calibration.to_json())
    held_out = lambda k: k % n_sent >= n_cal            # noqa: E731
    cal_true, _ = _align(items, calibrated, true_phones)
    cal_g2p, _ = _align(items, calibrated, lambda text, speech: transcript_phones(text))
    base_held = _score(items, got_true, held_out)
    cal_held, cal_held_g2p = _score(items, cal_true, held_out), _score(items, cal_g2p, held_out)
    size = f"{len(items)} utt., {audio_s / 60:.1f} min"
    held = f"{n_voices * (n_sent - n_cal)} held-out utt."
    return [
        Row(f"align: training ({size})", train_s, "s", "< 300 s (40 × 5 voices)",
            None if quick else train_s < 300),
        Row(f"align: alignment speed ({size})", audio_s / wall, "× real time", "≥ 50×", audio_s / wall >= 50),
        Row("align: within 20 ms, true phones, no calibration", 100 * acc_true, "%"),
        Row("align: within 20 ms, from transcripts, no calibration", 100 * acc_g2p, "%"),
        Row(f"align: within 20 ms, true phones, no calibration ({held})", 100 * base_held.within_20ms, "%"),
        Row(f"align: within 20 ms, true phones, calibrated on {n_cal} utt./voice ({held})",
            100 * cal_held.within_20ms, "%", "≥ 85 % (stretch 91 %)",
            None if quick else cal_held.within_20ms >= 0.85),
        Row(f"align: within 20 ms, from transcripts, calibrated ({held})",
            100 * cal_held_g2p.within_20ms, "%", "≥ 80 %",
            None if quick else cal_held_g2p.within_20ms >= 0.80),
        *[Row(f"align: {what}, true phones, {how} (held-out)", scale * getattr(ev, field), unit)
          for what, field, scale, unit in (("within 10 ms", "within_10ms", 100, "%"),
                                           ("within 40 ms", "within_40ms", 100, "%"),
                                           ("median abs. error", "median_abs_ms", 1, "ms"))
          for how, ev in (("no calibration", base_held), ("calibrated", cal_held))],
    ]
