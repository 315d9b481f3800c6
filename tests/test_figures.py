"""pipeline.evaluation.figures: Figure 10 data against synthesis and the C3D, the tables against the §9
report, Figure 9 series against the sweep report, CSV round trips; on a tiny synthetic study."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from tests.fixtures.studies import build_tiny_study


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return build_tiny_study(tmp_path_factory.mktemp("figures"))


@pytest.fixture(scope="module")
def model(study):
    from pipeline.codebook.model import load_model

    return load_model(study / "results" / "model" / "codebook")


@pytest.fixture(scope="module")
def report(study, model):
    from pipeline.evaluation.report import evaluate_corpus

    return evaluate_corpus(study / "corpus", model=model)


def test_utterance_trajectories_match_synthesis_and_c3d(study, model):
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.core.audio import load_audio
    from pipeline.evaluation.figures import channel_series, figure10_channels, utterance_trajectories
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.formats.trajectories import read_c3d

    corpus = study / "corpus"
    fractions = []
    data = utterance_trajectories(corpus, "spk01", "u002", model,
                                  progress=lambda f, m="": fractions.append(f))
    traj = read_c3d(corpus / "spk01" / "u002.c3d")
    synth = synthesize_utterance(model, load_audio(corpus / "spk01" / "u002.wav"),
                                 read_textgrid(corpus / "spk01" / "u002.TextGrid"),
                                 n_frames=traj.positions_mm.shape[0])
    np.testing.assert_allclose(data.times_s, traj.times_s)
    channels = figure10_channels(data)
    assert [c for _, c in channels] == ["lip_upper_mid y", "lip_lower_mid y"]
    for _, channel in channels:
        name = channel.split()[0]
        i, j = model.layout_names.index(name), traj.labels.index(name)
        original, raw, smoothed = channel_series(data, channel)
        np.testing.assert_allclose(original, traj.positions_mm[:, j, 1] - model.neutral_mm[i, 1])
        np.testing.assert_allclose(raw, synth.positions_raw_mm[:, i, 1] - model.neutral_mm[i, 1])
        np.testing.assert_allclose(smoothed, synth.positions_mm[:, i, 1] - model.neutral_mm[i, 1])
    original, raw, _ = channel_series(data, "PC 2")
    np.testing.assert_allclose(raw, synth.pcs_raw[:, 1])
    assert fractions[-1] == pytest.approx(1.0)
    with pytest.raises(FacelabError, match="PC 99"):
        channel_series(data, "PC 99")
    with pytest.raises(FacelabError, match="no utterance"):
        utterance_trajectories(corpus, "spk01", "u999", model)


def test_contributing_entries_weights_sum_to_one(study, model):
    from pipeline.codebook.context_codebook import MAX_CONTEXT, PHONES
    from pipeline.evaluation.figures import contributing_entries, utterance_trajectories

    data = utterance_trajectories(study / "corpus", "spk02", "u003", model)
    assert data.has_truth
    debug = data.weights_debug
    for frame in range(0, data.times_s.shape[0], 7):
        rows = contributing_entries(data, frame, model.codebook, context=2)
        assert len(rows) == model.settings.top_n
        assert sum(r["weight"] for r in rows) == pytest.approx(1.0)
        assert [r["entry"] for r in rows] == list(debug.entries[frame])
        centre = PHONES[model.codebook.contexts[rows[0]["entry"], MAX_CONTEXT]]
        assert rows[0]["context"].split(" | ")[1] == centre
        scores = [r["score"] for r in rows]
        assert scores == sorted(scores, reverse=True)


def _read_csv(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.reader(handle))


def test_tables_and_csv_hold_the_report_numbers(report, tmp_path):
    from pipeline.evaluation.figures import table1_rows, table2_rows, write_csv

    header, rows = table1_rows(report)
    lines = _read_csv(write_csv(header, rows, tmp_path / "t1.csv"))
    assert lines[0] == ["Test condition", "PM"]
    values = {name: (float(v) if v else None) for name, v in lines[1:]}
    assert values["Test data (smoothed)"] == report["pm"]["test_smoothed"]
    assert values["Training data (raw)"] == report["pm"]["train_raw"]
    assert values["Baseline phone mean (test, raw)"] == report["baselines"]["phone_mean"]["test_raw"]
    assert values["Speaker spk02 (test, smoothed)"] == report["speakers"]["spk02"]["pm_test_smoothed"]
    header, rows = table2_rows(report)
    lines = _read_csv(write_csv(header, rows, tmp_path / "t2.csv"))
    splits = {"Raw test": "test_raw", "Raw train": "train_raw", "Smoothed test": "test_smoothed",
              "Smoothed train": "train_smoothed"}
    keys = {"Lower lip (y)": "lower_lip_y", "Upper lip (y)": "upper_lip_y", "Whole lip (z)": "lip_z",
            "Lip corners (x)": "lip_corners_x"}
    assert len(lines) == 5
    for line in lines[1:]:
        for column, cell in zip(lines[0][1:], line[1:]):
            expected = report["face_points"][keys[line[0]]][splits[column]]
            assert (float(cell) if cell else None) == expected


def test_figure9_series_follow_the_sweep_report(study, model):
    from pipeline.evaluation.figures import figure9_rows, figure9_series
    from pipeline.evaluation.sweep import sweep

    result = sweep(study / "corpus", contexts=(0, 2), tops=(1, 3), model=model)
    series = figure9_series(result)
    assert len(series) == 2 * 4
    for c, split, tops, pm in series:
        row = result["pm"][split][result["contexts"].index(c)]
        np.testing.assert_array_equal(tops, [1, 3])
        np.testing.assert_array_equal(pm, [np.nan if v is None else v for v in row])
    header, rows = figure9_rows(result)
    assert header == ["Split", "Context", "N=1", "N=3"] and len(rows) == 8
    json.dumps(rows)                                    # plain numbers
