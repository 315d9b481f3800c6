"""Recording folders (FORMATS.md §3): one take of the stereo rig with its audio.

Consumes a folder holding ``recording.toml``, ``left.mkv``, ``right.mkv``, ``audio.wav``,
``frames.csv`` and optionally ``utterances.csv``; produces :class:`Recording` (the manifest,
the capture times of every frame pair on the audio clock, the utterances and the resolved paths).
Writes the manifest and the two CSV files. Video files are only opened and counted here
(``CAP_PROP_FRAME_COUNT``, or by grabbing frames when that is unreliable), never decoded in full.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import ParamSpec, TypeVar

import cv2
import numpy as np
import tomli_w

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.common import (
    check_audio_file,
    check_id,
    csv_text,
    format_string,
    get_field,
    is_valid_id,
    load_toml,
    read_csv_rows,
    require_file,
    resolve_manifest_path,
)

KIND = "recording"
MANIFEST = "recording.toml"
FRAMES_HEADER = ["frame", "t_left", "t_right"]
UTTERANCES_HEADER = ["id", "start", "end", "text"]
VIDEO_NAMES = ("left.mkv", "right.mkv")
AUDIO_NAME = "audio.wav"
#: The endings the manifest's shared rig files may have.
CALIBRATION_SUFFIXES, MARKERS_SUFFIXES = (".yaml", ".yml"), (".toml",)

_P = ParamSpec("_P")
_T = TypeVar("_T")


@dataclass(frozen=True)
class RecordingManifest:
    """``recording.toml``: who spoke, the nominal camera rate (Hz) and the files it refers to."""
    speaker: str
    fps: float
    calibration: str = "calibration.yaml"   # relative to the recording folder
    markers: str = "markers.toml"           # likewise
    neutral_frame: int = 0
    text: str = ""
    complete: bool = True
    note: str = ""


@dataclass(frozen=True)
class Utterance:
    """One sentence spoken in a take: id, start and end on the audio clock (s), transcript."""
    id: str
    start_s: float
    end_s: float
    text: str


@dataclass(frozen=True)
class Recording:
    """A checked recording folder.

    Attributes
    ----------
    frame_times_s : (N, 2) capture time of the left and right frame of each pair, seconds on
        the audio clock (t = 0 at the first audio sample).
    utterances : the rows of ``utterances.csv``, or one utterance spanning the whole audio with
        the manifest's ``text`` when that file is absent.
    audio_rate_hz, n_audio_samples : of ``audio.wav``.
    """
    folder: Path
    manifest: RecordingManifest
    frame_times_s: np.ndarray
    utterances: tuple[Utterance, ...]
    calibration_path: Path
    markers_path: Path
    left_path: Path
    right_path: Path
    audio_path: Path
    audio_rate_hz: int = 0
    n_audio_samples: int = 0

    @property
    def frame_times(self) -> np.ndarray:
        """Alias of :attr:`frame_times_s`, (N, 2) seconds."""
        return self.frame_times_s

    @property
    def n_frames(self) -> int:
        return int(self.frame_times_s.shape[0])

    @property
    def duration_s(self) -> float:
        """Length of ``audio.wav``, seconds."""
        return self.n_audio_samples / self.audio_rate_hz if self.audio_rate_hz else 0.0


def read_manifest(path: str | PathLike) -> RecordingManifest:
    """Read and check ``recording.toml`` (a file, or the folder that holds it); raise the first
    problem (:func:`check_manifest` finds them all)."""
    manifest, errors = check_manifest(path)
    if manifest is None:  # check_manifest returns no manifest exactly when it found errors
        raise errors[0]
    return manifest


def check_manifest(path: str | PathLike) -> tuple[RecordingManifest | None, list[FacelabError]]:
    """Check ``recording.toml`` (a file, or the folder that holds it), collecting every problem.

    ``speaker`` must be a valid name (:data:`pipeline.formats.common.ID_RULE`: it becomes a
    folder of the corpus); ``calibration`` and ``markers`` must be relative paths ending in
    ``.yaml``/``.yml`` and ``.toml`` (they may lead out of the folder to a shared rig file,
    FORMATS.md §3).
    """
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    try:
        data = load_toml(path, kind=KIND)
    except FacelabError as exc:
        return None, [exc]
    errors: list[FacelabError] = []
    fps = _collect(errors, _positive_fps, data, path)
    neutral = _collect(errors, _neutral_frame, data, path)
    speaker = _collect(errors, _speaker, data, path)
    calibration = _collect(errors, _rig_path, data, "calibration", CALIBRATION_SUFFIXES, path)
    markers = _collect(errors, _rig_path, data, "markers", MARKERS_SUFFIXES, path)
    text = _collect(errors, get_field, data, "text", str, path=path, default="")
    complete = _collect(errors, get_field, data, "complete", bool, path=path, default=True)
    note = _collect(errors, get_field, data, "note", str, path=path, default="")
    if errors:
        return None, errors
    # _collect returns None only after adding an error: with no errors every value was read
    assert fps is not None and neutral is not None and speaker is not None and text is not None
    assert complete is not None and note is not None and calibration is not None and markers is not None
    return RecordingManifest(speaker=speaker, fps=fps, calibration=calibration,
                             markers=markers, neutral_frame=neutral, text=text,
                             complete=complete, note=note), []


def _positive_fps(data: dict, path: Path) -> float:
    fps = get_field(data, "fps", float, path=path)
    if fps <= 0:
        raise FacelabError(f"is {fps}; expected a rate > 0 Hz", path=path, field="fps")
    return fps


def _speaker(data: dict, path: Path) -> str:
    return check_id(get_field(data, "speaker", str, path=path), what="speaker", path=path, field="speaker")


def _neutral_frame(data: dict, path: Path) -> int:
    neutral = get_field(data, "neutral_frame", int, path=path, default=0)
    if neutral < 0:
        raise FacelabError(f"is {neutral}; expected a frame index ≥ 0", path=path, field="neutral_frame")
    return neutral


def _rig_path(data: dict, key: str, suffixes: tuple[str, ...], path: Path) -> str:
    value = get_field(data, key, str, path=path)
    resolve_manifest_path(path.parent, value, path=path, field=key, suffixes=suffixes)
    return value


def _number(cell: str, column: str, path: Path, field: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise FacelabError(f"{column} is {cell!r}; expected a number", path=path, field=field) from None
    if not np.isfinite(value):
        raise FacelabError(f"{column} is {cell!r}; expected a finite number", path=path, field=field)
    return value


def read_frames_csv(path: str | PathLike) -> np.ndarray:
    """Read ``frames.csv``; return (N, 2) ``t_left, t_right`` in seconds.

    Frame numbers must run 0, 1, 2, … and both time columns must strictly increase.
    """
    path = Path(path)
    rows = read_csv_rows(path, FRAMES_HEADER)
    times = np.empty((len(rows), 2))
    for i, (line, row) in enumerate(rows):
        field = f"row {i + 1} (line {line})"
        if row[0].strip() != str(i):
            raise FacelabError(f"frame is {row[0]!r}; expected {i} (frames are numbered 0, 1, 2, …)",
                               path=path, field=field)
        times[i] = [_number(row[1], "t_left", path, field), _number(row[2], "t_right", path, field)]
        if i > 0:
            for c, column in enumerate(FRAMES_HEADER[1:]):
                if times[i, c] <= times[i - 1, c]:
                    raise FacelabError(f"{column} {times[i, c]:g} s is out of order: frame {i - 1} is "
                                       f"at {times[i - 1, c]:g} s", path=path, field=field)
    return times


def read_utterances_csv(path: str | PathLike) -> tuple[Utterance, ...]:
    """Read ``utterances.csv`` (``id,start,end,text``; seconds; unique ids, start < end).

    Ids become file names of the corpus, so each must follow
    :data:`pipeline.formats.common.ID_RULE`.
    """
    path = Path(path)
    result, seen = [], set()
    for i, (line, row) in enumerate(read_csv_rows(path, UTTERANCES_HEADER)):
        field = f"row {i + 1} (line {line})"
        uid = row[0].strip()
        if not uid or uid in seen:
            raise FacelabError(f"id {uid!r} is empty or repeated", path=path, field=field)
        check_id(uid, what="utterance id", path=path, field=field)
        seen.add(uid)
        start, end = (_number(row[k], UTTERANCES_HEADER[k], path, field) for k in (1, 2))
        if not 0 <= start < end:
            raise FacelabError(f"start {start:g} s and end {end:g} s: expected 0 ≤ start < end",
                               path=path, field=field)
        result.append(Utterance(id=uid, start_s=start, end_s=end, text=row[3].strip()))
    return tuple(result)


def video_frame_count(path: str | PathLike, *, expected: int | None = None) -> int:
    """Number of frames of a video OpenCV can open.

    Uses ``CAP_PROP_FRAME_COUNT``; counts by grabbing when that is 0 or negative, or when it
    differs from ``expected`` (container estimates can be off, and the check should be sure).
    """
    path = require_file(path, what="video file")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise FacelabError("cannot be opened by OpenCV as a video", path=path)
        count = int(round(capture.get(cv2.CAP_PROP_FRAME_COUNT)))
        if count <= 0 or (expected is not None and count != expected):
            count = 0
            while capture.grab():
                count += 1
        return count
    finally:
        capture.release()


def _collect(errors: list[FacelabError], check: Callable[_P, _T], *args: _P.args,
             **kwargs: _P.kwargs) -> _T | None:
    """Run ``check``; on a FacelabError append it to ``errors`` and return None."""
    try:
        return check(*args, **kwargs)
    except FacelabError as exc:
        errors.append(exc)
        return None


def check_recording(folder: str | PathLike) -> tuple[Recording | None, list[FacelabError]]:
    """Check every part of a recording folder, collecting every problem (not just the first).

    Returns
    -------
    (recording, errors)
        ``recording`` is None when anything is wrong.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return None, [FacelabError("recording folder does not exist", path=folder)]
    errors: list[FacelabError] = []
    manifest, manifest_errors = check_manifest(folder / MANIFEST)
    errors += manifest_errors
    times = _collect(errors, read_frames_csv, folder / "frames.csv")
    left, right = (folder / name for name in VIDEO_NAMES)
    expected = None if times is None else len(times)
    n_left = _collect(errors, video_frame_count, left, expected=expected)
    n_right = _collect(errors, video_frame_count, right, expected=expected)
    if n_left is not None and n_right is not None and n_left != n_right:
        errors.append(FacelabError(f"left.mkv has {n_left} frames but right.mkv has {n_right}; "
                                   f"the two streams must have the same frame count", path=folder))
    elif n_left is not None and n_right is not None and expected is not None and n_left != expected:
        errors.append(FacelabError(f"has {expected} rows but the videos have {n_left} frames",
                                   path=folder / "frames.csv"))
    audio = _collect(errors, check_audio_file, folder / AUDIO_NAME)
    utterances: tuple[Utterance, ...] | None = None
    if (folder / "utterances.csv").exists():
        utterances = _collect(errors, read_utterances_csv, folder / "utterances.csv")
    cal_path: Path | None = None
    markers_path: Path | None = None
    if manifest is not None:
        # check_manifest has checked both paths: resolving them cannot fail now
        cal_path = resolve_manifest_path(folder, manifest.calibration, path=folder / MANIFEST,
                                         field="calibration")
        markers_path = resolve_manifest_path(folder, manifest.markers, path=folder / MANIFEST,
                                             field="markers")
        for key, p in (("calibration", cal_path), ("markers", markers_path)):
            if not p.is_file():
                errors.append(FacelabError(f"refers to {getattr(manifest, key)!r}, which does not "
                                           f"exist ({p})", path=folder / MANIFEST, field=key))
        if times is not None and manifest.neutral_frame >= max(len(times), 1):
            errors.append(FacelabError(f"is {manifest.neutral_frame}, but the take has {len(times)} "
                                       f"frames", path=folder / MANIFEST, field="neutral_frame"))
    if not (folder / "utterances.csv").exists() and not is_valid_id(folder.resolve().name):
        errors.append(FacelabError(f"the take is one utterance named after its folder, but "
                                   f"{folder.resolve().name!r} is not a valid utterance id; rename the "
                                   f"folder or add utterances.csv", path=folder))
    if audio is not None and utterances is not None:
        duration = audio[1] / audio[0]
        for u in utterances:
            if u.end_s > duration + 1e-6:
                errors.append(FacelabError(f"utterance {u.id!r} ends at {u.end_s:g} s, after the end "
                                           f"of audio.wav ({duration:g} s)", path=folder / "utterances.csv"))
    if errors:
        return None, errors
    # No check failed, so every value was read: _collect returns None only after adding an error.
    assert manifest is not None and times is not None and audio is not None
    assert cal_path is not None and markers_path is not None
    if utterances is None:
        utterances = (Utterance(id=folder.resolve().name, start_s=0.0, end_s=audio[1] / audio[0],
                                text=manifest.text),)
    return Recording(folder=folder, manifest=manifest, frame_times_s=times, utterances=utterances,
                     calibration_path=cal_path, markers_path=markers_path, left_path=left,
                     right_path=right, audio_path=folder / AUDIO_NAME, audio_rate_hz=audio[0],
                     n_audio_samples=audio[1]), []


def read_recording(folder: str | PathLike) -> Recording:
    """Read and check a recording folder; raise the first problem found (see :func:`check_recording`)."""
    recording, errors = check_recording(folder)
    if recording is None:  # check_recording returns no recording exactly when it found errors
        raise errors[0]
    return recording


def write_manifest(manifest: RecordingManifest, path: str | PathLike) -> None:
    """Write ``recording.toml`` (``path`` is the file or its folder), atomically."""
    path = Path(path)
    if path.is_dir() or path.suffix != ".toml":
        path = path / MANIFEST
    if not manifest.fps > 0:
        raise FacelabError(f"is {manifest.fps}; expected a rate > 0 Hz", path=path, field="fps")
    check_id(manifest.speaker, what="speaker", path=path, field="speaker")
    data = {"format": format_string(KIND), "speaker": manifest.speaker, "fps": float(manifest.fps),
            "calibration": manifest.calibration, "markers": manifest.markers,
            "neutral_frame": int(manifest.neutral_frame), "text": manifest.text}
    if not manifest.complete or manifest.note:
        data.update(complete=bool(manifest.complete), note=manifest.note)
    write_text_atomic(path, tomli_w.dumps(data))


def write_frames_csv(path: str | PathLike, frame_times_s: np.ndarray) -> None:
    """Write ``frames.csv`` from (N, 2) ``t_left, t_right`` seconds (exact round trip), atomically."""
    times = np.asarray(frame_times_s, dtype=float)
    if times.ndim != 2 or times.shape[1] != 2:
        raise FacelabError(f"frame times have shape {times.shape}; expected (N, 2)", path=path)
    write_text_atomic(path, csv_text(FRAMES_HEADER, ((i, repr(float(a)), repr(float(b)))
                                                      for i, (a, b) in enumerate(times))))


def write_utterances_csv(path: str | PathLike, utterances) -> None:
    """Write ``utterances.csv`` from :class:`Utterance` values, atomically (UTF-8); ids are checked."""
    utterances = list(utterances)
    for u in utterances:
        check_id(u.id, what="utterance id", path=path)
    write_text_atomic(path, csv_text(UTTERANCES_HEADER, ((u.id, repr(float(u.start_s)),
                                                           repr(float(u.end_s)), u.text)
                                                          for u in utterances)))
