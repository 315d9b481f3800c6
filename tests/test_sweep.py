"""End to end on a tiny synthetic corpus: ``evaluate_corpus`` (FORMATS.md §9), the Figure 9
sweep (its shape, and its values equal to per-N synthesis), and the two CLI commands."""
from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile

from pipeline.formats.evaluation import read_evaluation, validate_evaluation
from tests.fixtures.sweep_corpus import FPS, write_tone_corpus


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    """spk01 (audio-visual, 12 utterances, 9 train / 3 test) and spk02 (audio-only, its visual
    truth given), phones with distinct spectra and mouth shapes, linear coarticulation."""
    return write_tone_corpus(tmp_path_factory.mktemp("tiny") / "corpus", n_utterances=12, n_test=3)


@pytest.fixture(scope="module")
def model(tiny_corpus):
    from pipeline.codebook.model import train_model
    from pipeline.codebook.params import CodebookParams

    return train_model(tiny_corpus, params=CodebookParams(n_pcs=6))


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
            one = synthesize_utterance(model, audio, measured.alignment, n_frames=n_frames,
                                       params=model.settings.override(top_n=n, context=context))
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
    from pipeline.evaluation.sweep import read_sweep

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
    data = read_sweep(sweep_json)
    assert data["format"] == "facelab-sweep/1" and data["tops"] == [1, 2, 3]
    assert json.loads(sweep_json.read_text(encoding="utf-8")) == data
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

    report = evaluate_corpus(tiny_corpus, model=model, params=model.settings.override(knot_factor_m=6))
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
    at_5 = model.settings.override(knot_factor_m=5)
    one = synthesize_utterance(model, audio, m.alignment, params=at_5, n_frames=m.times_s.size)
    np.testing.assert_allclose(one.pcs_smoothed, smooth_pcs(one.pcs_raw, one.speech, knot_factor_m=5),
                               atol=1e-12)
    many = synthesize_tops(model, audio, m.alignment, context=3, tops=(6,), n_frames=m.times_s.size,
                           params=at_5)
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


def test_sweep_file_round_trip_and_refusals(tmp_path):
    """write_sweep / read_sweep: the facelab-sweep/1 document back as written; a bad table, a
    report of another kind and a broken file are refused naming the file and the field."""
    from pipeline.core.errors import FacelabError
    from pipeline.evaluation.sweep import read_sweep, write_sweep

    table = [[0.5, None]]
    report = {"format": "facelab-sweep/1", "corpus": "c", "contexts": [3], "tops": [1, 6],
              "n_pcs": 6, "knot_factor_m": 3, "utterances": {"train": 1, "test": 1},
              "pm": {s: table for s in ("train_raw", "train_smoothed", "test_raw", "test_smoothed")}}
    path = write_sweep(report, tmp_path / "sweep.json")
    assert read_sweep(path) == report
    text = path.read_text(encoding="utf-8")
    assert text.startswith('{\n  "format": "facelab-sweep/1"')
    for change, field in (({"pm": report["pm"] | {"test_raw": [[0.5]]}}, "pm.test_raw"),
                          ({"tops": 6}, "tops"), ({"format": "facelab-eval/1"}, "format"),
                          ({"pm": report["pm"] | {"test_raw": [[2.0, None]]}}, "pm.test_raw")):
        path.write_text(json.dumps(report | change), encoding="utf-8")
        with pytest.raises(FacelabError) as info:
            read_sweep(path)
        assert (info.value.path, info.value.field) == (str(path), field)
    path.write_text("{", encoding="utf-8")
    with pytest.raises(FacelabError, match="not UTF-8 JSON"):
        read_sweep(path)
    with pytest.raises(FacelabError, match="pm.test_smoothed"):
        write_sweep(report | {"pm": report["pm"] | {"test_smoothed": []}}, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()
