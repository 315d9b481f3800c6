"""C3D trajectories and quality CSV (FORMATS.md §4): round trips checked with ezc3d directly."""
from __future__ import annotations

import csv

import ezc3d
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.trajectories import (
    Quality,
    Trajectories,
    read_c3d,
    read_quality_csv,
    write_c3d,
    write_quality_csv,
)

LABELS = ("forehead_left", "forehead_right", "nose_bridge", "lip_upper_mid")


@pytest.fixture
def trajectories() -> Trajectories:
    rng = np.random.default_rng(0)
    positions = rng.normal(0, 40, (12, len(LABELS), 3))
    positions[3, 1] = np.nan
    positions[7:9, 3] = np.nan
    return Trajectories(labels=LABELS, positions_mm=positions, rate_hz=30.0)


def test_c3d_round_trip(tmp_path, trajectories):
    path = tmp_path / "u001.c3d"
    write_c3d(trajectories, path)
    back = read_c3d(path)
    assert back.labels == LABELS and back.rate_hz == 30.0
    # C3D stores float32: compare to that precision; NaN exactly where it was
    np.testing.assert_allclose(back.positions_mm, trajectories.positions_mm, rtol=1e-6, atol=1e-4)
    np.testing.assert_array_equal(np.isnan(back.positions_mm), np.isnan(trajectories.positions_mm))
    np.testing.assert_allclose(back.times_s, np.arange(12) / 30.0)


def test_c3d_contract_seen_by_ezc3d(tmp_path, trajectories):
    path = tmp_path / "u001.raw.c3d"
    write_c3d(trajectories, path)
    raw = ezc3d.c3d(str(path))
    point = raw["parameters"]["POINT"]
    assert list(point["UNITS"]["value"]) == ["mm"] and list(point["LABELS"]["value"]) == list(LABELS)
    assert point["RATE"]["value"][0] == 30.0 and raw["header"]["points"]["frame_rate"] == 30.0
    residuals = raw["data"]["meta_points"]["residuals"][0]          # (M, T)
    missing = np.isnan(trajectories.positions_mm).any(axis=2).T
    np.testing.assert_array_equal(residuals < 0, missing)
    np.testing.assert_array_equal(residuals[missing], -1.0)
    np.testing.assert_allclose(raw["data"]["points"][:3, 0, 0], trajectories.positions_mm[0, 0], rtol=1e-6)


def test_c3d_in_metres_is_converted(tmp_path):
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [60.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("a", "b")
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["m"]
    points = np.ones((4, 2, 3))
    points[:3] = np.arange(18).reshape(3, 2, 3) * 0.01
    c3d["data"]["points"] = points
    c3d.write(str(tmp_path / "m.c3d"))
    back = read_c3d(tmp_path / "m.c3d")
    np.testing.assert_allclose(back.positions_mm, points[:3].transpose(2, 1, 0) * 1000.0, rtol=1e-6)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["inch"]
    c3d.write(str(tmp_path / "in.c3d"))
    with pytest.raises(FacelabError, match="expected 'mm'") as info:
        read_c3d(tmp_path / "in.c3d")
    assert info.value.field == "POINT:UNITS"


def test_c3d_refusals(tmp_path, trajectories):
    with pytest.raises(FacelabError, match="does not exist"):
        read_c3d(tmp_path / "none.c3d")
    (tmp_path / "junk.c3d").write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(FacelabError, match="junk.c3d"):
        read_c3d(tmp_path / "junk.c3d")
    with pytest.raises(FacelabError, match=r"shape \(12, 4, 3\); expected \(T, 3, 3\)"):
        write_c3d(Trajectories(LABELS[:3], trajectories.positions_mm, 30.0), tmp_path / "x.c3d")
    with pytest.raises(FacelabError, match="unique"):
        write_c3d(Trajectories(("a", "a", "b", "c"), trajectories.positions_mm, 30.0), tmp_path / "x.c3d")
    assert not (tmp_path / "x.c3d").exists()


def _quality(seed=0, n_frames=6):
    rng = np.random.default_rng(seed)
    score = rng.uniform(0.5, 1.0, (n_frames, len(LABELS)))
    reproj = rng.uniform(0.0, 1.5, (n_frames, len(LABELS)))
    source = rng.choice(["tracked", "manual", "interpolated"], (n_frames, len(LABELS)))
    score[2, 1] = reproj[2, 1] = np.nan
    source[2, 1] = "missing"
    return Quality(score=score, reproj_px=reproj, source=source, labels=LABELS)


def test_quality_round_trip(tmp_path):
    quality = _quality()
    path = tmp_path / "u001.quality.csv"
    write_quality_csv(quality, path)
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["frame", "marker", "score", "reproj_px", "source"]
    assert len(rows) == 6 * len(LABELS)
    row = rows[2 * len(LABELS) + 1]
    assert (row["frame"], row["marker"], row["score"], row["source"]) == ("2", LABELS[1], "", "missing")
    back = read_quality_csv(path, labels=LABELS)
    np.testing.assert_array_equal(back.score, quality.score)
    np.testing.assert_array_equal(back.reproj_px, quality.reproj_px)
    np.testing.assert_array_equal(back.source, quality.source)
    assert read_quality_csv(path).labels == LABELS


def test_quality_refusals(tmp_path):
    path = tmp_path / "q.quality.csv"
    path.write_text("frame,marker,score,reproj_px,source\n0,nose_bridge,0.9,0.2,guessed\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="'guessed' is not one of") as info:
        read_quality_csv(path)
    assert info.value.field == "line 2"
    path.write_text("frame,marker,score,reproj_px,source\n0,chin,0.9,0.2,tracked\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="'chin'"):
        read_quality_csv(path, labels=LABELS)
    q = _quality()
    with pytest.raises(FacelabError, match="outside 0–1"):
        write_quality_csv(Quality(q.score * 2, q.reproj_px, q.source, LABELS), path)
