"""``facelab validate``: check any facelab file or folder and report every problem found.

Consumes a path — a study folder, corpus folder, recording folder, or one file
(calibration YAML, ``markers.toml``, other facelab TOML, C3D, ``*.quality.csv``, ``frames.csv``,
``utterances.csv``, TextGrid, evaluation JSON, WAV); produces a list of :class:`Problem`
(empty when all is well). What a path is, is told by its name, extension and contents.
Each item is checked on its own, so one broken file never hides the problems of another.
"""
from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, TypeVar

from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats import calibration, corpus, evaluation, markers, recording, textgrid, trajectories
from pipeline.formats.common import check_audio_file, load_toml, parse_format
from pipeline.study.layout import STUDY_FILE, StudyLayout

T = TypeVar("T")


@dataclass(frozen=True)
class Problem:
    """One problem: the file or folder, the key / row / item within it (or None), what is wrong."""
    path: str
    field: str | None
    message: str

    def __str__(self) -> str:
        return ": ".join(p for p in (self.path, self.field, self.message) if p)

    @classmethod
    def from_error(cls, error: FacelabError, *, path: Path | None = None) -> Problem:
        return cls(path=error.path or str(path or ""), field=error.field, message=error.message)


class _Checker:
    """Collects problems; remembers which files were checked so none is reported twice."""

    def __init__(self, cancel: CancelFn | None = None) -> None:
        self.problems: list[Problem] = []
        self.seen: set[Path] = set()
        self.cancel = cancel

    def run(self, check: Callable[..., T], path: Path, *args: Any) -> T | None:
        """``check(path, *args)``'s result, or None when it failed (the problem is kept)."""
        check_cancel(self.cancel)
        try:
            return check(path, *args)
        except FacelabError as exc:
            self.add(exc, path)
        except (OSError, ValueError, RuntimeError) as exc:   # a library failing on odd input
            self.problems.append(Problem(str(path), None, f"cannot be checked: {exc}"))
        return None

    def add(self, error: FacelabError, path: Path | None = None) -> None:
        problem = Problem.from_error(error, path=path)
        if problem not in self.problems:
            self.problems.append(problem)

    def file(self, path: Path) -> None:
        """Check one file by its kind, once."""
        key = path.resolve()
        if key in self.seen:
            return
        self.seen.add(key)
        checker = _file_checker(path)
        if checker is None:
            self.problems.append(Problem(str(path), None, "is not a file type facelab knows"))
        else:
            self.run(checker, path)


def _toml_file(path: Path) -> None:
    data = load_toml(path)
    parsed = parse_format(data.get("format"))
    readers = {"markers": markers.read_markers, "recording": recording.read_manifest}
    if parsed is None:
        raise FacelabError(f"has no facelab format string (format = {data.get('format')!r})",
                           path=path, field="format")
    kind = parsed[0]
    if kind in readers:
        readers[kind](path)
    else:                              # corpus / study / board / ...: check the format string
        load_toml(path, kind=kind)


def _wav_file(path: Path) -> None:
    check_audio_file(path)


def _file_checker(path: Path):
    name = path.name.lower()
    if name.endswith(".quality.csv"):
        return trajectories.read_quality_csv
    if name == "frames.csv":
        return recording.read_frames_csv
    if name == "utterances.csv":
        return recording.read_utterances_csv
    return {".yaml": calibration.read_calibration, ".yml": calibration.read_calibration,
            ".toml": _toml_file, ".c3d": trajectories.read_c3d, ".textgrid": textgrid.read_textgrid,
            ".json": evaluation.read_evaluation, ".wav": _wav_file}.get(path.suffix.lower())


def _recording(checker: _Checker, folder: Path) -> None:
    check_cancel(checker.cancel)
    _, errors = recording.check_recording(folder)
    for error in errors:
        checker.add(error, folder)
    for name in (recording.MANIFEST, "frames.csv", "utterances.csv", *recording.VIDEO_NAMES,
                 recording.AUDIO_NAME):
        checker.seen.add((folder / name).resolve())
    try:
        manifest = recording.read_manifest(folder)
    except FacelabError:
        manifest = None
    if manifest is not None:
        for ref in (manifest.calibration, manifest.markers):
            if (folder / ref).is_file():
                checker.file(folder / ref)
    for path in sorted(folder.glob("*.c3d")) + sorted(folder.glob("*.quality.csv")):
        checker.file(path)


def _corpus(checker: _Checker, folder: Path) -> None:
    found, errors = corpus.check_corpus(folder)
    for error in errors:
        checker.add(error, folder)
    checker.seen.add((folder / corpus.MANIFEST).resolve())
    if found is None:
        return
    checker.file(found.markers_path)
    for speaker, ids in found.speakers.items():
        neutral = folder / speaker / f"{corpus.NEUTRAL}.c3d"
        if neutral.is_file():
            checker.file(neutral)
        for uid in ids:
            paths = found.utterance_paths(speaker, uid)
            checker.file(paths.wav)
            if paths.has_textgrid:
                checker.file(paths.textgrid)
            if paths.has_c3d and paths.c3d.resolve() not in checker.seen:
                checker.seen.add(paths.c3d.resolve())
                traj = checker.run(trajectories.read_c3d, paths.c3d)
                if traj is not None and abs(traj.rate_hz - found.fps) > 1e-6:
                    checker.problems.append(Problem(str(paths.c3d), "POINT:RATE",
                                                    f"is {traj.rate_hz:g} Hz but corpus.toml says "
                                                    f"fps = {found.fps:g}"))


def _audio_only(checker: _Checker, folder: Path) -> None:
    for speaker in sorted(p for p in folder.iterdir() if p.is_dir()):
        for wav in sorted(speaker.glob("*.wav")):
            checker.file(wav)
            if not wav.with_suffix(".txt").is_file():
                checker.problems.append(Problem(str(wav), None, f"has no transcript {wav.stem}.txt"))


def _results_json(checker: _Checker, path: Path) -> None:
    """Check a results JSON only when it claims to be an evaluation report."""
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return
    if isinstance(obj, dict) and (parse_format(obj.get("format")) or ("",))[0] == evaluation.KIND:
        checker.file(path)


def _study(checker: _Checker, folder: Path, progress: ProgressFn | None = None) -> None:
    layout = StudyLayout(folder)
    checker.run(lambda p: load_toml(p, kind="study"), layout.study_file)
    checker.seen.add(layout.study_file.resolve())
    for optional in (layout.markers, layout.calibration, layout.board_file):
        if optional.is_file():
            checker.file(optional)
    takes = sorted(p for p in layout.recordings_dir.glob("*") if p.is_dir())
    for i, take in enumerate(takes):
        if progress is not None:
            progress(0.1 + 0.6 * i / max(len(takes), 1), f"recording {take.name}")
        _recording(checker, take)
    if layout.audio_only_dir.is_dir():
        _audio_only(checker, layout.audio_only_dir)
    if progress is not None:
        progress(0.75, "corpus")
    if layout.corpus_dir.is_dir():
        _corpus(checker, layout.corpus_dir)
    for path in sorted(layout.truth_dir.rglob("*")):
        if path.suffix in (".TextGrid", ".c3d") and path.is_file():
            checker.file(path)
    for path in sorted(layout.results_dir.rglob("*.json")):
        _results_json(checker, path)


def validate_path(path: str | PathLike, *,
                  progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> list[Problem]:
    """Check a facelab file or folder; return every problem found (an empty list when all is well).

    Parameters
    ----------
    path
        A study folder (everything in it is checked), a corpus folder, a recording folder, or
        one file of a facelab format.
    progress, cancel
        The usual stage callbacks (``progress(fraction, message)``, ``cancel() -> bool``).

    Raises
    ------
    CancelledError
        When ``cancel()`` returns True.
    """
    path = Path(path)
    checker = _Checker(cancel=cancel)
    if not path.exists():
        return [Problem(str(path), None, "does not exist")]
    if path.is_file() and path.name in (STUDY_FILE, corpus.MANIFEST, recording.MANIFEST):
        path = path.parent
    if path.is_dir():
        if StudyLayout(path).study_file.is_file():
            _study(checker, path, progress)
        elif (path / corpus.MANIFEST).is_file():
            _corpus(checker, path)
        elif (path / recording.MANIFEST).is_file():
            _recording(checker, path)
        else:
            checker.problems.append(Problem(str(path), None, "is not a study, corpus or recording "
                                            "folder (no study.toml, corpus.toml or recording.toml)"))
    else:
        checker.file(path)
    if progress is not None:
        progress(1.0, f"{len(checker.problems)} problem(s)")
    return checker.problems

