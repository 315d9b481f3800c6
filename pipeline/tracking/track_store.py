"""The 2-D tracks of a take, kept beside its C3D files so that a person can review and correct them.

Consumes a :class:`pipeline.tracking.stereo_tracker.TrackResult` (and the first-frame labeling confidence);
produces ``NAME.tracks2d.npz`` (arrays; loaded with ``allow_pickle=False``) and
``NAME.tracks2d.json`` (format ``facelab-tracks2d/1``, marker names, recording folder, the
arrays' shapes; a JSON header with npz arrays of :mod:`pipeline.formats.versioned`).
This is facelab's own working file, not an interchange format: the C3D and quality CSV files
are what other tools read.

Arrays (N frames, M markers, camera 0 = left, 1 = right):
``px`` (2, N, M, 2) distorted pixel positions, NaN where missing; ``score`` (2, N, M) NCC 0–1;
``source`` (2, N, M) uint8 code of :data:`SOURCES`; ``confidence`` (M,) first-frame labeling.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.versioned import (
    pair_paths,
    read_json_with_arrays,
    write_json_with_arrays,
)

#: The kind of the tracks file: ``format = "facelab-tracks2d/1"``.
KIND = "tracks2d"
#: Quality sources of FORMATS.md §4, in the order of their uint8 codes.
SOURCES = ("tracked", "manual", "interpolated", "missing")
_ARRAYS = ("px", "score", "source", "confidence")
#: Header keys that are not :attr:`Tracks2D.extra`.
_HEADER_KEYS = ("format", "arrays", "array_shapes", "names", "recording", "n_frames", "sources")


@dataclass(frozen=True)
class Tracks2D:
    names: tuple[str, ...]
    px: np.ndarray            # (2, N, M, 2)
    score: np.ndarray         # (2, N, M)
    source: np.ndarray        # (2, N, M) uint8, index into SOURCES
    confidence: np.ndarray    # (M,)
    recording: str = ""       # the recording folder these tracks came from
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.px.shape[1])


def from_track_result(result, *, confidence=None, recording: str = "") -> Tracks2D:
    """Tracks2D of a :class:`pipeline.tracking.stereo_tracker.TrackResult`."""
    px = np.stack([result.left_px, result.right_px]).astype(float)
    score = np.stack([result.score_left, result.score_right]).astype(float)
    source = np.where(np.isfinite(px).all(axis=3), SOURCES.index("tracked"),
                      SOURCES.index("missing")).astype(np.uint8)
    m = px.shape[2]
    conf = np.ones(m) if confidence is None else np.asarray(confidence, dtype=float)
    return Tracks2D(tuple(result.names), px, score, source, conf, recording)


def paths(stem: str | Path) -> tuple[Path, Path]:
    """(npz, json) paths of the tracks of ``stem`` (``OUT/NAME``)."""
    header, arrays = pair_paths(_name(stem))
    return arrays, header


def _name(stem: str | Path) -> Path:
    """``OUT/NAME.tracks2d``, the name both files share."""
    stem = Path(stem)
    return stem.with_name(stem.name + ".tracks2d")


def write_tracks(tracks: Tracks2D, stem: str | Path) -> None:
    """Write ``STEM.tracks2d.npz`` then ``STEM.tracks2d.json``, each atomically."""
    header = {"names": list(tracks.names), "recording": tracks.recording,
              "n_frames": tracks.n_frames, "sources": list(SOURCES), **tracks.extra}
    arrays = {"px": tracks.px, "score": tracks.score, "source": tracks.source,
              "confidence": tracks.confidence}
    write_json_with_arrays(_name(stem), KIND, header, arrays, compressed=True)


def read_tracks(stem: str | Path) -> Tracks2D:
    """Read what :func:`write_tracks` wrote; clear errors for missing or foreign files."""
    npz, meta = paths(stem)
    for p in (npz, meta):
        if not p.is_file():
            raise FacelabError("not found (run `facelab track` on the take first)", path=p)
    info, arrays = read_json_with_arrays(meta, KIND, what="tracks file")
    missing = [k for k in _ARRAYS if k not in arrays]
    if missing:
        raise FacelabError(f"lacks the tracks' arrays {', '.join(missing)}", path=npz)
    names = info.get("names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FacelabError(f"is {names!r}; expected a list of marker names", path=meta, field="names")
    px, score, source, conf = (arrays[k] for k in _ARRAYS)
    if px.ndim != 4 or px.shape[2] != len(names):
        raise FacelabError(f"px has shape {px.shape}; its JSON names {len(names)} markers, so "
                           f"(2, frames, {len(names)}, 2) was expected", path=npz, field="px")
    extra = {k: v for k, v in info.items() if k not in _HEADER_KEYS}
    return Tracks2D(tuple(names), px, score, source, conf, str(info.get("recording", "")), extra)
