"""Evaluation reports (FORMATS.md §9): the JSON that ``facelab evaluate`` writes.

Consumes and produces a plain ``dict`` (the JSON object). :func:`validate_evaluation` checks
keys, types and ranges: correlations lie in [−1, 1] (``null`` where undefined, e.g. a constant
signal), counts are non-negative integers, ``cc_pc.test_smoothed`` has ``n_pcs`` values.
Keys beyond those of §9 are kept and not checked (a later minor version may add some).
"""
from __future__ import annotations

import json
import math
from os import PathLike
from pathlib import Path
from typing import Any, NoReturn

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.common import check_format, format_string, read_text_file, require_file

KIND = "eval"
SPLITS = ("train_raw", "train_smoothed", "test_raw", "test_smoothed")
FACE_POINTS = ("lower_lip_y", "upper_lip_y", "lip_z", "lip_corners_x")
BASELINES = ("phone_mean", "triphone_mean")


def _fail(message: str, path: str | PathLike | None, field: str) -> NoReturn:
    raise FacelabError(message, path=path, field=field)


def _table(obj: dict[str, Any], key: str, path: str | PathLike | None, where: str = "") -> dict[str, Any]:
    field = f"{where}.{key}" if where else key
    if key not in obj:
        _fail("is missing", path, field)
    if not isinstance(obj[key], dict):
        _fail(f"is {obj[key]!r}; expected an object", path, field)
    return obj[key]


def _count(obj: dict[str, Any], key: str, path: str | PathLike | None, where: str = "", minimum: int = 0) -> int:
    field = f"{where}.{key}" if where else key
    value = obj.get(key)
    if key not in obj:
        _fail("is missing", path, field)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        _fail(f"is {value!r}; expected an integer ≥ {minimum}", path, field)
    return value


def _correlation(value: object, path: str | PathLike | None, field: str) -> None:
    if value is None:
        return
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        _fail(f"is {value!r}; expected a correlation (a number in [-1, 1]) or null", path, field)
    if not -1.0 - 1e-9 <= value <= 1.0 + 1e-9:
        _fail(f"is {value!r}; a correlation must lie in [-1, 1]", path, field)


def _correlations(obj: dict, keys, path, where: str, *, required: bool = True) -> None:
    for key in keys:
        if key not in obj:
            if required:
                _fail("is missing", path, f"{where}.{key}")
            continue
        _correlation(obj[key], path, f"{where}.{key}")


def validate_evaluation(obj: object, path: str | PathLike | None = None) -> None:
    """Check an evaluation report against FORMATS.md §9; raise :class:`FacelabError` if bad."""
    if not isinstance(obj, dict):
        _fail(f"is a JSON {type(obj).__name__}; expected an object", path, "(top level)")
    check_format(obj.get("format"), KIND, path=path)
    if not isinstance(obj.get("corpus"), str):
        _fail(f"is {obj.get('corpus')!r}; expected the corpus path as a string", path, "corpus")
    _count(obj, "context_level", path)
    _count(obj, "top_n", path, minimum=1)
    n_pcs = _count(obj, "n_pcs", path, minimum=1)
    utterances = _table(obj, "utterances", path)
    _count(utterances, "train", path, "utterances")
    _count(utterances, "test", path, "utterances")
    _correlations(_table(obj, "pm", path), SPLITS, path, "pm")
    cc = _table(obj, "cc_pc", path).get("test_smoothed")
    if not isinstance(cc, list) or len(cc) != n_pcs:
        _fail(f"has {len(cc) if isinstance(cc, list) else repr(cc)} values; expected a list of "
              f"n_pcs = {n_pcs}", path, "cc_pc.test_smoothed")
    for i, value in enumerate(cc):
        _correlation(value, path, f"cc_pc.test_smoothed[{i}]")
    face = _table(obj, "face_points", path)
    for name in FACE_POINTS:
        _correlations(_table(face, name, path, "face_points"), SPLITS, path, f"face_points.{name}")
    rmse = _table(obj, "rmse_mm", path).get("test_smoothed")
    if not isinstance(rmse, (int, float)) or isinstance(rmse, bool) or not math.isfinite(rmse) or rmse < 0:
        _fail(f"is {rmse!r}; expected a distance ≥ 0 in mm", path, "rmse_mm.test_smoothed")
    if "speakers" in obj:
        for speaker, entry in _table(obj, "speakers", path).items():
            if not isinstance(entry, dict):
                _fail(f"is {entry!r}; expected an object", path, f"speakers.{speaker}")
            _correlations(entry, ("pm_test_smoothed",), path, f"speakers.{speaker}")
    if "baselines" in obj:
        baselines = _table(obj, "baselines", path)
        for name in BASELINES:
            if name in baselines:
                _correlations(_table(baselines, name, path, "baselines"), ("test_raw", "test_smoothed"),
                              path, f"baselines.{name}")


def write_evaluation(obj: dict, path: str | PathLike) -> None:
    """Validate ``obj`` and write it as UTF-8 JSON (indented; no NaN), atomically.

    A missing ``format`` key is filled in with ``facelab-eval/1``.
    """
    obj = {"format": format_string(KIND), **obj}
    validate_evaluation(obj, path)
    write_text_atomic(path, json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False) + "\n")


def read_evaluation(path: str | PathLike) -> dict:
    """Read and validate an evaluation report."""
    path = require_file(Path(path), what="evaluation report")
    text = read_text_file(path)
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:        # not JSON; a huge integer; deep nesting
        raise FacelabError(f"is not valid JSON: {str(exc)[:200]}", path=path) from None
    validate_evaluation(obj, path)
    return obj
