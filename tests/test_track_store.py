"""The 2-D tracks file (pipeline/tracking/track_store.py): round trip, older headers, refusals."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.tracking.track_store import SOURCES, Tracks2D, read_tracks, write_tracks


def _tracks(rng, n: int = 6, m: int = 3) -> Tracks2D:
    px = rng.uniform(0, 640, (2, n, m, 2))
    px[1, 2, 0] = np.nan
    source = np.where(np.isfinite(px).all(axis=3), 0, SOURCES.index("missing")).astype(np.uint8)
    return Tracks2D(("a", "b", "c"), px, rng.uniform(0.5, 1, (2, n, m)), source,
                    rng.uniform(0, 1, m), recording="/rec/take01", extra={"note": "x"})


def _same(a: Tracks2D, b: Tracks2D) -> None:
    assert a.names == b.names and a.recording == b.recording and a.extra == b.extra
    for name in ("px", "score", "source", "confidence"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert getattr(a, name).dtype == getattr(b, name).dtype


def test_tracks_round_trip_exactly(tmp_path, rng):
    tracks = _tracks(rng)
    write_tracks(tracks, tmp_path / "take01")
    header = json.loads((tmp_path / "take01.tracks2d.json").read_text(encoding="utf-8"))
    assert header["format"] == "facelab-tracks2d/1" and header["names"] == ["a", "b", "c"]
    assert header["array_shapes"]["px"] == [2, 6, 3, 2]
    _same(read_tracks(tmp_path / "take01"), tracks)


def test_a_header_from_before_array_shapes_is_read(tmp_path, rng):
    """The header as write_tracks wrote it before the arrays were listed, at a newer minor version."""
    tracks = _tracks(rng)
    write_tracks(tracks, tmp_path / "take01")
    path = tmp_path / "take01.tracks2d.json"
    header = json.loads(path.read_text(encoding="utf-8"))
    old = {k: v for k, v in header.items() if k not in ("arrays", "array_shapes")}
    path.write_text(json.dumps(old | {"format": "facelab-tracks2d/1.1"}), encoding="utf-8")
    _same(read_tracks(tmp_path / "take01"), tracks)
    header["names"] = ["a", "b"]
    del header["array_shapes"]
    path.write_text(json.dumps(header), encoding="utf-8")
    with pytest.raises(FacelabError, match=r"names 2 markers") as info:
        read_tracks(tmp_path / "take01")
    assert info.value.path == str(tmp_path / "take01.tracks2d.npz") and info.value.field == "px"


@pytest.mark.parametrize("fmt, message", [("facelab-tracks2d/2", "version 2"),
                                          ("facelab-labels/1", "not facelab-tracks2d")])
def test_another_format_is_refused_naming_the_file_and_field(tmp_path, rng, fmt, message):
    write_tracks(_tracks(rng), tmp_path / "t")
    path = tmp_path / "t.tracks2d.json"
    path.write_text(json.dumps(json.loads(path.read_text(encoding="utf-8")) | {"format": fmt}),
                    encoding="utf-8")
    with pytest.raises(FacelabError, match=message) as info:
        read_tracks(tmp_path / "t")
    assert info.value.path == str(path) and info.value.field == "format"


def test_missing_files_say_how_to_make_them(tmp_path, rng):
    with pytest.raises(FacelabError, match="facelab track"):
        read_tracks(tmp_path / "none")
    write_tracks(_tracks(rng), tmp_path / "t")
    (tmp_path / "t.tracks2d.npz").unlink()
    with pytest.raises(FacelabError, match="facelab track") as info:
        read_tracks(tmp_path / "t")
    assert info.value.path == str(tmp_path / "t.tracks2d.npz")
