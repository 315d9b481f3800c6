"""Run every pipeline stage that exists on a study, left to right.

Consumes a study folder (layout in :mod:`pipeline.study`); produces the stages' outputs in it:
``results/tracking/`` (``facelab track`` of every recording) and ``corpus/`` (``facelab
corpus`` of the tracked takes with the audio-only speakers). Later stages (alignment, training,
evaluation, MPEG-4 export) add themselves here.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import FacelabError, check_cancel


@dataclass(frozen=True)
class WorkflowResult:
    study: Path
    tracking: tuple          # pipeline.take_tracking.TakeTracking per take
    corpus: Path | None


#: (name, share of the total time) of each stage, for the progress bar.
STAGES = (("tracking", 0.9), ("corpus", 0.1))


def run_all_stages(study: str | Path, *, progress=None, cancel=None) -> WorkflowResult:
    """Track every recording of ``study`` and build its corpus (replacing earlier results)."""
    from pipeline.corpus_builder import build_corpus
    from pipeline.take_tracking import track_takes

    study = Path(study)
    report = progress or (lambda f, m="": None)
    takes = sorted(p for p in (study / "recordings").glob("*") if (p / "recording.toml").is_file())
    if not takes:
        raise FacelabError("the study has no recordings (recordings/*/recording.toml)", path=study)
    tracks = study / "results" / "tracking"
    tracking = track_takes(takes, tracks, cancel=cancel,
                           progress=lambda f, m="": report(STAGES[0][1] * f, m))
    check_cancel(cancel)
    corpus = build_corpus(takes, study / "corpus", tracks_dir=tracks, overwrite=True,
                          audio_only=[study / "audio_only"] if (study / "audio_only").is_dir() else (),
                          cancel=cancel,
                          progress=lambda f, m="": report(STAGES[0][1] + STAGES[1][1] * f, m))
    report(1.0, "done")
    return WorkflowResult(study, tuple(tracking), corpus)
