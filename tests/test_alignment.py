"""Forced alignment (pipeline/speech/alignment.py): Viterbi known answers, accuracy on synthetic Turkish
speech against the speech engine's phone timings, corpus runs with bad utterances, evaluation."""
from __future__ import annotations

import itertools
import re
import shutil

import numpy as np
import pytest
import soundfile as sf

from benchmarks.bench_alignment import calibration_split
from pipeline.core.audio import Audio, resample
from pipeline.core.errors import FacelabError
from pipeline.formats.corpus import write_corpus_manifest
from pipeline.formats.phoneset import TR29_LABELS
from pipeline.formats.textgrid import Alignment, Interval, read_textgrid, write_textgrid
from pipeline.speech.alignment import (
    absorb_pauses,
    align_corpus,
    align_features,
    align_utterance,
    viterbi,
    words_of_alignment,
)
from pipeline.speech.alignment_eval import (
    BOUNDARY_CLASSES,
    boundary_class,
    boundary_errors,
    classified_boundary_errors,
    evaluate_alignments,
    summarize_by_class,
    summarize_errors,
)
from pipeline.speech.espeak import VoiceSpec, synthesize
from pipeline.speech.g2p import turkish_lower
from pipeline.speech.hmm import TrainingUtterance, flat_start, save_hmm, train_hmm
from pipeline.speech.mfcc import mfcc_features
from pipeline.speech.sentences import letters_to_phones, load_sentences, words_of
from resources import resource_path

VOICES = (VoiceSpec("v1", "f2", 150, 58, 55), VoiceSpec("v2", "m1", 170, 35, 50),
          VoiceSpec("v3", "m3", 140, 40, 60))
#: What the small test model reliably reaches (measured ~73 % within 20 ms, ~89 % within 40 ms).
MIN_WITHIN_20MS, MIN_WITHIN_40MS = 0.60, 0.80


def _truth_alignment(speech) -> Alignment:
    return Alignment(tuple(Interval(p.start_s, p.end_s, p.label) for p in speech.phones),
                     tuple(Interval(w.start_s, w.end_s, w.text) for w in speech.words), speech.duration_s)


@pytest.fixture(scope="module")
def speech_set():
    """10 sentences read by 3 voices, their 16 kHz MFCCs, and a small model trained on them."""
    items = []
    for voice in VOICES:
        for sentence in load_sentences()[:10]:
            speech = synthesize(words_of(sentence), voice)
            audio = Audio(resample(speech.audio.astype(float), from_hz=22050, to_hz=16000), 16000)
            items.append((speech, audio, mfcc_features(audio)))
    utts = [TrainingUtterance(f.values, tuple(tuple(letters_to_phones(w.text)) for w in s.words),
                              f.times_s) for s, _, f in items]
    hmm = train_hmm(utts, schedule=((1, 4), (2, 2)))
    return items, utts, hmm


def test_viterbi_matches_exhaustive_search(rng):
    n, t_len = 4, 7
    a = np.zeros((n, n + 1))
    for i in range(n):
        a[i, i:i + 3 if i + 3 <= n + 1 else n + 1] = 1.0
        a[i] /= a[i].sum()
    log_b = rng.normal(0, 2, (t_len, n))
    path, log_p = viterbi(log_b, a)
    best, best_path = -np.inf, None
    with np.errstate(divide="ignore"):
        for rest in itertools.product(range(n), repeat=t_len - 1):
            p = (0,) + rest
            score = sum(log_b[t, s] for t, s in enumerate(p)) + np.log(a[p[-1], n]) \
                + sum(np.log(a[s, r]) for s, r in zip(p[:-1], p[1:]))
            if score > best:
                best, best_path = score, p
    assert tuple(path) == best_path and log_p == pytest.approx(best)


def test_viterbi_on_a_hand_made_case():
    # Three states in a row, each frame clearly belongs to one of them: 2 + 3 + 1 frames.
    a = np.array([[0.5, 0.5, 0, 0], [0, 0.5, 0.5, 0], [0, 0, 0.5, 0.5]])
    own = [0, 0, 1, 1, 1, 2]
    log_b = np.full((6, 3), -10.0)
    log_b[np.arange(6), own] = 0.0
    path, _ = viterbi(log_b, a)
    assert path.tolist() == own
    assert viterbi(np.zeros((2, 3)), a)[1] == -np.inf                # 2 frames cannot reach the exit


def _aligned(speech_set, optional_sp=True):
    items, utts, hmm = speech_set
    return [align_features(f.times_s, f.values, hmm, u.phones_per_word, duration_s=s.duration_s,
                           words=[w.text for w in s.words], optional_sp=optional_sp)
            for (s, _, f), u in zip(items, utts)]


def test_boundary_accuracy_is_well_above_an_equal_duration_split(speech_set):
    items, utts, _ = speech_set
    errors, chance = [], []
    for (speech, _, _), got in zip(items, _aligned(speech_set)):
        truth = _truth_alignment(speech)
        errors.append(boundary_errors(truth, got)[0])
        # chance: the same phones (and the true pauses) in equal parts of the speech between the edges
        inner = truth.phones[1:-1]
        edges = np.linspace(inner[0].start_s, inner[-1].end_s, len(inner) + 1)
        split = Alignment((truth.phones[0],) + tuple(Interval(a, b, iv.label) for a, b, iv in
                                                     zip(edges[:-1], edges[1:], inner))
                          + (truth.phones[-1],), None, truth.duration_s)
        chance.append(boundary_errors(truth, split)[0])
    ev, base = summarize_errors(np.concatenate(errors)), summarize_errors(np.concatenate(chance))
    assert ev.within_20ms >= MIN_WITHIN_20MS and ev.within_40ms >= MIN_WITHIN_40MS
    assert ev.within_20ms > base.within_20ms + 0.3
    assert ev.n_boundaries >= 0.9 * sum(len(s.phones) - 1 for s, _, _ in items)


def test_alignment_tiers_cover_the_audio_and_sp_is_skipped_or_used(speech_set):
    items, _, _ = speech_set
    found_sp = 0
    for (speech, _, _), got in zip(items, _aligned(speech_set)):
        assert got.phones[0].start_s == 0 and got.phones[-1].end_s == pytest.approx(speech.duration_s)
        assert all(a.end_s == b.start_s for a, b in zip(got.phones[:-1], got.phones[1:]))
        assert [w.label for w in got.words] == [w.text for w in speech.words]
        labels = [iv.label for iv in got.phones]
        assert labels[0] == labels[-1] == "sil"
        n_words = len(speech.words)
        assert len(labels) - labels.count("sp") == 2 + sum(len(letters_to_phones(w.text)) for w in speech.words)
        assert labels.count("sp") < n_words - 1 or n_words == 1     # most word joins skip sp
        found_sp += labels.count("sp")
    truth_sp = sum(1 for s, _, _ in items for p in s.phones if p.label == "sp")
    joins = sum(len(s.words) - 1 for s, _, _ in items)
    assert abs(found_sp - truth_sp) <= 0.1 * joins        # sp where the voice paused, and only there


def test_align_utterance_from_a_transcript(speech_set):
    items, _, hmm = speech_set
    speech, audio, _ = items[0]
    text = " ".join(w.text for w in speech.words) + "."
    got = align_utterance(audio, hmm, transcript=text)
    assert [w.label for w in got.words] == [turkish_lower(w.text) for w in speech.words]   # the transcript
    with pytest.raises(FacelabError, match="too short"):
        align_utterance(Audio(audio.samples[:1600], 16000), hmm, transcript=text)
    with pytest.raises(FacelabError):
        align_utterance(audio, hmm)


def _write_corpus(root, items, bad=True):
    """A two-speaker corpus (FORMATS.md §6) of synthesized utterances, plus their truth TextGrids."""
    corpus, truth = root / "corpus", root / "truth"
    for k, speaker in enumerate(("spk01", "spk02")):
        (corpus / speaker).mkdir(parents=True)
        for j in range(2):
            speech, _, _ = items[10 * k + j]
            uid = f"u{j + 1:03d}"
            sf.write(corpus / speaker / f"{uid}.wav", speech.audio, 22050, subtype="PCM_16")
            (corpus / speaker / f"{uid}.txt").write_text(" ".join(items[j][0].words[i].text
                                                                  for i in range(len(items[j][0].words))))
            write_textgrid(_truth_alignment(speech), truth / speaker / f"{uid}.TextGrid")
        if bad:
            sf.write(corpus / speaker / "u003.wav", items[0][0].audio, 22050, subtype="PCM_16")
            (corpus / speaker / "u003.txt").write_text("Quiz wax yok")
            sf.write(corpus / speaker / "u004.wav", np.zeros(2205, np.float32), 22050)
            (corpus / speaker / "u004.txt").write_text("Bu cümle çok uzun ama ses çok kısa.")
    (corpus / "spk01" / "neutral.c3d").write_bytes(b"")
    shutil.copy(resource_path("markers.toml"), corpus / "markers.toml")
    write_corpus_manifest(corpus, av_speaker="spk01", fps=30.0)
    return corpus, truth


def test_align_corpus_skips_and_lists_bad_utterances(tmp_path, speech_set):
    items, _, hmm = speech_set
    corpus, truth = _write_corpus(tmp_path, items)
    progress = []
    summary = align_corpus(corpus, tmp_path / "out", model=hmm, progress=lambda f, m: progress.append(f))
    assert summary.n_utterances == 8 and summary.n_aligned == 4 and not summary.trained
    skipped = {(s.speaker, s.uid): s.message for s in summary.skipped}
    assert set(skipped) == {(s, u) for s in ("spk01", "spk02") for u in ("u003", "u004")}
    assert "quiz" in skipped[("spk01", "u003")].lower() and "too short" in skipped[("spk02", "u004")]
    assert sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*.TextGrid")) \
        == ["spk01/u001.TextGrid", "spk01/u002.TextGrid", "spk02/u001.TextGrid", "spk02/u002.TextGrid"]
    assert progress == sorted(progress) and progress[-1] == pytest.approx(1.0)
    ev = evaluate_alignments(truth, tmp_path / "out")
    assert ev.n_files == 4 and ev.within_40ms >= MIN_WITHIN_40MS - 0.1
    # known phones instead of the transcripts give the same phone labels
    again = align_corpus(corpus, tmp_path / "out2", model=hmm, phones_dir=truth)
    assert again.n_aligned == 4
    a = read_textgrid(tmp_path / "out2" / "spk01" / "u001.TextGrid")
    assert words_of_alignment(a)[1] == words_of_alignment(read_textgrid(truth / "spk01" / "u001.TextGrid"))[1]


def test_align_corpus_trains_saves_and_cli(tmp_path, speech_set, capsys):
    from app.cli import main
    items, _, hmm = speech_set
    corpus, truth = _write_corpus(tmp_path, items, bad=False)
    summary = align_corpus(corpus, tmp_path / "out", train=True, save_model=tmp_path / "m",
                           schedule=((1, 2),))
    assert summary.trained and summary.n_aligned == 4 and summary.model_path.is_file()
    with pytest.raises(FacelabError, match="not both"):
        align_corpus(corpus, tmp_path / "x", model=hmm, train=True)
    model = save_hmm(hmm, tmp_path / "small")
    assert main(["align", str(corpus), "--model", str(model), "--out", str(tmp_path / "cli")]) == 0
    assert "aligned 4 of 4" in capsys.readouterr().out
    assert main(["align-eval", str(truth), str(tmp_path / "cli")]) == 0
    out = capsys.readouterr().out
    assert "within 20 ms" in out and "median |error|" in out
    assert main(["align-eval", str(truth), str(tmp_path / "nothing")]) == 2


def test_evaluation_counts_matched_boundaries_only():
    def al(spans):
        t, ivs = 0.0, []
        for label, d in spans:
            ivs.append(Interval(t, t + d, label))
            t += d
        return Alignment(tuple(ivs), None, t)
    truth = al([("sil", 0.2), ("a", 0.1), ("b", 0.1), ("e", 0.1), ("sil", 0.2)])
    shifted = al([("sil", 0.215), ("a", 0.1), ("b", 0.07), ("e", 0.115), ("sil", 0.2)])
    e, n = boundary_errors(truth, shifted)
    np.testing.assert_allclose(e, [0.015, 0.015, -0.015, 0.0], atol=1e-12)
    assert n == 4
    ev = summarize_errors(e)
    assert ev.within_10ms == 0.25 and ev.within_20ms == 1.0 and ev.median_abs_ms == pytest.approx(15)
    other = al([("sil", 0.2), ("a", 0.1), ("k", 0.1), ("e", 0.1), ("sil", 0.2)])   # b → k
    e, n = boundary_errors(truth, other)
    assert e.size == 2 and n == 4                    # sil|a and e|sil lie between matched phones
    assert flat_start  # (imported for the model tests' shared helpers)


def test_truth_gives_a_stop_its_closure():
    # libespeak-ng writes a stop's closure (its prepause: silence in the audio, or breath noise in
    # the breathy f2 variant) before the stop's phoneme event; the demo truth must count the
    # closure as part of the stop, not of the vowel before it. Reference: the audio itself (the
    # closure, at least 20 dB below the vowel, starts where the stop starts).
    def level_db(x):
        return 10 * np.log10(np.mean(x.astype(float) ** 2) + 1e-12)
    checked = 0
    for voice in VOICES:
        speech = synthesize(["kitap", "atacak", "bakkal", "sepet"], voice)
        x, ms = speech.audio, speech.sample_rate // 1000
        for before, stop in zip(speech.phones[:-1], speech.phones[1:]):
            if stop.label in {"p", "t", "k"} and before.label in {"a", "i", "e"}:
                start = int(round(stop.start_s * speech.sample_rate))
                vowel = level_db(x[start - 25 * ms:start - 5 * ms])
                assert level_db(x[start + ms:start + 15 * ms]) < vowel - 15, voice.variant
                assert level_db(x[start - 5 * ms:start]) > -50, voice.variant  # it sounds up to it
                checked += 1
    assert checked >= 15


def test_a_vowel_and_its_lengthening_share_the_span_evenly():
    from pipeline.speech.alignment import split_lengthening

    def tier(spans):
        edges = np.cumsum([0.0] + [d for _, d in spans])
        return [Interval(float(a), float(b), lab) for (lab, _), a, b in zip(spans, edges, edges[1:])]
    # "dağ": a + ğ found as 0.15 s + 0.03 s: halves of 0.18 s
    got = split_lengthening(tier([("sil", 0.2), ("d", 0.05), ("a", 0.15), ("G1", 0.03), ("sil", 0.1)]))
    assert [iv.label for iv in got] == ["sil", "d", "a", "G1", "sil"]
    np.testing.assert_allclose([got[2].end_s - got[2].start_s, got[3].end_s - got[3].start_s], 0.09)
    assert got[2].start_s == pytest.approx(0.25) and got[3].end_s == pytest.approx(0.43)
    # "ağa": a, ğ and the same vowel again: thirds
    got = split_lengthening(tier([("sil", 0.1), ("a", 0.05), ("G1", 0.05), ("a", 0.2), ("b", 0.1)]))
    np.testing.assert_allclose([iv.end_s - iv.start_s for iv in got[1:4]], 0.1)
    # "değil": ğ between front vowels is the glide [j], left as found; so is every other phone
    spans = [("sil", 0.1), ("d", 0.05), ("e", 0.1), ("G1", 0.04), ("i", 0.08), ("l", 0.06)]
    assert split_lengthening(tier(spans)) == tier(spans)


def test_refinement_moves_a_boundary_to_where_the_frames_change(rng):
    from pipeline.speech.alignment import refine_boundaries
    from pipeline.speech.hmm import MODELS, initial_transitions
    from pipeline.speech.hmm import HMMSet as Models

    d, n_states = 3, 3 * len(MODELS)
    means = rng.normal(0, 3, (n_states, 1, d))
    trans, sp = initial_transitions(len(MODELS), sil_index=MODELS.index("sil"))
    hmm = Models(models=MODELS, means=means, variances=np.ones((n_states, 1, d)),
                 weights=np.ones((n_states, 1)), transitions=trans, sp_transitions=sp,
                 variance_floor=np.full(d, 0.01))
    # frames every 5 ms: "a" (its last state's mean) until 0.3025 s, then "m" (its first state's)
    times = 0.0125 + 0.005 * np.arange(120)
    true_edge = (times[58] + times[59]) / 2
    x = np.where((times < true_edge)[:, None], means[hmm.state("a", 2), 0], means[hmm.state("m", 0), 0])
    x = x + rng.normal(0, 0.3, x.shape)
    phones = [Interval(0.0, 0.1, "sil"), Interval(0.1, true_edge - 0.015, "a"),
              Interval(true_edge - 0.015, 0.5, "m"), Interval(0.5, 0.6, "sil")]
    got = refine_boundaries(phones, times, x, hmm, radius_s=0.02)
    assert got[1].end_s == pytest.approx(true_edge) and got[2].start_s == pytest.approx(true_edge)
    assert got[0].start_s == 0.0 and got[-1].end_s == 0.6
    assert all(a.end_s == b.start_s for a, b in zip(got, got[1:]))
    # out of reach (radius 5 ms): it moves only as far as it may, towards the change
    near = refine_boundaries(phones, times, x, hmm, radius_s=0.005)
    assert near[1].end_s == pytest.approx(true_edge - 0.010)


def test_refinement_brings_boundaries_closer_to_the_speech_engine_timings(speech_set):
    from pipeline.speech.alignment import fine_features
    items, utts, hmm = speech_set
    plain, refined = [], []
    for (speech, audio, f), u in zip(items, utts):
        truth = _truth_alignment(speech)
        kw = dict(duration_s=speech.duration_s, words=[w.text for w in speech.words])
        fine = fine_features(audio, {"dither": 0.0})       # the fixture's features: no dither
        assert fine.values.shape[1] == 13 and np.allclose(np.diff(fine.times_s), 0.005)
        for out, extra in ((plain, {}), (refined, {"fine": fine})):
            got = align_features(f.times_s, f.values, hmm, u.phones_per_word, **kw, **extra)
            out.append(boundary_errors(truth, got)[0])
    before, after = summarize_errors(np.concatenate(plain)), summarize_errors(np.concatenate(refined))
    assert after.within_10ms > before.within_10ms + 0.02
    assert after.within_20ms >= before.within_20ms - 0.01


def test_boundary_calibration_on_real_speech_helps_held_out_sentences(speech_set):
    """Calibrated on the truth of 5 sentences of every voice, the aligner's boundaries on the
    other 5 sentences come closer to the speech engine's timings."""
    from dataclasses import replace

    from pipeline.speech.boundary_calibration import learn_calibration
    items, utts, hmm = speech_set
    got = [align_features(f.times_s, f.values, hmm, u.phones_per_word, duration_s=s.duration_s)
           for (s, _, f), u in zip(items, utts)]
    labelled = [k for k in range(len(items)) if k % 10 < 5]
    cal = learn_calibration([(f"{k}", _truth_alignment(items[k][0]), got[k]) for k in labelled])
    calibrated = replace(hmm, calibration=cal.to_json())
    held_out = [k for k in range(len(items)) if k % 10 >= 5]

    def score(model, calibrate=True):
        e = np.concatenate([boundary_errors(_truth_alignment(items[k][0]), align_features(
            items[k][2].times_s, items[k][2].values, model, utts[k].phones_per_word,
            duration_s=items[k][0].duration_s, calibrate=calibrate))[0] for k in held_out])
        return summarize_errors(e)

    before, after = score(hmm), score(calibrated)
    assert score(calibrated, calibrate=False).within_20ms == before.within_20ms
    print(f"held out: {100 * before.within_20ms:.1f} % -> {100 * after.within_20ms:.1f} % within 20 ms, "
          f"mean error {before.mean_signed_ms:+.1f} -> {after.mean_signed_ms:+.1f} ms")
    assert after.within_20ms >= before.within_20ms + 0.03
    assert after.median_abs_ms < before.median_abs_ms


def test_align_corpus_calibrates_from_labelled_textgrids_and_cli(tmp_path, speech_set, capsys):
    from app.cli import main
    from pipeline.speech.boundary_calibration import BoundaryCalibration
    from pipeline.speech.hmm import load_hmm
    items, _, hmm = speech_set
    corpus, truth = _write_corpus(tmp_path, items, bad=False)
    labelled = ["spk01/u001", "spk02/u001"]
    summary = align_corpus(corpus, tmp_path / "out", model=hmm, calibrate_from=truth,
                           calibrate_utterances=labelled, save_model=tmp_path / "cal")
    assert summary.n_aligned == 4 and summary.calibration.utterances == tuple(labelled)
    saved = BoundaryCalibration.from_json(load_hmm(tmp_path / "cal").calibration)
    assert saved.offsets == pytest.approx(summary.calibration.offsets, abs=1e-6)
    assert saved.n_boundaries > 40
    # the labelled utterances themselves: calibrated boundaries fit their labels better
    plain = align_corpus(corpus, tmp_path / "plain", model=hmm)
    assert plain.calibration is None
    cal_ev = evaluate_alignments(truth, tmp_path / "out", exclude=["spk01/u002", "spk02/u002"])
    plain_ev = evaluate_alignments(truth, tmp_path / "plain", exclude=["spk01/u002", "spk02/u002"])
    assert cal_ev.n_files == 2 and cal_ev.median_abs_ms < plain_ev.median_abs_ms
    # (the mean signed error is no test: the aligner's is near 0, early and late cancelling)
    assert cal_ev.mean_abs_ms < plain_ev.mean_abs_ms
    assert cal_ev.within_20ms > plain_ev.within_20ms
    with pytest.raises(FacelabError, match="no labelled TextGrid"):
        align_corpus(corpus, tmp_path / "x", model=hmm, calibrate_from=tmp_path / "out",
                     calibrate_utterances=["spk09/u001"])
    with pytest.raises(FacelabError, match="not a folder"):
        align_corpus(corpus, tmp_path / "x", model=hmm, calibrate_from=tmp_path / "missing")
    # the command line: learn from every TextGrid in the folder, then a held-out evaluation
    only = tmp_path / "labels"
    (only / "spk01").mkdir(parents=True)
    (only / "spk01" / "u001.TextGrid").write_bytes((truth / "spk01" / "u001.TextGrid").read_bytes())
    model = save_hmm(hmm, tmp_path / "small")
    assert main(["align", str(corpus), "--model", str(model), "--out", str(tmp_path / "cli"),
                 "--calibrate", str(only), "--save-model", str(tmp_path / "clical")]) == 0
    out = capsys.readouterr().out
    assert "boundary calibration learned from 1 labelled utterance(s)" in out
    assert main(["align-eval", str(truth), str(tmp_path / "cli"),
                 "--exclude-calibrated", str(tmp_path / "clical.json")]) == 0
    out = capsys.readouterr().out
    assert "leaving out the 1 utterance(s)" in out and re.search(r"^utterances +3$", out, re.M)
    assert main(["align", str(corpus), "--model", str(model), "--out", str(tmp_path / "cli2"),
                 "--calibrate", str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in capsys.readouterr().err


def _tier(*labels_and_ends):
    """An Alignment from (label, end_s) pairs starting at 0."""
    phones, start = [], 0.0
    for label, end in labels_and_ends:
        phones.append(Interval(start, end, label))
        start = end
    return Alignment(tuple(phones), None, start)


def test_boundary_classes_follow_the_manner_of_the_phones_on_both_sides():
    assert boundary_class("sil", "b") == boundary_class("a", "sp") == "pause"
    assert boundary_class("a", "t") == boundary_class("m", "C1") == "stop closure"
    assert boundary_class("t", "a") == boundary_class("k", "s") == "stop release"
    assert boundary_class("a", "s") == boundary_class("S1", "e") == "fricative"
    assert boundary_class("n", "a") == boundary_class("a", "y") == "vowel-sonorant"
    assert boundary_class("l", "m") == boundary_class("a", "G1") == "other"
    classes = {boundary_class(a, b) for a in TR29_LABELS for b in TR29_LABELS}
    assert classes == set(BOUNDARY_CLASSES)


def test_per_class_errors_on_a_hand_made_case():
    truth = _tier(("sil", 0.10), ("b", 0.20), ("a", 0.30), ("n", 0.40), ("a", 0.50), ("sil", 0.60))
    hyp = _tier(("sil", 0.13), ("b", 0.21), ("a", 0.30), ("n", 0.38), ("a", 0.45), ("sil", 0.60))
    errors, classes = classified_boundary_errors(truth, hyp)
    assert classes == ("pause", "stop release", "vowel-sonorant", "vowel-sonorant", "pause")
    np.testing.assert_allclose(errors, [0.03, 0.01, 0.0, -0.02, -0.05], atol=1e-12)
    np.testing.assert_allclose(errors, boundary_errors(truth, hyp)[0])
    by = summarize_by_class(errors, classes)
    assert list(by) == ["pause", "stop release", "vowel-sonorant"]
    assert by["pause"].n_boundaries == 2 and by["pause"].within_20ms == 0.0
    assert by["pause"].within_40ms == 0.5
    assert by["vowel-sonorant"].within_20ms == 1.0 and by["vowel-sonorant"].within_10ms == 0.5
    assert by["stop release"].mean_signed_ms == pytest.approx(10.0)
    with pytest.raises(FacelabError):
        summarize_by_class(errors, classes[:-1])


def test_calibration_split_labels_the_first_sentences_and_scores_the_same_rest_for_every_count():
    labelled, scored = calibration_split(2, 12, (3, 1, 10))
    assert sorted(labelled) == [1, 3, 10]
    assert labelled[1] == [0, 12]
    assert labelled[3] == [0, 1, 2, 12, 13, 14]
    assert labelled[10] == list(range(10)) + list(range(12, 22))
    assert scored == [10, 11, 22, 23]
    assert not set(scored) & set(labelled[10])
    for bad in ((), (0, 3), (12,)):
        with pytest.raises(ValueError):
            calibration_split(2, 12, bad)


def test_a_pause_before_a_stop_is_its_closure_and_a_brief_one_is_no_pause():
    tier = _tier(("sil", 0.10), ("a", 0.20), ("sp", 0.25), ("t", 0.30), ("a", 0.40), ("sp", 0.42),
                 ("n", 0.50), ("sp", 0.60), ("e", 0.70), ("sil", 0.80))
    word_of = [-1, 0, -1, 1, 1, -1, 2, -1, 3, -1]
    phones, words = absorb_pauses(tier.phones, word_of, min_pause_s=0.04)
    assert [(p.label, round(p.start_s, 3), round(p.end_s, 3)) for p in phones] == [
        ("sil", 0.0, 0.1), ("a", 0.1, 0.2), ("t", 0.2, 0.3), ("a", 0.3, 0.41), ("n", 0.41, 0.5),
        ("sp", 0.5, 0.6), ("e", 0.6, 0.7), ("sil", 0.7, 0.8)]
    assert words == [-1, 0, 1, 1, 2, -1, 3, -1]
    # a long pause before a vowel stays; nothing shorter than it is dropped with a 0 minimum
    kept, kept_words = absorb_pauses(tier.phones, word_of, min_pause_s=0.0)
    assert [p.label for p in kept] == ["sil", "a", "t", "a", "sp", "n", "sp", "e", "sil"]
    assert len(kept_words) == len(kept)
