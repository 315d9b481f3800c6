"""A summary of a study folder for the overview tab: takes, speakers, durations, what is computed.

The folder's layout is :mod:`pipeline.study.layout`.

Consumes a folder path; produces :class:`StudySummary` (:func:`summarize_study`).

What counts as computed (``StudySummary.computed``), by what exists:
``calibration``: rig/calibration.yaml; ``tracking``: a ``.c3d`` in a recording folder or under
results/tracking/; ``corpus``: corpus/corpus.toml; ``alignment``: a ``.TextGrid`` in corpus/ or
under results/alignment/; ``model``: a file under results/model/; ``evaluation``: a JSON
report of format facelab-eval under results/.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

from pipeline.core.errors import CancelFn, FacelabError, ProgressFn
from pipeline.formats import recording as recording_format
from pipeline.formats.common import check_audio_file, load_toml, parse_format
from pipeline.study.layout import KIND, StudyLayout
from pipeline.study.validate import validate_path


@dataclass(frozen=True)
class RecordingSummary:
    name: str                    # folder name of the take
    speaker: str
    n_frames: int
    fps: float
    duration_s: float            # length of audio.wav
    n_utterances: int
    complete: bool


@dataclass(frozen=True)
class SpeakerSummary:
    speaker: str
    kind: str                    # "audio-visual" or "audio-only"
    n_utterances: int
    duration_s: float            # total audio


@dataclass(frozen=True)
class StudySummary:
    path: Path
    name: str
    recordings: tuple[RecordingSummary, ...]
    speakers: tuple[SpeakerSummary, ...]
    n_utterances: int            # distinct utterance ids (sentences)
    total_audio_s: float
    computed: dict[str, bool]    # e.g. {"calibration": True, "tracking": False, "corpus": False, ...}
    problems: tuple[str, ...]    # every message `facelab validate` gives for the study
    has_truth: bool = False
    extra: dict = field(default_factory=dict)


def _audio_s(path: Path) -> float:
    try:
        rate, n = check_audio_file(path)
    except FacelabError:
        return 0.0
    return n / rate


def _summarize_recording(folder: Path) -> tuple[RecordingSummary, tuple[str, ...]]:
    """A take's summary and its utterance ids; whatever is readable of a broken take."""
    rec, _ = recording_format.check_recording(folder)
    if rec is not None:
        ids = tuple(u.id for u in rec.utterances)
        return RecordingSummary(name=folder.name, speaker=rec.manifest.speaker, n_frames=rec.n_frames,
                                fps=rec.manifest.fps, duration_s=rec.duration_s,
                                n_utterances=len(ids), complete=rec.manifest.complete), ids
    try:
        manifest = recording_format.read_manifest(folder)
    except FacelabError:
        manifest = None
    try:
        n_frames = len(recording_format.read_frames_csv(folder / "frames.csv"))
    except FacelabError:
        n_frames = 0
    try:
        ids = tuple(u.id for u in recording_format.read_utterances_csv(folder / "utterances.csv"))
    except FacelabError:
        ids = (folder.name,)
    return RecordingSummary(name=folder.name, speaker=manifest.speaker if manifest else "",
                            n_frames=n_frames, fps=manifest.fps if manifest else float("nan"),
                            duration_s=_audio_s(folder / recording_format.AUDIO_NAME),
                            n_utterances=len(ids), complete=False), ids


def _is_eval_report(path: Path) -> bool:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(obj, dict) and (parse_format(obj.get("format")) or ("",))[0] == "eval"


def _computed(layout: StudyLayout) -> dict[str, bool]:
    results = layout.results_dir
    return {
        "calibration": layout.calibration.is_file(),
        "tracking": any(layout.recordings_dir.glob("*/*.c3d"))
        or any(layout.tracking_dir.rglob("*.c3d")),
        "corpus": layout.corpus_file.is_file(),
        "alignment": any(layout.corpus_dir.rglob("*.TextGrid"))
        or any(layout.alignment_dir.rglob("*.TextGrid")),
        "model": any(p.is_file() for p in layout.model_dir.rglob("*")),
        "evaluation": any(_is_eval_report(p) for p in results.rglob("*.json")),
    }


def summarize_study(path: str | PathLike, *,
                    progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> StudySummary:
    """Summarise a study folder for the overview: takes, speakers, durations, what is computed,
    and every problem ``facelab validate`` finds.

    Raises
    ------
    FacelabError
        When ``path`` is not a study folder.
    """

    path = Path(path)
    layout = StudyLayout(path)
    if not layout.study_file.is_file():
        raise FacelabError(f"is not a study folder (no {layout.study_file.name})", path=path)
    try:
        meta = load_toml(layout.study_file, kind=KIND)
    except FacelabError:
        meta = {}
    takes = sorted(p for p in layout.recordings_dir.glob("*") if p.is_dir())
    recordings: list[RecordingSummary] = []
    sentence_ids: set[str] = set()
    # (speaker, kind) -> (utterances, seconds of audio)
    speakers: dict[tuple[str, str], tuple[int, float]] = {}
    for take in takes:
        summary, ids = _summarize_recording(take)
        recordings.append(summary)
        sentence_ids.update(ids)
        n, d = speakers.get((summary.speaker, "audio-visual"), (0, 0.0))
        speakers[(summary.speaker, "audio-visual")] = (n + summary.n_utterances, d + summary.duration_s)
    for folder in sorted(p for p in layout.audio_only_dir.glob("*") if p.is_dir()):
        wavs = sorted(folder.glob("*.wav"))
        sentence_ids.update(w.stem for w in wavs)
        speakers[(folder.name, "audio-only")] = (len(wavs), sum(_audio_s(w) for w in wavs))
    speaker_summaries = tuple(SpeakerSummary(speaker=s, kind=k, n_utterances=n, duration_s=d)
                              for (s, k), (n, d) in speakers.items())
    problems = validate_path(path, progress=progress, cancel=cancel)
    return StudySummary(
        path=path, name=str(meta.get("name", path.name)), recordings=tuple(recordings),
        speakers=speaker_summaries, n_utterances=len(sentence_ids),
        total_audio_s=sum(s.duration_s for s in speaker_summaries), computed=_computed(layout),
        problems=tuple(str(p) for p in problems), has_truth=layout.truth_dir.is_dir(),
        extra={k: v for k, v in meta.items() if k not in ("format", "name")})
