"""The .fap writer and reader (pipeline/formats/fap.py): exact round trips, the file's shape
per FORMATS.md §8, the variants the reader accepts, and messages naming the bad line."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.formats.fap import fap_text, read_fap, write_fap
from pipeline.formats.faps import FAP_MAX, FAP_MIN, N_FAPS, FapSequence


@pytest.fixture
def rng():
    return np.random.default_rng(7001)


def _random_sequence(rng, n_frames=12, fps=25.0, p_mask=0.5, p_nan=0.0) -> FapSequence:
    mask = rng.random(N_FAPS) < p_mask
    mask[:2] = False
    lo, hi = FAP_MIN.astype(int), FAP_MAX.astype(int)
    values = rng.integers(lo, hi + 1, size=(n_frames, N_FAPS)).astype(float)
    values[rng.random(values.shape) < p_nan] = np.nan
    values[:, ~mask] = 0.0
    values[:, :2] = 0.0
    return FapSequence(fps=fps, values=values, mask=mask)


def _assert_same(a: FapSequence, b: FapSequence) -> None:
    assert a.fps == b.fps
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.values, b.values)      # NaN at the same places


def test_round_trip_is_exact(tmp_path, rng):
    seq = _random_sequence(rng, n_frames=30, p_nan=0.05)
    path = write_fap(seq, tmp_path / "take one.fap")
    back, info = read_fap(path)
    _assert_same(seq, back)
    assert (info.version, info.name, info.fps, info.n_frames) == ("2.1", "take_one", 25.0, 30)
    assert info.variant == "standard" and info.first_frame == 0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 8), fps=st.integers(1, 120),
       p=st.floats(0.0, 1.0))
def test_round_trip_property(tmp_path_factory, seed, n, fps, p):
    seq = _random_sequence(np.random.default_rng(seed), n_frames=n, fps=float(fps), p_mask=p,
                           p_nan=0.1)
    path = write_fap(seq, tmp_path_factory.mktemp("fap") / "x.fap")
    back, info = read_fap(path)
    carried = seq.mask & np.isfinite(seq.values).any(axis=0)     # an all-NaN FAP is absent
    expected = np.where(carried, seq.values, 0.0)
    _assert_same(FapSequence(fps=seq.fps, values=expected, mask=carried), back)
    assert info.n_frames == n


def test_file_follows_the_contract(rng):
    seq = _random_sequence(rng, n_frames=5, p_nan=0.1)
    text = fap_text(seq, name="a b\tc")
    assert text.endswith("\n") and "\r" not in text and "\t" not in text
    lines = text.split("\n")[:-1]
    assert lines[0] == "2.1 a_b_c 25 5" and len(lines) == 1 + 2 * 5
    assert all(line.strip() and not line.startswith("#") for line in lines)
    for k in range(5):
        mask = lines[1 + 2 * k].split(" ")
        values = lines[2 + 2 * k].split(" ")
        assert len(mask) == 68 and set(mask) <= {"0", "1"} and mask[:2] == ["0", "0"]
        assert int(values[0]) == k and len(values) == 1 + mask.count("1")
        assert all(v.lstrip("-").isdigit() for v in values)
        want = [int(seq.values[k, j]) for j in range(68) if mask[j] == "1"]
        assert [int(v) for v in values[1:]] == want
        present = seq.mask & np.isfinite(seq.values[k])
        assert mask == ["1" if p else "0" for p in present]


def test_writer_clips_rounds_and_refuses_fractional_fps(tmp_path):
    values = np.zeros((2, N_FAPS))
    mask = np.zeros(N_FAPS, bool)
    mask[[2, 50]] = True
    values[0, 2], values[1, 2] = 5000.0, -7.0        # open_jaw: max 1080, unidirectional
    values[0, 50], values[1, 50] = 12.4, -12.6
    back, _ = read_fap(write_fap(FapSequence(25.0, values, mask), tmp_path / "c.fap"))
    np.testing.assert_array_equal(back.values[:, 2], [1080.0, 0.0])
    np.testing.assert_array_equal(back.values[:, 50], [12.0, -13.0])
    target = tmp_path / "keep.fap"
    target.write_text("old\n")
    with pytest.raises(FacelabError, match="whole number"):
        write_fap(FapSequence(29.97, values, mask), target)
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_high_level_faps_round_trip_on_request(tmp_path, rng):
    seq = _random_sequence(rng, n_frames=4)
    viseme = rng.integers(0, 15, size=(4, 4))
    expression = rng.integers(0, 7, size=(4, 6))
    full = FapSequence(seq.fps, seq.values, seq.mask | np.r_[True, True, np.zeros(66, bool)],
                       viseme=viseme, expression=expression)
    back, info = read_fap(write_fap(full, tmp_path / "h.fap", high_level=True))
    np.testing.assert_array_equal(back.viseme, viseme)
    np.testing.assert_array_equal(back.expression, expression)
    assert back.mask[0] and back.mask[1] and "high-level" in info.variant
    plain, info = read_fap(write_fap(full, tmp_path / "p.fap"))
    assert plain.viseme is None and not plain.mask[:2].any() and info.variant == "standard"


def _write(tmp_path, text: str, name="bad.fap"):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8"))
    return path


MASK3 = " ".join("1" if i in (2, 3, 4) else "0" for i in range(68))   # FAPs 3, 4, 5


@pytest.mark.parametrize("body, line, words", [
    (f"2.1 x 25 2\n{MASK3}\n0 1 2 3\n{MASK3}\n1 1 2\n", 5, "short value line"),
    (f"2.1 x 25 2\n{MASK3}\n0 1 2 3\n{MASK3}\n1 1 2 3 4\n", 5, "long value line"),
    (f"2.1 x 25 2\n{MASK3}\n1 1 2 3\n{MASK3}\n0 1 2 3\n", 5, "out of order"),
    (f"2.1 x 25 2\n{MASK3}\n0 1 2 3\n{MASK3}\n0 1 2 3\n", 5, "out of order"),
    (f"2.1 x 25 3\n{MASK3}\n0 1 2 3\n{MASK3}\n1 1 2 3\n", 1, "header says 3 frames"),
    (f"2.1 x 25 1\n{MASK3}\n0 1 2 3\n{MASK3}\n1 1 2 3\n", 1, "header says 1 frames"),
    (f"2.1 x 25 2\n{MASK3}\n0 1 2 3\n{MASK3}\n3 1 2 3\n", 5, "consecutive"),
    (f"2.1 x 25 1\n{MASK3} 0 0\n0 1 2 3\n", 2, "mask line has 70"),
    (f"2.1 x 25 1\n{MASK3.replace('1', '2', 1)}\n0 1 2 3\n", 2, "not 0 or 1"),
    (f"2.1 x 25 1\n{MASK3}\n0 1 two 3\n", 3, "not a number"),
    (f"2.1 x 25 2\n{MASK3}\n0 1 2 3\n{MASK3}\n", 4, "without a values line"),
    (f"3.0 x 25 1\n{MASK3}\n0 1 2 3\n", 1, "version"),
    ("2.1 x 25\n", 1, "fields"),
    ("", 1, "empty"),
])
def test_malformed_files_name_the_line(tmp_path, body, line, words):
    path = _write(tmp_path, body)
    with pytest.raises(FacelabError) as info:
        read_fap(path)
    assert info.value.path == str(path) and info.value.field == f"line {line}"
    assert words in info.value.message


def test_line_numbers_count_comment_lines(tmp_path):
    path = _write(tmp_path, f"# made by hand\n2.1 x 25 1\n# a note\n{MASK3}\n0 1 2\n")
    with pytest.raises(FacelabError) as info:
        read_fap(path)
    assert info.value.field == "line 5"


def test_missing_file(tmp_path):
    with pytest.raises(FacelabError, match="cannot read"):
        read_fap(tmp_path / "none.fap")
