"""C3D trajectories and quality CSV (FORMATS.md §4): round trips checked with ezc3d directly."""
from __future__ import annotations

import csv

import ezc3d
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.formats.c3d_check import check_c3d_bytes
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


# --- the C3D pre-parser (issue #16): ezc3d segfaults or spins on some of these files ---------

def _entry_data(data: bytes, name: bytes, nth: int = 0) -> int:
    """Byte offset of the data of the ``nth`` parameter called ``name`` (as ezc3d writes them)."""
    at = (data[0] - 1) * 512 + 4
    seen = 0
    while data[at]:
        n_name = abs(int.from_bytes(data[at:at + 1], "little", signed=True))
        offset_at = at + 2 + n_name
        if data[at + 1] < 128 and data[at + 2:offset_at] == name:        # a parameter
            if seen == nth:
                n_dims = data[offset_at + 3]
                return offset_at + 4 + n_dims
            seen += 1
        at = offset_at + int.from_bytes(data[offset_at:offset_at + 2], "little")
    raise AssertionError(f"no parameter {name!r}")


@pytest.fixture
def no_ezc3d(monkeypatch):
    """Call it after writing the file: from then on ezc3d must not see it (the pre-parser
    refuses it first)."""
    def refuse(*args, **kwargs):
        raise AssertionError("ezc3d was given a file the pre-parser should have refused")
    return lambda: monkeypatch.setattr(ezc3d, "c3d", refuse)


def test_a_c3d_cut_short_is_refused(tmp_path, trajectories, no_ezc3d):
    """ezc3d reads a file cut to 60 % silently, as fewer frames."""
    path = tmp_path / "take.c3d"
    write_c3d(trajectories, path)
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * 0.6)])
    no_ezc3d()
    with pytest.raises(FacelabError, match="cut short: 12 frames") as info:
        read_c3d(path)
    assert info.value.field == "POINT:DATA"


def _patch(data: bytes, at: int, value: bytes) -> bytes:
    return data[:at] + value + data[at + len(value):]


@pytest.mark.parametrize("edit, field, words", [
    (lambda d: _patch(d, 0, b"\x00"), "header", "block 0"),
    (lambda d: _patch(d, 1, b"\x51"), "header", "not the C3D key"),
    (lambda d: _patch(d, 0, b"\xff"), "header", "past the end"),
    (lambda d: _patch(d, 512 + 3, b"\x56"), "parameters: processor type", "MIPS"),
    (lambda d: _patch(d, 512 + 5, b"\x00"), "parameters: entry at byte 516", "group id 0"),
    (lambda d: _patch(d, 512 + 4 + 2 + 5, b"\xff\xff"), "parameters: entry at byte 516", "past the end|offset"),
    (lambda d: _patch(d, _entry_data(d, b"USED"), b"\xff\xff"), "POINT:USED", "finite number ≥ 0"),
    (lambda d: _patch(d, _entry_data(d, b"FRAMES"), (30000).to_bytes(2, "little")), "POINT:DATA", "cut short"),
    (lambda d: _patch(d, _entry_data(d, b"FRAMES"), b"\xff\xff"), "POINT:FRAMES", "finite number ≥ 0"),
    (lambda d: _patch(d, _entry_data(d, b"RATIO") , (40000).to_bytes(2, "little")), "ROTATION:RATIO",
     "finite number ≥ 0"),
    (lambda d: _patch(_patch(d, _entry_data(d, b"USED", 3), (7).to_bytes(2, "little")),
                      _entry_data(d, b"RATIO"), (1).to_bytes(2, "little")), "ROTATION", "does not hold"),
    (lambda d: _patch(d, _entry_data(d, b"LABELS") - 3, b"\x00"), "POINT:LABELS", "dimensions"),
])
def test_malformed_headers_and_parameters_are_refused_before_ezc3d(tmp_path, trajectories, no_ezc3d,
                                                                   edit, field, words):
    path = tmp_path / "take.c3d"
    write_c3d(trajectories, path)
    path.write_bytes(edit(path.read_bytes()))
    no_ezc3d()
    with pytest.raises(FacelabError, match=words) as info:
        read_c3d(path)
    assert info.value.field == field and info.value.path == str(path)


def test_a_c3d_with_analog_channels_reads(tmp_path, rng):
    """The pre-parser sizes the data section as ezc3d does, analog samples included."""
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("a", "b")
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["parameters"]["ANALOG"]["RATE"]["value"] = [300.0]
    c3d["parameters"]["ANALOG"]["LABELS"]["value"] = ("emg1", "emg2", "emg3")
    points = np.ones((4, 2, 10))
    points[:3] = rng.normal(0, 10, (3, 2, 10))
    c3d["data"]["points"] = points
    c3d["data"]["analogs"] = rng.normal(0, 1, (1, 3, 30))
    c3d.write(str(tmp_path / "emg.c3d"))
    traj = read_c3d(tmp_path / "emg.c3d")
    assert traj.labels == ("a", "b") and traj.rate_hz == 100.0
    np.testing.assert_allclose(traj.positions_mm, points[:3].transpose(2, 1, 0), rtol=1e-6)
    data = (tmp_path / "emg.c3d").read_bytes()
    end = (int.from_bytes(data[16:18], "little") - 1) * 512 + 10 * (2 * 16 + 3 * 3 * 4)
    (tmp_path / "cut.c3d").write_bytes(data[:end - 4])              # the last analog sample
    with pytest.raises(FacelabError, match="cut short"):
        read_c3d(tmp_path / "cut.c3d")


def test_a_quality_row_far_beyond_the_file_is_refused(tmp_path):
    """One row with frame 10⁹ would ask for hundreds of GiB."""
    path = tmp_path / "take.quality.csv"
    path.write_text("frame,marker,score,reproj_px,source\n0,a,0.9,0.1,tracked\n"
                    "1000000000,a,0.9,0.1,tracked\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="far beyond") as info:
        read_quality_csv(path)
    assert info.value.field == "line 3"
    path.write_text("frame,marker,score,reproj_px,source\n0,a,0.9,0.1,tracked\n"
                    "40,a,0.9,0.1,tracked\n", encoding="utf-8")
    assert read_quality_csv(path).score.shape == (41, 1)              # samples may be left out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.integers(0, 2047), st.integers(0, 255)), min_size=1, max_size=6),
       cut=st.integers(0, 4096))
def test_the_pre_parser_returns_a_layout_or_a_facelab_error_for_any_edit(tmp_path, trajectories, edits, cut):
    """Pure Python, so in process: bytes of a valid file changed anywhere in its header and
    parameters, then cut anywhere."""
    path = tmp_path / "take.c3d"
    if not path.exists():
        write_c3d(trajectories, path)
    data = bytearray(path.read_bytes())
    for at, value in edits:
        if at < len(data):
            data[at] = value
    try:
        layout = check_c3d_bytes(bytes(data[:cut]), path=path)
    except FacelabError:
        return
    assert 8 * layout.n_points * layout.n_frames <= layout.data_bytes <= min(cut, len(data))
