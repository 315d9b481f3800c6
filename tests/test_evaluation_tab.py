"""GUI test of the Evaluation tab on a tiny synthetic study: evaluation and sweep as jobs,
exported tables hold the numbers of `facelab evaluate`, Figure 9 has one curve per context
level and split, PNG / SVG export."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from app.tabs.evaluation import EvaluationTab
from pipeline.evaluation.sweep import read_sweep
from pipeline.study.layout import StudyLayout
from tests.fixtures.studies import build_tiny_study

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return build_tiny_study(tmp_path_factory.mktemp("evaluation"))


@pytest.fixture
def tab(qtbot, study, tmp_path, tab_context):
    model, errors = tab_context.model, tab_context.errors

    tab = EvaluationTab(tab_context.context)
    qtbot.addWidget(tab)
    tab.resize(1400, 860)
    tab.show()
    model.open_study(study)
    tab.errors = errors
    return tab


def _rows(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.reader(handle))


def _number(cell: str):
    return float(cell) if cell else None


def test_exported_tables_hold_the_numbers_of_facelab_evaluate(tab, study, tmp_path):
    from app.cli import main

    tab.evaluate_button.click()
    assert not tab.errors
    written = study / "results" / "evaluation.json"
    assert written.is_file() and tab.report is not None
    cli_json = tmp_path / "cli.json"
    assert main(["evaluate", str(study / "corpus"), "--model",
                 str(study / "results" / "model" / "codebook.json"), "--json", str(cli_json)]) == 0
    reference = json.loads(cli_json.read_text(encoding="utf-8"))
    files = {p.name: p for p in tab.export_tables(tmp_path / "tables")}
    table1 = dict((name, _number(v)) for name, v in _rows(files["table1.csv"])[1:])
    for name, key in (("Training data (raw)", "train_raw"), ("Training data (smoothed)", "train_smoothed"),
                      ("Test data (raw)", "test_raw"), ("Test data (smoothed)", "test_smoothed")):
        assert table1[name] == reference["pm"][key]
    assert table1["Baseline triphone mean (test, smoothed)"] == \
        reference["baselines"]["triphone_mean"]["test_smoothed"]
    table2 = _rows(files["table2.csv"])
    columns = {"Raw test": "test_raw", "Raw train": "train_raw", "Smoothed test": "test_smoothed",
               "Smoothed train": "train_smoothed"}
    points = {"Lower lip (y)": "lower_lip_y", "Upper lip (y)": "upper_lip_y",
              "Whole lip (z)": "lip_z", "Lip corners (x)": "lip_corners_x"}
    for line in table2[1:]:
        for column, cell in zip(table2[0][1:], line[1:]):
            assert _number(cell) == reference["face_points"][points[line[0]]][columns[column]]
    # the on-screen table shows the same numbers (to 4 decimals)
    shown = {tab.table1.item(r, 0).text(): tab.table1.item(r, 1).text()
             for r in range(tab.table1.rowCount())}
    assert shown["Test data (smoothed)"] == f"{reference['pm']['test_smoothed']:.4f}"


def test_sweep_plot_has_one_curve_per_context_and_split_and_exports(tab, study, tmp_path):
    tab.contexts_edit.setText("0,3")
    tab.tops_edit.setText("1..3")
    tab.sweep_button.click()
    assert not tab.errors
    report = read_sweep(StudyLayout(study).sweep_report)
    assert report["contexts"] == [0, 3] and report["tops"] == [1, 2, 3]
    assert set(tab.sweep_curves) == {(c, s) for c in (0, 3) for s in
                                     ("train_raw", "train_smoothed", "test_raw", "test_smoothed")}
    for (c, split), curve in tab.sweep_curves.items():
        x, y = curve.getData()
        np.testing.assert_array_equal(x, [1, 2, 3])
        row = report["pm"][split][report["contexts"].index(c)]
        np.testing.assert_allclose(y, [np.nan if v is None else v for v in row])
    for suffix in ("png", "svg"):
        path = tab.export_plot(tmp_path / f"figure9.{suffix}")
        assert path.is_file() and path.stat().st_size > 1000
    rows = _rows(tab.export_tables(tmp_path / "tables")[-1])
    assert rows[0] == ["Split", "Context", "N=1", "N=2", "N=3"] and len(rows) == 1 + 8
    # a fresh tab on the same study reads both reports back
    tab.reload()
    assert tab.report is not None and len(tab.sweep_curves) == 8


def test_bad_levels_are_refused_with_a_message(tab):
    tab.contexts_edit.setText("0..x")
    tab.sweep_button.click()
    assert "0..x" in tab.status.text() and not tab.errors
