"""End to end on a tiny synthetic corpus: ``evaluate_corpus`` (FORMATS.md §9), the Figure 9
sweep (its shape, and its values equal to per-N synthesis), and the two CLI commands."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile

from pipeline.formats.corpus import write_corpus_manifest, write_split
from pipeline.formats.evaluation import read_evaluation, validate_evaluation
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import Alignment, Interval, write_textgrid
from pipeline.formats.trajectories import Trajectories, write_c3d

LAYOUT = Path(__file__).resolve().parents[1] / "resources" / "markers.toml"
FPS, RATE = 30.0, 16000
PHONES = ("a", "o", "i", "m", "b", "s", "e", "u")


def _utterance(rng, targets, tones, *, stretch: float, pitch: float):
    """Alignment, audio (n,) and speech-marker displacements (T, S, 3) of a random utterance."""
    labels = ["sil"] + list(rng.choice(PHONES, size=7)) + ["sil"]
    durations = rng.uniform(0.09, 0.2, size=len(labels)) * stretch
    durations[[0, -1]] = 0.25
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    phones = tuple(Interval(float(edges[i]), float(edges[i + 1]), lab) for i, lab in enumerate(labels))
    n = int(edges[-1] * RATE)
    t = np.arange(n) / RATE
    audio = 0.003 * rng.normal(size=n)
    for iv in phones:
        if iv.label == "sil":
            continue
        part = (t >= iv.start_s) & (t < iv.end_s)
        for f, amp in tones[iv.label]:
            audio[part] += amp * np.sin(2 * np.pi * f * pitch * t[part] + rng.uniform(0, 6))
    frames = np.arange(int(edges[-1] * FPS)) / FPS
    centres = [(iv.start_s + iv.end_s) / 2 for iv in phones]
    shape = np.array([np.zeros_like(targets["a"]) if iv.label == "sil" else targets[iv.label]
                      for iv in phones])
    disp = np.stack([np.interp(frames, centres, shape[:, k]) for k in range(shape.shape[1])], axis=1)
    return Alignment(phones=phones, words=None, duration_s=float(edges[-1])), audio, disp


def _write(corpus, speaker, uid, alignment, audio, disp, layout, speech, *, c3d=True):
    folder = corpus / speaker
    folder.mkdir(exist_ok=True)
    soundfile.write(folder / f"{uid}.wav", (audio * 0.8).astype(np.float32), RATE)
    (folder / f"{uid}.txt").write_text(f"cümle {uid}\n", encoding="utf-8")
    write_textgrid(alignment, folder / f"{uid}.TextGrid")
    if c3d:
        positions = np.repeat(layout.neutral_mm[None], disp.shape[0], axis=0)
        positions[:, speech] += disp.reshape(disp.shape[0], -1, 3)
        write_c3d(Trajectories(layout.names, positions, FPS), folder / f"{uid}.c3d")


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    """spk01 (audio-visual, 12 utterances, 9 train / 3 test) and spk02 (audio-only, its visual
    truth given), phones with distinct spectra and mouth shapes, linear coarticulation."""
    rng = np.random.default_rng(5)
    corpus = tmp_path_factory.mktemp("tiny") / "corpus"
    corpus.mkdir()
    shutil.copyfile(LAYOUT, corpus / "markers.toml")
    layout = read_markers(LAYOUT)
    speech = layout.speech_indices
    basis = rng.normal(size=(3, speech.size * 3))
    targets = {p: rng.normal(size=3) @ basis * 2.0 for p in PHONES}
    tones = {p: [(rng.uniform(250, 3500), rng.uniform(0.05, 0.3)) for _ in range(3)] for p in PHONES}
    ids = [f"u{i:03d}" for i in range(1, 13)]
    for uid in ids:
        sentence_rng = np.random.default_rng(int(uid[1:]))
        state = sentence_rng.bit_generator.state
        for speaker, stretch, pitch in (("spk01", 1.0, 1.0), ("spk02", 1.15, 1.08)):
            sentence_rng.bit_generator.state = state        # same sentence, another voice
            alignment, audio, disp = _utterance(sentence_rng, targets, tones, stretch=stretch,
                                                pitch=pitch)
            _write(corpus, speaker, uid, alignment, audio, disp, layout, speech)
    write_c3d(Trajectories(layout.names, layout.neutral_mm[None], FPS), corpus / "spk01" / "neutral.c3d")
    write_corpus_manifest(corpus, av_speaker="spk01", fps=FPS)
    write_split(corpus, train_ids=ids[:9], test_ids=ids[9:])
    return corpus


@pytest.fixture(scope="module")
def model(tiny_corpus):
    from pipeline.codebook.model import train_model

    return train_model(tiny_corpus, n_pcs=6)


def test_evaluate_corpus_report_validates_and_makes_sense(tiny_corpus, model, tmp_path):
    from pipeline.evaluation.report import evaluate_corpus
    from pipeline.formats.evaluation import write_evaluation

    fractions = []
    report = evaluate_corpus(tiny_corpus, model=model, progress=lambda f, m="": fractions.append(f))
    validate_evaluation(report)
    assert report["utterances"] == {"train": 9, "test": 3}
    assert report["n_pcs"] == 6 and len(report["cc_pc"]["test_smoothed"]) == 6
    pm = report["pm"]
    assert pm["train_raw"] > pm["test_raw"] - 0.05      # train is the easier set
    assert pm["test_smoothed"] > 0.5
    assert set(report["speakers"]) == {"spk02"}
    assert report["speakers"]["spk02"]["pm_test_smoothed"] > 0.3
    assert report["baselines"]["phone_mean"]["test_raw"] > 0.5   # phones fix the mouth here
    assert report["rmse_mm"]["test_smoothed"] > 0
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    write_evaluation(report, tmp_path / "report.json")
    assert read_evaluation(tmp_path / "report.json")["pm"] == pm


def test_sweep_matches_per_n_synthesis_and_has_figure9_shape(tiny_corpus, model):
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.core.audio import load_audio
    from pipeline.evaluation.report import load_measured
    from pipeline.evaluation.sweep import sweep, synthesize_tops, validate_sweep
    from pipeline.formats.corpus import read_corpus

    corpus = read_corpus(tiny_corpus)
    measured = load_measured(corpus, "spk01", corpus.test_ids[0], model)
    audio = load_audio(measured.audio_path)
    n_frames = measured.times_s.shape[0]
    tops = (1, 3, 7)
    for context in (0, 2):
        many = synthesize_tops(model, audio, measured.alignment, context=context, tops=tops,
                               n_frames=n_frames)
        for n in tops:
            one = synthesize_utterance(model, audio, measured.alignment, top_n=n, context=context,
                                       n_frames=n_frames)
            np.testing.assert_allclose(many[n][0], one.pcs_raw, atol=1e-10)
            np.testing.assert_allclose(many[n][1], one.pcs_smoothed, atol=1e-10)
    report = sweep(tiny_corpus, contexts=(0, 3), tops=(1, 2, 6), model=model)
    validate_sweep(report)
    assert report["contexts"] == [0, 3] and report["tops"] == [1, 2, 6]
    for split in ("train_raw", "train_smoothed", "test_raw", "test_smoothed"):
        assert np.array(report["pm"][split], dtype=float).shape == (2, 3)
    # N = 1 at full context on training data finds the utterance's own entry: near-perfect
    assert report["pm"]["train_raw"][1][0] > 0.9
    assert report["pm"]["train_raw"][1][0] >= report["pm"]["train_raw"][1][2] - 1e-9


def test_cli_evaluate_and_sweep(tiny_corpus, model, tmp_path, capsys):
    from app.cli import main
    from app.commands.sweep import parse_levels
    from pipeline.codebook.model import save_model

    assert parse_levels("1..12") == tuple(range(1, 13))
    assert parse_levels("1,2,6") == (1, 2, 6)
    assert parse_levels("0,2..4") == (0, 2, 3, 4)
    path = save_model(model, tmp_path / "model")
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(tiny_corpus), "--model", str(path), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Table 1" in text and "Table 2" in text and "phone_mean" in text and "spk02" in text
    assert read_evaluation(out)["top_n"] == 6
    sweep_json = tmp_path / "sweep.json"
    assert main(["sweep", str(tiny_corpus), "--model", str(path), "--context", "1,3", "--top", "1..3",
                 "--json", str(sweep_json)]) == 0
    data = json.loads(sweep_json.read_text(encoding="utf-8"))
    assert data["format"] == "facelab-sweep/1" and data["tops"] == [1, 2, 3]
    assert "PM test smoothed" in capsys.readouterr().out


def test_knot_spacing_is_a_parameter_of_evaluate_and_sweep(tiny_corpus, model):
    """m reaches the synthesis and the report; the re-smoothing table agrees with a run at that
    m; smoothing the measured PCs themselves keeps them (nearly) intact at fine knots and removes
    more of them as the knots get sparser."""
    from pipeline.codebook.smoothing import smooth_pcs
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.core.audio import load_audio
    from pipeline.evaluation.diagnostics import KNOT_FACTORS
    from pipeline.evaluation.report import evaluate_corpus, load_measured
    from pipeline.evaluation.sweep import synthesize_tops
    from pipeline.formats.corpus import read_corpus

    report = evaluate_corpus(tiny_corpus, model=model, knot_factor_m=6)
    validate_evaluation(report)
    assert report["knot_factor_m"] == 6
    knots = report["smoothing_knots"]
    assert report["pm"]["test_smoothed"] == pytest.approx(
        knots["test_smoothed"][KNOT_FACTORS.index(6)], abs=1e-6)
    measured = knots["measured_test"]
    assert measured[0] > 0.97 and all(v <= 1.0 for v in measured)
    assert measured[-1] < measured[0]
    assert len(report["cc_pc"]["test_raw"]) == report["n_pcs"]
    assert set(report["face_point_motion"]) == set(report["face_points"])
    assert all(v["std_mm"] > v["jitter_mm"] > 0 for v in report["face_point_motion"].values())

    corpus = read_corpus(tiny_corpus)
    m = load_measured(corpus, "spk01", corpus.test_ids[0], model)
    audio = load_audio(m.audio_path)
    one = synthesize_utterance(model, audio, m.alignment, knot_factor_m=5, n_frames=m.times_s.size)
    np.testing.assert_allclose(one.pcs_smoothed, smooth_pcs(one.pcs_raw, one.speech, knot_factor_m=5),
                               atol=1e-12)
    many = synthesize_tops(model, audio, m.alignment, context=3, tops=(6,), n_frames=m.times_s.size,
                           knot_factor_m=5)
    np.testing.assert_allclose(many[6][1], one.pcs_smoothed, atol=1e-10)


def test_speaker_study_with_one_voice_compares_equal_codebooks(tiny_corpus):
    """With a single audio-only voice, holding it out leaves the audio-visual speaker alone: the
    multi- and the single-speaker codebooks are the same, and so are their PMs."""
    from tools.speaker_study import corpus_study, format_table, summarize

    study = corpus_study(tiny_corpus)
    row = study["held_out"]["spk02"]
    assert row["multi_speakers"] == ["spk01"]
    assert row["multi"]["utterances"] == 3
    assert row["multi"]["pm_test_smoothed"] == pytest.approx(row["single"]["pm_test_smoothed"], abs=1e-12)
    summary = summarize([study])
    assert summary["mean_gain"] == pytest.approx(0.0, abs=1e-12) and not summary["passed"]
    assert "spk02" in format_table({"data": "test", "studies": [study], "summary": summary})


def test_truth_corpus_is_reproducible_and_consistent(tmp_path):
    """Two builds of the speaker study's truth corpus (each in a fresh process, as the tool
    does) are identical, and every utterance's files agree: trajectory frames cover the audio at
    30 fps, the phone timing spans the audio, the splits follow FORMATS.md §6's default rule."""
    from pipeline.formats.corpus import default_split, read_corpus
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.formats.trajectories import read_c3d
    from tools.speaker_study import build_in_fresh_process

    a = build_in_fresh_process(tmp_path / "a", utterances=3, voices=1, seed=11)
    b = build_in_fresh_process(tmp_path / "b", utterances=3, voices=1, seed=11)
    corpus = read_corpus(a)
    assert corpus.av_speaker == "spk01" and set(corpus.speakers) == {"spk01", "spk02"}
    assert (corpus.train_ids, corpus.test_ids) == default_split(["u001", "u002", "u003"])
    for speaker in ("spk01", "spk02"):
        for uid in ("u001", "u002", "u003"):
            ours = read_c3d(a / speaker / f"{uid}.c3d")
            np.testing.assert_array_equal(ours.positions_mm, read_c3d(b / speaker / f"{uid}.c3d").positions_mm)
            audio, rate = soundfile.read(a / speaker / f"{uid}.wav")
            np.testing.assert_array_equal(audio, soundfile.read(b / speaker / f"{uid}.wav")[0])
            duration = audio.shape[0] / rate
            assert ours.positions_mm.shape[0] == int(np.ceil(duration * FPS - 1e-9))
            assert np.isfinite(ours.positions_mm).all()
            alignment = read_textgrid(a / speaker / f"{uid}.TextGrid")
            assert alignment.phones[0].start_s == 0.0
            assert alignment.phones[-1].end_s == pytest.approx(duration, abs=1e-6)


def test_choice_on_validation_never_reads_the_test_split(tiny_corpus, monkeypatch):
    """C and N are chosen on the last quarter of the train split, with a model fitted on the
    rest; the test utterances are never loaded."""
    import pipeline.evaluation.sweep as sweep_module
    from pipeline.formats.corpus import read_corpus

    corpus = read_corpus(tiny_corpus)
    loaded = []
    real = sweep_module.load_measured
    monkeypatch.setattr(sweep_module, "load_measured",
                        lambda c, s, u, m: loaded.append(u) or real(c, s, u, m))
    choice = sweep_module.choose_on_validation(tiny_corpus, contexts=(1, 3), tops=(1, 4))
    assert choice["validation_ids"] == sorted(corpus.train_ids)[-2:]
    assert set(loaded) == set(choice["validation_ids"]) and not set(loaded) & set(corpus.test_ids)
    assert choice["sweep"]["pm"]["train_smoothed"] == [[None, None], [None, None]]
    best = max(v for row in choice["sweep"]["pm"]["test_smoothed"] for v in row)
    assert choice["pm_validation"] == pytest.approx(best)
    assert (choice["context"], choice["top_n"]) in {(1, 1), (1, 4), (3, 1), (3, 4)}
