"""The layout of a study folder: every path in it, from one object.

Layout (written by ``facelab demo``, and by hand in a real lab)::

    study/
      study.toml                 format = "facelab-study/1", name, created, [demo] seed etc.
      markers.toml               the marker layout (FORMATS.md §2)
      sentences.txt              optional: the sentences the Record tab prompts
      rig/calibration.yaml       stereo calibration (FORMATS.md §1)
      rig/board/                 calibration board views left_NNN.png, right_NNN.png
        board.toml                 the board they show (facelab-board/1)
      recordings/<take>/         recording folders (FORMATS.md §3) of the audio-visual speaker
      audio_only/<speaker>/<utt>.wav + <utt>.txt   other voices reading the same sentences
      corpus/                    training corpus (FORMATS.md §6), once built
        corpus.toml                its manifest
      live/                      live takes saved from the Face tab (facelab live --save DIR)
      truth/                     demo ground truth only (never read by the pipeline stages)
        takes/<take>/              per take: rig.c3d, head.c3d, points2d.csv, phones.TextGrid ...
        speakers/<speaker>/        per speaker: <utt>.c3d, <utt>.TextGrid
      results/                   products of later stages:
        tracking/                  ``facelab track`` of every take (FORMATS.md §4)
        alignment/                 alignments made outside the corpus
        model/codebook.json/.npz   the speech-to-face model
        model/aligner.json/.npz    the aligner's phone models
        model/phone_bigram.json    the phone bigram of live and transcript-free synthesis
        evaluation.json            the evaluation report (FORMATS.md §9)
        sweep.json                 the Figure 9 sweep (facelab-sweep/1)
        alignment_eval.json        the aligner scored against the truth (demo studies)
        fap/UID.measured.fap, UID.synthesized.fap
        video/UID.mp4

Consumes a folder path; produces :class:`StudyLayout`, whose attributes are those paths (they
need not exist), and creates new study folders (:func:`create_study`). Paths inside a recording
folder (``frames.csv``, ``left.mkv`` ...) are :mod:`pipeline.formats.recording`'s, inside the
corpus :mod:`pipeline.formats.corpus`'s.
"""
from __future__ import annotations

import datetime
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import tomli_w

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats import corpus as corpus_format
from pipeline.formats import recording as recording_format
from pipeline.formats.common import format_string, load_toml, parse_format

STUDY_FILE = "study.toml"
KIND = "study"


@dataclass(frozen=True)
class StudyLayout:
    """Every path of the study folder ``root`` (see the module's layout)."""
    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # --- what a lab sets up and records
    @property
    def study_file(self) -> Path:
        return self.root / STUDY_FILE

    @property
    def markers(self) -> Path:
        return self.root / "markers.toml"

    @property
    def sentences(self) -> Path:
        return self.root / "sentences.txt"

    @property
    def rig_dir(self) -> Path:
        return self.root / "rig"

    @property
    def calibration(self) -> Path:
        return self.rig_dir / "calibration.yaml"

    @property
    def board_dir(self) -> Path:
        return self.rig_dir / "board"

    @property
    def board_file(self) -> Path:
        return self.board_dir / "board.toml"

    @property
    def recordings_dir(self) -> Path:
        return self.root / "recordings"

    def recording(self, take: str) -> Path:
        """The recording folder of the take called ``take``."""
        return self.recordings_dir / take

    def recordings(self) -> list[Path]:
        """The study's take folders (each with a ``recording.toml``), sorted by name."""
        return sorted(p for p in self.recordings_dir.glob("*")
                      if (p / recording_format.MANIFEST).is_file())

    @property
    def audio_only_dir(self) -> Path:
        return self.root / "audio_only"

    @property
    def corpus_dir(self) -> Path:
        return self.root / "corpus"

    @property
    def corpus_file(self) -> Path:
        return self.corpus_dir / corpus_format.MANIFEST

    @property
    def live_dir(self) -> Path:
        """Where the Face tab offers to save live takes (``live-YYYYmmdd-HHMMSS/`` folders)."""
        return self.root / "live"

    @property
    def truth_dir(self) -> Path:
        return self.root / "truth"

    @property
    def truth_takes_dir(self) -> Path:
        """The demo's truth of each take, in ``<take>/`` folders."""
        return self.truth_dir / "takes"

    @property
    def truth_speakers_dir(self) -> Path:
        """The demo's truth of each voice's utterances, in ``<speaker>/`` folders."""
        return self.truth_dir / "speakers"

    # --- what the stages compute
    @property
    def results_dir(self) -> Path:
        return self.root / "results"

    @property
    def tracking_dir(self) -> Path:
        return self.results_dir / "tracking"

    @property
    def alignment_dir(self) -> Path:
        return self.results_dir / "alignment"

    @property
    def model_dir(self) -> Path:
        return self.results_dir / "model"

    @property
    def codebook_model(self) -> Path:
        """The speech-to-face model's base path (``.json`` + ``.npz`` beside it)."""
        return self.model_dir / "codebook"

    @property
    def aligner_model(self) -> Path:
        """The aligner's base path (``.json`` + ``.npz`` beside it)."""
        return self.model_dir / "aligner"

    @property
    def phone_bigram(self) -> Path:
        return self.model_dir / "phone_bigram.json"

    @property
    def evaluation_report(self) -> Path:
        return self.results_dir / "evaluation.json"

    @property
    def sweep_report(self) -> Path:
        return self.results_dir / "sweep.json"

    @property
    def alignment_eval(self) -> Path:
        return self.results_dir / "alignment_eval.json"

    @property
    def fap_dir(self) -> Path:
        return self.results_dir / "fap"

    @property
    def video_dir(self) -> Path:
        return self.results_dir / "video"

    @classmethod
    def of_recording(cls, recording_dir: str | PathLike) -> StudyLayout | None:
        """The layout of the study whose ``recordings/`` holds ``recording_dir``; None when the
        take is not in a study."""
        recording_dir = Path(recording_dir).resolve()
        layout = cls(recording_dir.parent.parent)
        if recording_dir.parent == layout.recordings_dir and layout.study_file.is_file():
            return layout
        return None


def is_study(path: str | PathLike) -> bool:
    """True when ``path`` is a folder whose ``study.toml`` says ``format = "facelab-study/…"``."""
    try:
        data = load_toml(StudyLayout(Path(path)).study_file)
    except FacelabError:
        return False
    return (parse_format(data.get("format")) or ("",))[0] == KIND


def create_study(path: str | PathLike, name: str) -> Path:
    """Create a study folder with its ``study.toml`` (``recordings/`` and ``audio_only/`` empty).

    An existing study is left as it is. Refuses a non-empty folder that is not a study, a
    file, or an empty name. Returns the study path.
    """
    path = Path(path)
    if not name.strip():
        raise FacelabError("a study needs a name", path=path, field="name")
    if path.exists() and not path.is_dir():
        raise FacelabError("is a file; a study is a folder", path=path)
    if path.is_dir() and any(path.iterdir()):
        if is_study(path):
            return path
        raise FacelabError("is not empty and is not a study (no study.toml); choose an empty or "
                           "new folder", path=path)
    layout = StudyLayout(path)
    for sub in (layout.recordings_dir, layout.audio_only_dir):
        sub.mkdir(parents=True, exist_ok=True)
    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    write_text_atomic(layout.study_file, tomli_w.dumps({"format": format_string(KIND),
                                                        "name": name, "created": created}))
    return path
