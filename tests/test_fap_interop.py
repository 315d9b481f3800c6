"""Interoperability of .fap files: every real player file in ../shared/interop/fap/ reads with
its variant named, and facelab's files pass the parsing rules of Xface, Greta, visage and VREng
(MPEG4.md §5.2–5.5, re-implemented here as small independent parsers)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.formats.fap import fap_text, read_fap, write_fap
from pipeline.formats.faps import FAP_MAX, FAP_MIN, N_FAPS, FapSequence

INTEROP = Path(__file__).resolve().parents[2] / "shared" / "interop" / "fap"
FILES = sorted(INTEROP.glob("*.fap")) if INTEROP.is_dir() else []
needs_interop = pytest.mark.skipif(not FILES, reason=f"no interop files at {INTEROP}")


@pytest.fixture
def rng():
    return np.random.default_rng(4242)


# --- the real files ----------------------------------------------------------------------

def _expected_features(name: str) -> set[str]:
    if "xface" in name:
        return {"crlf", "trailing-space"}
    if "greta" in name:
        return {"69-mask", "spaced-name"}
    if name.endswith(("jag.fap",)):
        return {"v2.0", "tabs", "crlf"}
    if name.endswith("eyes.fap"):
        return {"v2.0", "frames-from-1"}
    return set()


def _raw_pairs(path: Path) -> list[tuple[list[str], list[str]]]:
    """(mask tokens, value tokens) per frame by plain splitting — the reference."""
    lines = [ln.split() for ln in path.read_text(encoding="latin-1").splitlines() if ln.strip()]
    body = lines[1:]
    return list(zip(body[0::2], body[1::2]))


@needs_interop
@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_every_interop_file_reads(path):
    seq, info = read_fap(path)
    header = path.read_text(encoding="latin-1").splitlines()[0].split()
    assert info.version == header[0] and info.n_frames == int(header[-1])
    assert info.fps == float(header[-2]) and info.name == " ".join(header[1:-2])
    assert seq.n_frames == info.n_frames and seq.values.shape == (info.n_frames, N_FAPS)
    assert _expected_features(path.name) <= set(info.variant.split("+"))
    assert info.variant != "standard"
    divisor = 20.0 if info.version == "2.0" else 1.0
    pairs = _raw_pairs(path)
    assert len(pairs) == info.n_frames
    for k in (0, len(pairs) // 2, len(pairs) - 1):
        mask_tokens, value_tokens = pairs[k]
        present = [j for j, t in enumerate(mask_tokens[:N_FAPS]) if t == "1"]
        want = np.array([float(v) for v in value_tokens[1:1 + len(present)]]) / divisor
        np.testing.assert_array_equal(seq.values[k, present], want)
        assert all(seq.mask[j] for j in present)
    assert not seq.values[:, ~seq.mask].any()


@needs_interop
def test_named_examples():
    greta = next(p for p in FILES if "greta" in p.name)
    seq, info = read_fap(greta)
    assert seq.fap_numbers == (19, 20, 21, 22) and info.name == "AU Interpolation_1111.fap"
    eyes = next(p for p in FILES if p.name.endswith("eyes.fap"))
    seq, info = read_fap(eyes)
    assert info.first_frame == 1 and info.fps == 2.0
    np.testing.assert_array_equal(seq.values[-1, 18:22], np.array([-500, -500, 100, 100]) / 20)


# --- variants built here -----------------------------------------------------------------

MASK = " ".join("1" if i in (2, 50) else "0" for i in range(68))


@pytest.mark.parametrize("text, feature, jaw", [
    (f"# a comment\n# another\n2.1 x 25 1\n{MASK}\n0 10 -4\n", "comments", 10.0),
    (f"2.1 x 25 1\n\n{MASK}\n\n0 10 -4\n", "blank-lines", 10.0),
    (f"2.1 x 25 1\n{MASK}\n0 10.5 -4\n", "float-values", 10.5),
    (f"2.1 x 25 1\n{MASK.replace(' ', chr(9))}\n0\t10\t-4\t\n", "tabs", 10.0),
    (f"2.0 x 25 1\n{MASK}\n0 200 -80\n", "v2.0", 10.0),
    (f"2.2 x 25 1\n{MASK}\n0 10 -4\n", "v2.2", 10.0),
    (f"2.1 x 24.5 1\n{MASK}\n0 10 -4\n", "float-fps", 10.0),
    (f"2.1 x 25 1\n{MASK}\n1 10 -4\n", "frames-from-1", 10.0),
    (f"2.1 x 25 1\r\n{MASK}\r\n0 10 -4\r\n", "crlf", 10.0),
    (f"2.1 x 25 1\n{MASK}\n0 10 -4", "no-final-newline", 10.0),
])
def test_variants_are_read_and_named(tmp_path, text, feature, jaw):
    path = tmp_path / "v.fap"
    path.write_bytes(text.encode())
    seq, info = read_fap(path)
    assert feature in info.variant.split("+")
    assert seq.fap_numbers == (3, 51) and seq.values[0, 2] == jaw


# --- facelab's files under each player's rules ----------------------------------------------

def _xface(text: str) -> np.ndarray:
    """Xface FAPFile::open: a token stream; the frame number indexes the frame array."""
    tokens = text.split()
    float(tokens[0])
    _name, fps, n = tokens[1], float(tokens[2]), int(tokens[3])
    assert fps > 0
    out, at = np.zeros((n, N_FAPS)), 4
    while at < len(tokens):
        mask = [int(t) for t in tokens[at:at + 68]]
        assert len(mask) == 68
        row = int(tokens[at + 68])
        assert 0 <= row < n
        at += 69
        for i in np.flatnonzero(mask):
            width = 4 if i == 0 else 6 if i == 1 else 1
            out[row, i] = float(tokens[at])
            at += width
    return out


def _greta(text: str) -> np.ndarray:
    """Greta: first line ignored, then strict line pairs, Integer.parseInt everywhere."""
    lines = text.split("\n")
    assert lines[-1] == ""
    lines = lines[1:-1]
    out = []
    for mask_line, values_line in zip(lines[0::2], lines[1::2]):
        mask = [int(t) == 1 for t in mask_line.split()]
        values = iter(values_line.split())
        frame = np.zeros(N_FAPS)
        assert int(next(values)) == len(out)
        for i, m in enumerate(mask):
            if m:
                frame[i] = int(next(values))
        assert next(values, None) is None
        out.append(frame)
    return np.array(out).reshape(-1, N_FAPS)


def _visage(text: str) -> np.ndarray:
    """visage / MPEG-4 reference encoder: fscanf %f %s %d %d, then %d per token."""
    tokens = text.split()
    version = float(tokens[0])
    assert abs(version - 2.1) < 0.01 or abs(version - 2.2) < 0.01
    int(tokens[2]), int(tokens[3])
    at, out, last = 4, [], -1
    while at < len(tokens):
        mask = [int(t) for t in tokens[at:at + 68]]
        n = int(tokens[at + 68])
        assert n >= last
        last, at = n, at + 69
        frame = np.zeros(N_FAPS)
        for i in np.flatnonzero(mask):
            frame[i] = int(tokens[at])
            at += 1
        out.append(frame)
    return np.array(out).reshape(-1, N_FAPS)


def _vreng(text: str) -> np.ndarray:
    """VREng: fgets (last char overwritten), '#' skipped, strtok on spaces, 2.0 ÷ 20."""
    lines = [ln[:-1] + " " for ln in text.splitlines(keepends=True) if not ln.startswith("#")]
    header = lines[0].split(" ")
    assert header[0].startswith(("2.0", "2.1"))
    divisor = 20.0 if header[0].startswith("2.0") else 1.0
    frames = int(header[3])
    out = np.zeros((frames, N_FAPS))
    for k in range(frames):
        tokens = [t for t in (lines[1 + 2 * k] + lines[2 + 2 * k]).split(" ") if t]
        mask, rest = [int(t) for t in tokens[:68]], tokens[68:]
        row = int(rest[0])
        for j, i in enumerate(np.flatnonzero(mask)):
            out[row, i] = float(rest[1 + j]) / divisor
    return out


@pytest.mark.parametrize("player", [_xface, _greta, _visage, _vreng],
                         ids=["xface", "greta", "visage", "vreng"])
def test_players_read_facelab_files(tmp_path, rng, player):
    n = 9
    mask = rng.random(N_FAPS) < 0.6
    mask[:2] = False
    values = rng.integers(FAP_MIN.astype(int), FAP_MAX.astype(int) + 1, (n, N_FAPS)).astype(float)
    values[:, ~mask] = 0.0
    values[:, :2] = 0.0
    seq = FapSequence(fps=25.0, values=values, mask=mask)
    path = write_fap(seq, tmp_path / "demo.fap")
    text = path.read_bytes().decode("ascii")
    assert text == fap_text(seq, name="demo")
    np.testing.assert_array_equal(player(text), values)
