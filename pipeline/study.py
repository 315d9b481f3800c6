"""A study folder: what a lab session holds, and a summary of it for the overview tab.

Layout (written by ``facelab demo``, and by hand in a real lab)::

    study/
      study.toml                 format = "facelab-study/1", name, created, [demo] seed etc.
      markers.toml               the marker layout (FORMATS.md §2)
      rig/calibration.yaml       stereo calibration (FORMATS.md §1)
      rig/board/left_NNN.png, right_NNN.png   calibration board views; rig/board/board.toml
      recordings/<take>/         recording folders (FORMATS.md §3) of the audio-visual speaker
      audio_only/<speaker>/<utt>.wav + <utt>.txt   other voices reading the same sentences
      corpus/                    training corpus (FORMATS.md §6), once built
      truth/                     demo ground truth only (never read by the pipeline stages)
      results/                   products of later stages (tracking, models, reports)

Consumes a folder path; produces :class:`StudySummary`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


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
