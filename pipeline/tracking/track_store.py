"""The 2-D tracks of a take, kept beside its C3D files so that a person can review and correct them.

Consumes a :class:`pipeline.tracking.stereo_tracker.TrackResult` (and the first-frame labeling confidence);
produces ``NAME.tracks2d.npz`` (arrays; loaded with ``allow_pickle=False``) and
``NAME.tracks2d.json`` (format ``facelab-tracks2d/1``, marker names, recording folder, shapes).
This is facelab's own working file, not an interchange format: the C3D and quality CSV files
are what other tools read.

Arrays (N frames, M markers, camera 0 = left, 1 = right):
``px`` (2, N, M, 2) distorted pixel positions, NaN where missing; ``score`` (2, N, M) NCC 0–1;
``source`` (2, N, M) uint8 code of :data:`SOURCES`; ``confidence`` (M,) first-frame labeling.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.core.atomic import atomic_path, write_text_atomic
from pipeline.core.errors import FacelabError

KIND = "facelab-tracks2d/1"
#: Quality sources of FORMATS.md §4, in the order of their uint8 codes.
SOURCES = ("tracked", "manual", "interpolated", "missing")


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

    def source_names(self) -> np.ndarray:
        """(2, N, M) array of source strings."""
        return np.array(SOURCES)[self.source]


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
    stem = Path(stem)
    return stem.with_name(stem.name + ".tracks2d.npz"), stem.with_name(stem.name + ".tracks2d.json")


def write_tracks(tracks: Tracks2D, stem: str | Path) -> None:
    """Write ``STEM.tracks2d.npz`` and ``STEM.tracks2d.json`` atomically."""
    npz, meta = paths(stem)
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, px=tracks.px, score=tracks.score, source=tracks.source,
                                confidence=tracks.confidence)
    write_text_atomic(meta, json.dumps({"format": KIND, "names": list(tracks.names),
                                        "recording": tracks.recording,
                                        "n_frames": tracks.n_frames, "sources": list(SOURCES),
                                        **tracks.extra}, indent=2, ensure_ascii=False))


def read_tracks(stem: str | Path) -> Tracks2D:
    """Read what :func:`write_tracks` wrote; clear errors for missing or foreign files."""
    npz, meta = paths(stem)
    for p in (npz, meta):
        if not p.is_file():
            raise FacelabError("not found (run `facelab track` on the take first)", path=p)
    try:
        info = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise FacelabError(f"is not readable JSON ({error})", path=meta) from None
    fmt = info.get("format", "")
    kind, _, version = str(fmt).rpartition("/")
    if kind != KIND.split("/")[0] or not version.isdigit() or int(version) > 1:
        raise FacelabError(f"has format {fmt!r}; this facelab reads {KIND}", path=meta,
                           field="format")
    with np.load(npz, allow_pickle=False) as data:
        px, score, source, conf = (data[k] for k in ("px", "score", "source", "confidence"))
    names = tuple(info["names"])
    if px.shape[2] != len(names):
        raise FacelabError(f"holds {px.shape[2]} markers but its JSON names {len(names)}",
                           path=npz)
    extra = {k: v for k, v in info.items()
             if k not in ("format", "names", "recording", "n_frames", "sources")}
    return Tracks2D(names, px, score, source, conf, info.get("recording", ""), extra)
