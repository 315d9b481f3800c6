"""Evaluation reports (FORMATS.md §9): round trip through json, refusals naming the key."""
from __future__ import annotations

import copy
import json

import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.evaluation import read_evaluation, validate_evaluation, write_evaluation
from tests.fixtures.formats import sample_report


def test_round_trip(tmp_path):
    report = sample_report()
    path = tmp_path / "results" / "evaluation.json"
    write_evaluation(report, path)
    assert json.loads(path.read_text(encoding="utf-8")) == report          # independent reader
    assert read_evaluation(path) == report


def test_format_is_filled_in_and_null_correlation_allowed(tmp_path):
    report = sample_report()
    del report["format"]
    report["cc_pc"]["test_smoothed"][2] = None         # an undefined correlation (constant signal)
    write_evaluation(report, tmp_path / "e.json")
    assert read_evaluation(tmp_path / "e.json")["format"] == "facelab-eval/1"


def _broken(change):
    report = copy.deepcopy(sample_report())
    change(report)
    return report


@pytest.mark.parametrize("change, field, words", [
    (lambda r: r.pop("pm"), "pm", "missing"),
    (lambda r: r["pm"].pop("test_raw"), "pm.test_raw", "missing"),
    (lambda r: r["pm"].update(test_raw=1.3), "pm.test_raw", r"\[-1, 1\]"),
    (lambda r: r["face_points"]["lip_z"].update(train_raw="high"), "face_points.lip_z.train_raw", "correlation"),
    (lambda r: r["cc_pc"]["test_smoothed"].pop(), "cc_pc.test_smoothed", "n_pcs = 5"),
    (lambda r: r["cc_pc"]["test_smoothed"].__setitem__(1, float("nan")), "cc_pc.test_smoothed[1]", "nan"),
    (lambda r: r.update(top_n=0), "top_n", "≥ 1"),
    (lambda r: r["utterances"].update(test=2.5), "utterances.test", "integer"),
    (lambda r: r["rmse_mm"].update(test_smoothed=-1.0), "rmse_mm.test_smoothed", "≥ 0"),
    (lambda r: r["speakers"]["spk02"].update(pm_test_smoothed=2.0), "speakers.spk02.pm_test_smoothed", "1]"),
    (lambda r: r.update(format="facelab-eval/2"), "format", "version 2"),
    (lambda r: r.update(format="facelab-corpus/1"), "format", "not facelab-eval"),
])
def test_refusals_name_the_key(tmp_path, change, field, words):
    report = _broken(change)
    path = tmp_path / "e.json"
    with pytest.raises(FacelabError, match=words) as info:
        validate_evaluation(report, path)
    assert info.value.field == field and info.value.path == str(path)
    with pytest.raises(FacelabError):
        write_evaluation(report, path)
    assert not path.exists()


def test_read_refuses_bad_json_and_nan(tmp_path):
    path = tmp_path / "e.json"
    path.write_text("{not json", encoding="utf-8")
    with pytest.raises(FacelabError, match="not valid JSON"):
        read_evaluation(path)
    report = sample_report()
    report["pm"]["test_raw"] = float("nan")
    path.write_text(json.dumps(report), encoding="utf-8")            # Python writes NaN; we refuse it
    with pytest.raises(FacelabError, match="nan") as info:
        read_evaluation(path)
    assert info.value.field == "pm.test_raw"
    with pytest.raises(FacelabError, match="does not exist"):
        read_evaluation(tmp_path / "none.json")


@pytest.mark.parametrize("content", ["[" * 100_000, '{"n_pcs": ' + "9" * 5000 + "}", "\udcff"])
def test_json_python_cannot_parse_gives_a_facelab_error(tmp_path, content):
    """Nesting deeper than Python's recursion limit, an integer over its digit limit, not UTF-8."""
    (tmp_path / "eval.json").write_bytes(content.encode("utf-8", "surrogateescape"))
    with pytest.raises(FacelabError) as info:
        read_evaluation(tmp_path / "eval.json")
    assert info.value.path == str(tmp_path / "eval.json")
