"""Manual corrections of a take's 2-D tracks: small invertible edit values, a crash-safe log, export.

Consumes :class:`pipeline.tracking.track_store.Tracks2D` (the automatic tracks, ``OUT/NAME.tracks2d.*``)
and correction values; produces corrected tracks, the log ``OUT/NAME.corrections.jsonl`` and,
on export, the take's C3D / quality files rebuilt from the corrected tracks (through
:func:`pipeline.tracking.take_tracking.write_products`; corrected samples get the source ``manual``).

A correction is a frozen dataclass: :class:`MoveMarker`, :class:`MarkMissing`,
:class:`InterpolateGap`, :class:`SwapLabels`, :class:`Retrack` (its new samples are computed by
:func:`retrack`, the "ask" step, so that applying it is pure) and :class:`SetSamples` (what
every inverse is: the exact previous values of the cells an edit touched).
``apply(tracks, correction) -> (new_tracks, inverse)``; applying the inverse gives back the
tracks exactly.

The log is JSON lines: a header (``format = facelab-corrections/1`` and a fingerprint of the
automatic tracks), then one line per applied correction — an edit, an undo (its inverse) or a
redo — each written with one ``write`` and fsynced. Replaying every line in order over the
automatic tracks gives the state the session had, so a crash loses at most the edit being
written; a torn last line is dropped (and cut off) on open.

Frame pairs for reviewing are read by :class:`pipeline.core.video_frames.StereoFrames`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.core.video_frames import read_frame
from pipeline.formats.common import check_format, format_string
from pipeline.formats.recording import read_recording
from pipeline.tracking.camera_tracker import CameraTracker, membership_luts
from pipeline.tracking.params import TrackingParams
from pipeline.tracking.take_tracking import write_products
from pipeline.tracking.track_store import SOURCES, Tracks2D

#: The kind of the log's header line: ``format = "facelab-corrections/1"``.
KIND = "corrections"
TRACKED, MANUAL, INTERPOLATED, MISSING = (SOURCES.index(s) for s in SOURCES)


# ------------------------------------------------------------------------------ values

@dataclass(frozen=True)
class MoveMarker:
    """Put ``marker`` at pixel (``x``, ``y``) in ``frame`` of ``camera`` (0 left, 1 right)."""
    camera: int
    frame: int
    marker: int
    x: float
    y: float


@dataclass(frozen=True)
class MarkMissing:
    """Mark ``marker`` missing in ``frames`` of ``camera`` (None: both cameras)."""
    camera: int | None
    frames: tuple[int, ...]
    marker: int


@dataclass(frozen=True)
class InterpolateGap:
    """Fill frames ``first``…``last`` (inclusive) of ``marker`` linearly between the samples at
    ``first - 1`` and ``last + 1`` (which must exist); ``camera`` None: both cameras."""
    camera: int | None
    marker: int
    first: int
    last: int


@dataclass(frozen=True)
class SwapLabels:
    """Exchange markers ``a`` and ``b`` in ``frames`` of ``camera`` (None: both cameras)."""
    camera: int | None
    frames: tuple[int, ...]
    a: int
    b: int


@dataclass(frozen=True, eq=False)
class SetSamples:
    """Set a block of cells: cameras × frames × markers (the inverse of every correction).

    ``px`` (C, F, K, 2) pixels, ``score`` (C, F, K), ``source`` (C, F, K) uint8 codes.
    """
    cameras: tuple[int, ...]
    frames: tuple[int, ...]
    markers: tuple[int, ...]
    px: np.ndarray
    score: np.ndarray
    source: np.ndarray


@dataclass(frozen=True, eq=False)
class Retrack:
    """NCC re-tracking of ``markers`` in ``cameras`` forward from ``from_frame`` (kept as it is)
    to ``last_frame``; the new samples of frames ``from_frame + 1 … last_frame`` are in
    ``samples`` (made by :func:`retrack`)."""
    cameras: tuple[int, ...]
    from_frame: int
    last_frame: int
    markers: tuple[int, ...]
    samples: SetSamples


CORRECTIONS = (MoveMarker, MarkMissing, InterpolateGap, SwapLabels, SetSamples, Retrack)


# ------------------------------------------------------------------------------ apply

def _cams(camera) -> tuple[int, ...]:
    if camera is None:
        return (0, 1)
    if camera not in (0, 1):
        raise FacelabError(f"is {camera!r}; expected 0 (left), 1 (right) or None (both)",
                           field="camera")
    return (int(camera),)


def _check_index(value, size: int, what: str) -> None:
    if not 0 <= int(value) < size:
        raise FacelabError(f"is {value}; the take has {size} {what}s (0…{size - 1})", field=what)


def _block(tracks: Tracks2D, cameras, frames, markers) -> SetSamples:
    """The current values of a block (copies)."""
    ix = np.ix_(list(cameras), list(frames), list(markers))
    return SetSamples(tuple(cameras), tuple(frames), tuple(markers), tracks.px[ix].copy(),
                      tracks.score[ix].copy(), tracks.source[ix].copy())


def _set(tracks: Tracks2D, block: SetSamples) -> Tracks2D:
    px, score, source = tracks.px.copy(), tracks.score.copy(), tracks.source.copy()
    ix = np.ix_(list(block.cameras), list(block.frames), list(block.markers))
    px[ix], score[ix], source[ix] = block.px, block.score, block.source
    return dataclasses.replace(tracks, px=px, score=score, source=source)


def _resolve(tracks: Tracks2D, c) -> SetSamples:
    """The block of new values that correction ``c`` sets."""
    n, m = tracks.n_frames, tracks.px.shape[2]
    if isinstance(c, SetSamples):
        return c
    if isinstance(c, Retrack):
        return c.samples
    if isinstance(c, MoveMarker):
        cams = _cams(c.camera)
        _check_index(c.frame, n, "frame")
        _check_index(c.marker, m, "marker")
        if not (np.isfinite(c.x) and np.isfinite(c.y)):
            raise FacelabError(f"is ({c.x}, {c.y}); a moved marker needs a finite position",
                               field="position")
        block = _block(tracks, cams, (c.frame,), (c.marker,))
        return dataclasses.replace(block, px=np.array([c.x, c.y], float).reshape(1, 1, 1, 2),
                                   source=np.full((1, 1, 1), MANUAL, np.uint8))
    if isinstance(c, MarkMissing):
        cams = _cams(c.camera)
        for f in c.frames:
            _check_index(f, n, "frame")
        _check_index(c.marker, m, "marker")
        block = _block(tracks, cams, c.frames, (c.marker,))
        return dataclasses.replace(block, px=np.full_like(block.px, np.nan),
                                   source=np.full_like(block.source, MISSING))
    if isinstance(c, InterpolateGap):
        return _interpolate(tracks, c)
    if isinstance(c, SwapLabels):
        cams = _cams(c.camera)
        for f in c.frames:
            _check_index(f, n, "frame")
        _check_index(c.a, m, "marker")
        _check_index(c.b, m, "marker")
        if c.a == c.b:
            raise FacelabError(f"swaps marker {c.a} with itself", field="markers")
        block = _block(tracks, cams, c.frames, (c.a, c.b))
        px, score = block.px[:, :, ::-1].copy(), block.score[:, :, ::-1].copy()
        source = np.where(np.isfinite(px).all(axis=3), MANUAL, MISSING).astype(np.uint8)
        return dataclasses.replace(block, px=px, score=score, source=source)
    raise FacelabError(f"is a {type(c).__name__}; expected one of "
                       f"{', '.join(t.__name__ for t in CORRECTIONS)}", field="correction")


def _interpolate(tracks: Tracks2D, c: InterpolateGap) -> SetSamples:
    n = tracks.n_frames
    _check_index(c.marker, tracks.px.shape[2], "marker")
    if not 1 <= c.first <= c.last <= n - 2:
        raise FacelabError(f"is {c.first}…{c.last}; a gap needs a sample before and after it "
                           f"(frames 1…{n - 2})", field="gap")
    cams = _cams(c.camera)
    frames = tuple(range(c.first, c.last + 1))
    block = _block(tracks, cams, frames, (c.marker,))
    px = block.px.copy()
    for i, cam in enumerate(cams):
        before, after = tracks.px[cam, c.first - 1, c.marker], tracks.px[cam, c.last + 1, c.marker]
        if not (np.isfinite(before).all() and np.isfinite(after).all()):
            raise FacelabError(f"camera {cam}, marker {tracks.names[c.marker]!r}: frames "
                               f"{c.first - 1} and {c.last + 1} must both have a position to "
                               "interpolate between", field="gap")
        t = (np.arange(c.first, c.last + 1) - (c.first - 1)) / (c.last + 2 - c.first)
        px[i, :, 0] = before + t[:, None] * (after - before)
    return dataclasses.replace(block, px=px, score=np.full_like(block.score, np.nan),
                               source=np.full_like(block.source, INTERPOLATED))


def apply(tracks: Tracks2D, correction) -> tuple[Tracks2D, SetSamples]:
    """Apply one correction; return the new tracks and the inverse correction.

    Parameters
    ----------
    tracks
        The tracks to correct (not modified).
    correction
        One of :data:`CORRECTIONS`.

    Returns
    -------
    new_tracks, inverse
        ``apply(new_tracks, inverse)[0]`` equals ``tracks`` exactly.
    """
    block = _resolve(tracks, correction)
    inverse = _block(tracks, block.cameras, block.frames, block.markers)
    return _set(tracks, block), inverse


def find_gap(tracks: Tracks2D, camera: int, marker: int, frame: int) -> tuple[int, int] | None:
    """(first, last) of the run of missing samples of ``marker`` around ``frame``, or None."""
    valid = np.isfinite(tracks.px[camera, :, marker]).all(axis=1)
    if valid[frame]:
        return None
    first, last = frame, frame
    while first > 0 and not valid[first - 1]:
        first -= 1
    while last < len(valid) - 1 and not valid[last + 1]:
        last += 1
    return first, last


# ------------------------------------------------------------------------------ re-tracking

def retrack(tracks: Tracks2D, layout, *, from_frame: int, cameras=(0, 1), markers=None,
            last_frame: int | None = None, agree_frames: int = 10, agree_px: float = 0.5,
            params=None, video_paths=None,
            progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Retrack:
    """Re-run NCC tracking forward from a (corrected) frame: the "ask" step of :class:`Retrack`.

    Both cameras' trackers start from the current positions of every marker in ``from_frame``
    (reusing :mod:`pipeline.tracking.stereo_tracker`'s per-camera tracker); the samples of ``markers`` are
    replaced from ``from_frame + 1`` until ``last_frame``, or until the new track has agreed
    with the old one within ``agree_px`` for ``agree_frames`` frames in a row (it rejoined).

    Parameters
    ----------
    tracks : Tracks2D
    layout : MarkerLayout
        The take's marker layout (colour classes).
    from_frame : int
    cameras : tuple of 0 / 1
    markers : sequence of int, optional
        Markers whose samples are replaced (default all).
    last_frame : int, optional
        Last frame re-tracked (default: the take's last).
    agree_frames, agree_px
        Stop rule (0 frames: never stop early), frames and pixels.
    params : TrackingParams, optional
    video_paths : (left, right) paths, optional
        Default: the videos of ``tracks.recording``.
    progress, cancel
        ``progress(fraction, message)``, ``cancel() -> bool``.
    """

    params = params or TrackingParams()
    n, m = tracks.n_frames, tracks.px.shape[2]
    _check_index(from_frame, n, "frame")
    last = n - 1 if last_frame is None else int(last_frame)
    if not from_frame < last < n:
        raise FacelabError(f"is {last}; expected {from_frame + 1}…{n - 1}", field="last_frame")
    markers = tuple(range(m)) if markers is None else tuple(int(k) for k in markers)
    if video_paths is None:
        recording = read_recording(tracks.recording)
        video_paths = (recording.left_path, recording.right_path)
    names = list(layout.colors)
    luts = [membership_luts(layout.colors[c], params) for c in names]
    cls = np.array([names.index(mk.color) for mk in layout.markers], dtype=int)
    frames = tuple(range(from_frame + 1, last + 1))
    block = _block(tracks, tuple(cameras), frames, markers)
    px, score, source = block.px.copy(), block.score.copy(), block.source.copy()
    stops = []
    for i, cam in enumerate(cameras):
        tracker = CameraTracker(tracks.px[cam, from_frame], cls, luts, params)
        capture = cv2.VideoCapture(str(video_paths[cam]))
        try:
            tracker.step(read_frame(capture, from_frame, video_paths[cam]))
            agreed, stop = 0, len(frames)
            for j, f in enumerate(frames):
                check_cancel(cancel)
                ok, image = capture.read()
                if not ok:
                    raise FacelabError(f"has no frame {f} that OpenCV can decode",
                                       path=video_paths[cam])
                new, new_score, _ = tracker.step(image)
                px[i, j], score[i, j] = new[list(markers)], new_score[list(markers)]
                source[i, j] = np.where(np.isfinite(px[i, j]).all(axis=1), TRACKED, MISSING)
                old = tracks.px[cam, f, list(markers)]
                same = (np.linalg.norm(px[i, j] - old, axis=1) <= agree_px) | (
                    ~np.isfinite(px[i, j]).any(axis=1) & ~np.isfinite(old).any(axis=1))
                agreed = agreed + 1 if same.all() else 0
                if progress is not None and j % 10 == 0:
                    progress((i + j / len(frames)) / len(cameras), f"re-tracking frame {f}")
                if agree_frames and agreed >= agree_frames:
                    stop = j + 1
                    break
        finally:
            capture.release()
        stops.append(stop)
        px[i, stop:], score[i, stop:] = block.px[i, stop:], block.score[i, stop:]
        source[i, stop:] = block.source[i, stop:]
    keep = max(stops)
    samples = SetSamples(tuple(cameras), frames[:keep], markers, px[:, :keep], score[:, :keep],
                         source[:, :keep])
    return Retrack(tuple(cameras), int(from_frame), int(from_frame + keep), markers, samples)


# ------------------------------------------------------------------------------ JSON

def _array_json(a: np.ndarray) -> list:
    if a.dtype.kind != "f":
        return a.tolist()
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _array(value, dtype) -> np.ndarray:
    return np.array(value, dtype=dtype)      # None (JSON null) becomes NaN for float


def to_json(correction) -> dict:
    """A JSON-ready dict of a correction (NaN as null; exact float round trip)."""
    if isinstance(correction, SetSamples):
        return {"type": "SetSamples", "cameras": list(correction.cameras),
                "frames": list(correction.frames), "markers": list(correction.markers),
                "px": _array_json(correction.px), "score": _array_json(correction.score),
                "source": _array_json(correction.source)}
    if isinstance(correction, Retrack):
        return {"type": "Retrack", "cameras": list(correction.cameras),
                "from_frame": correction.from_frame, "last_frame": correction.last_frame,
                "markers": list(correction.markers), "samples": to_json(correction.samples)}
    if type(correction) not in CORRECTIONS:
        raise FacelabError(f"is a {type(correction).__name__}, not a correction")
    out: dict[str, Any] = {"type": type(correction).__name__}
    for f in dataclasses.fields(correction):
        value = getattr(correction, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def from_json(data: dict):
    """The correction of :func:`to_json`'s dict."""
    kind = data.get("type")
    if kind == "SetSamples":
        shape = (len(data["cameras"]), len(data["frames"]), len(data["markers"]))
        return SetSamples(tuple(data["cameras"]), tuple(data["frames"]), tuple(data["markers"]),
                          _array(data["px"], float).reshape(shape + (2,)),
                          _array(data["score"], float).reshape(shape),
                          np.array(data["source"], dtype=np.uint8).reshape(shape))
    if kind == "Retrack":
        return Retrack(tuple(data["cameras"]), data["from_frame"], data["last_frame"],
                       tuple(data["markers"]), from_json(data["samples"]))
    types = {t.__name__: t for t in CORRECTIONS}
    if kind not in types:
        raise FacelabError(f"has an entry of type {kind!r}", field="type")
    cls = types[kind]
    kwargs: dict[str, Any] = {f.name: tuple(data[f.name]) if isinstance(data[f.name], list)
                              else data[f.name] for f in dataclasses.fields(cls)}
    return cls(**kwargs)


# ------------------------------------------------------------------------------ log

def log_path(stem: str | Path) -> Path:
    """``STEM.corrections.jsonl`` of the tracks ``STEM`` (``OUT/NAME``)."""
    stem = Path(stem)
    return stem.with_name(stem.name + ".corrections.jsonl")


def fingerprint(tracks: Tracks2D) -> str:
    """SHA-256 of the tracks' arrays: ties a log to the automatic tracks it corrects."""
    digest = hashlib.sha256()
    for a in (tracks.px, tracks.score, tracks.source):
        digest.update(np.ascontiguousarray(a).tobytes())
    return digest.hexdigest()


class CorrectionLog:
    """The appendable log of one take's corrections (see the module docstring).

    Use :func:`open_log`; :meth:`append` writes one line and fsyncs it.
    """

    def __init__(self, path: Path, n_entries: int) -> None:
        self.path = path
        self.n_entries = n_entries

    def append(self, correction, *, action: str = "do") -> None:
        """Append ``correction`` (``action`` ∈ do, undo, redo) as one fsynced line."""
        line = json.dumps({"seq": self.n_entries, "action": action,
                           "correction": to_json(correction)}, ensure_ascii=False,
                          allow_nan=False) + "\n"
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, line.encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)
        self.n_entries += 1


def open_log(stem: str | Path, base: Tracks2D) -> tuple[CorrectionLog, Tracks2D, int]:
    """Open (or create) the log of ``stem`` and replay it over the automatic tracks ``base``.

    Returns
    -------
    log, corrected, dropped
        The log, the corrected tracks and the number of torn trailing bytes cut off (0 unless
        the last write was interrupted).

    Raises
    ------
    FacelabError
        A log of another format, or one made for different automatic tracks (re-tracked since).
    """
    path = log_path(stem)
    mark = fingerprint(base)
    if not path.is_file():
        write_text_atomic(path, json.dumps({"format": format_string(KIND), "base_sha256": mark,
                                            "names": list(base.names)}) + "\n")
        return CorrectionLog(path, 0), base, 0
    raw = path.read_bytes()
    end = raw.rfind(b"\n") + 1
    lines = raw[:end].decode("utf-8").splitlines()
    try:
        header = json.loads(lines[0]) if lines else {}
    except ValueError:
        header = {}
    if not isinstance(header, dict):
        header = {}
    check_format(header.get("format"), KIND, path=path)
    if header.get("base_sha256") != mark:
        raise FacelabError("was made for other automatic tracks (the take was tracked again "
                           "since); move it aside to start over", path=path)
    tracks = base
    for number, line in enumerate(lines[1:], start=2):
        try:
            correction = from_json(json.loads(line)["correction"])
        except (ValueError, KeyError, TypeError) as error:
            raise FacelabError(f"line {number} is not a correction ({error})", path=path) from None
        tracks, _ = apply(tracks, correction)
    dropped = len(raw) - end
    if dropped:
        os.truncate(path, end)
    return CorrectionLog(path, len(lines) - 1), tracks, dropped


def export(tracks: Tracks2D, out_dir: str | Path, *, recording_dir=None, progress: ProgressFn | None = None,
           cancel: CancelFn | None = None):
    """Write the take's C3D, quality, head-pose and audio files from corrected tracks.

    Calls :func:`pipeline.tracking.take_tracking.write_products`; returns its ``TakeTracking``.
    """

    check_cancel(cancel)
    if progress is not None:
        progress(0.0, "exporting corrected trajectories")
    recording = read_recording(recording_dir or tracks.recording)
    result = write_products(recording, tracks, out_dir)
    if progress is not None:
        progress(1.0, "exported")
    return result
