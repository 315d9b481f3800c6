"""Run every pipeline stage that exists on a study, left to right.

Consumes a study folder (its paths: :class:`pipeline.study.layout.StudyLayout`); produces the stages' outputs in it:
``results/tracking/`` (``facelab track`` of every recording), ``corpus/`` (``facelab corpus`` of
the tracked takes with the audio-only speakers) and the corpus's phone alignments
(``corpus/SPK/UID.TextGrid``, ``facelab align --train``: an HMM aligner trained on the study's
own voices, saved as ``results/model/aligner.json`` + ``.npz``), and the phone bigram of the
train split's alignments for transcript-free and live synthesis (``results/model/phone_bigram.json``,
:func:`pipeline.speech.phone_recognition.train_bigram`). When the study holds demo truth, the demo
plays a lab that hand-labelled a few utterances: the truth of the first
``CALIBRATION_UTTERANCES`` train-split utterances of every speaker calibrates the aligner's
boundaries (:mod:`pipeline.speech.boundary_calibration`), and the alignments of all the *other*
utterances are scored against the truth (``results/alignment_eval.json``). Then the codebook is
trained on the corpus's train split (``results/model/codebook``), evaluated
(``results/evaluation.json``, FORMATS.md §9) and swept over context levels and N
(``results/sweep.json``, the paper's Figure 9). Last, MPEG-4: the measured and the synthesized
FAPs of every test utterance (``results/fap/UID.measured.fap``, ``UID.synthesized.fap``) and a
video of Mike speaking the first test sentence, measured and synthesized side by side
(``results/video/UID.mp4``).
"""
from __future__ import annotations

import json
import shutil
from collections.abc import Collection
from dataclasses import asdict, dataclass
from os import PathLike
from pathlib import Path
from typing import Any

from pipeline.codebook.model import load_model, save_model, train_model
from pipeline.core.atomic import write_text_atomic
from pipeline.core.audio import load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.evaluation.report import evaluate_corpus
from pipeline.evaluation.sweep import sweep, write_sweep
from pipeline.formats.corpus import NEUTRAL, read_corpus
from pipeline.formats.evaluation import write_evaluation
from pipeline.formats.fap import write_fap
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.mpeg4.fap_encoder import encode_faps
from pipeline.mpeg4.video_export import animation_from_take, export_video, synthesized_faps
from pipeline.speech.alignment import AlignSummary, align_corpus
from pipeline.speech.alignment_eval import AlignEval, evaluate_alignments
from pipeline.speech.boundary_calibration import BoundaryCalibration
from pipeline.speech.hmm import load_hmm
from pipeline.speech.phone_recognition import save_bigram, train_bigram
from pipeline.study.layout import StudyLayout
from pipeline.tracking.corpus_builder import build_corpus
from pipeline.tracking.take_tracking import TakeTracking, track_takes


@dataclass(frozen=True)
class WorkflowResult:
    """What :func:`run_all_stages` produced.

    Attributes
    ----------
    study : the study folder.
    tracking : the tracking of each take.
    corpus : the corpus folder built.
    alignment : what the aligner did; alignment_eval : its score against the truth (demo studies).
    evaluation : the FORMATS.md §9 report; sweep : the Figure 9 report (``facelab-sweep/1``).
    fap_files : the .fap files written; video : the demo video of Mike.
    """
    study: Path
    tracking: tuple[TakeTracking, ...]
    corpus: Path | None
    alignment: AlignSummary | None = None
    alignment_eval: AlignEval | None = None
    evaluation: dict | None = None
    sweep: dict | None = None
    fap_files: tuple[Path, ...] = ()
    video: Path | None = None


#: Labelled utterances per speaker the demo calibrates the aligner's boundaries with.
CALIBRATION_UTTERANCES = 10

#: (name, share of the total time) of each stage, for the progress bar.
STAGES = (("tracking", 0.5), ("corpus", 0.05), ("alignment", 0.3), ("codebook", 0.12),
          ("mpeg4", 0.03))


def run_all_stages(study: str | PathLike, *, progress: ProgressFn | None = None,
                   cancel: CancelFn | None = None) -> WorkflowResult:
    """Run every stage on ``study``, left to right (replacing earlier results)."""
    study = Path(study)
    layout = StudyLayout(study)
    report = progress or no_progress
    takes = layout.recordings()
    if not takes:
        raise FacelabError("the study has no recordings (recordings/*/recording.toml)", path=study)
    tracking = track_takes(takes, layout.tracking_dir, cancel=cancel,
                           progress=lambda f, m: report(STAGES[0][1] * f, m))
    check_cancel(cancel)
    audio_only = [layout.audio_only_dir] if layout.audio_only_dir.is_dir() else []
    corpus = build_corpus(takes, layout.corpus_dir, tracks_dir=layout.tracking_dir, overwrite=True,
                          audio_only=audio_only, cancel=cancel,
                          progress=lambda f, m: report(STAGES[0][1] + STAGES[1][1] * f, m))
    add_visual_truth(study, corpus)
    check_cancel(cancel)
    done = STAGES[0][1] + STAGES[1][1]
    alignment, align_eval = align_study(study, corpus, cancel=cancel, progress=lambda f, m:
                                        report(done + STAGES[2][1] * f, m))
    check_cancel(cancel)
    done += STAGES[2][1]
    report_json, sweep_json = codebook_study(study, corpus, cancel=cancel, progress=lambda f, m:
                                             report(done + STAGES[3][1] * f, m))
    check_cancel(cancel)
    done += STAGES[3][1]
    faps, video = mpeg4_study(study, corpus, cancel=cancel, progress=lambda f, m:
                              report(done + STAGES[4][1] * f, m))
    report(1.0, "done")
    return WorkflowResult(study, tuple(tracking), corpus, alignment, align_eval, report_json,
                          sweep_json, tuple(faps), video)


def mpeg4_study(study: Path, corpus: Path, *, progress: ProgressFn | None = None,
                cancel: CancelFn | None = None) -> tuple[list[Path], Path | None]:
    """FAP files of the test utterances (measured and synthesized) and a video of Mike."""
    layout = StudyLayout(study)
    report = progress or no_progress
    info = read_corpus(corpus)
    markers = read_markers(info.markers_path)
    model = load_model(layout.codebook_model)
    av = info.av_speaker
    neutral = read_c3d(info.utterance_paths(av, NEUTRAL).c3d)
    out = layout.fap_dir
    written = []
    for i, uid in enumerate(info.test_ids):
        check_cancel(cancel)
        paths = info.utterance_paths(av, uid)
        write_fap(encode_faps(read_c3d(paths.c3d), neutral, markers), out / f"{uid}.measured.fap",
                  name=f"{uid}-measured")
        write_fap(synthesized_faps(model, load_audio(paths.wav), read_textgrid(paths.textgrid),
                                   layout=markers), out / f"{uid}.synthesized.fap",
                  name=f"{uid}-synthesized")
        written += [out / f"{uid}.measured.fap", out / f"{uid}.synthesized.fap"]
        report(0.5 * (i + 1) / max(len(info.test_ids), 1), f"FAPs {uid}")
    video = None
    if info.test_ids:
        uid = info.test_ids[0]
        animation = animation_from_take(info.utterance_paths(av, uid).c3d, model=model)
        video = export_video(animation, layout.video_dir / f"{uid}.mp4",
                             view="side-by-side", cancel=cancel,
                             progress=lambda f, m: report(0.5 + 0.5 * f, m))
    return written, video


def codebook_study(study: Path, corpus: Path, *, progress: ProgressFn | None = None,
                   cancel: CancelFn | None = None) -> tuple[dict, dict]:
    """Train the codebook on the train split (the paper's parameters), evaluate it and run the
    Figure 9 sweep; return the evaluation and the sweep reports."""
    layout = StudyLayout(study)
    report = progress or no_progress
    model = train_model(corpus, cancel=cancel, progress=lambda f, m: report(0.2 * f, m))
    save_model(model, layout.codebook_model)
    evaluation = evaluate_corpus(corpus, model=model, cancel=cancel,
                                 progress=lambda f, m: report(0.2 + 0.3 * f, m))
    write_evaluation(evaluation, layout.evaluation_report)
    figure9 = sweep(corpus, model=model, cancel=cancel,
                    progress=lambda f, m: report(0.5 + 0.5 * f, m))
    write_sweep(figure9, layout.sweep_report)
    return evaluation, figure9


def add_visual_truth(study: Path, corpus: Path) -> int:
    """Give the corpus's audio-only speakers the demo's visual truth (``spkNN/uNNN.c3d``).

    FORMATS.md §6: another speaker's ``.c3d`` is never used for training; ``facelab evaluate``
    uses it as the truth of that speaker's speaker-independence figures. Returns the number of
    files copied (0 for a study without demo truth).
    """
    truth = StudyLayout(study).truth_speakers_dir
    if not truth.is_dir():
        return 0
    info = read_corpus(corpus)
    copied = 0
    for speaker, ids in info.speakers.items():
        if speaker == info.av_speaker:
            continue
        for uid in ids:
            source = truth / speaker / f"{uid}.c3d"
            if source.is_file():
                shutil.copyfile(source, info.utterance_paths(speaker, uid).c3d)
                copied += 1
    return copied


def align_study(study: Path, corpus: Path, *, progress: ProgressFn | None = None,
                cancel: CancelFn | None = None) -> tuple[AlignSummary, AlignEval | None]:
    """Train the aligner on the corpus's voices, align every utterance into the corpus, count
    the phone bigram of the train split's alignments (``results/model/phone_bigram.json``), and
    with demo truth: calibrate the boundaries on the truth of the first
    ``CALIBRATION_UTTERANCES`` train-split utterances of every speaker and score the other
    utterances' alignments against the truth."""
    layout = StudyLayout(study)
    aligner = layout.aligner_model
    aligner.parent.mkdir(parents=True, exist_ok=True)
    truth = layout.truth_speakers_dir
    calibrate_from: Path | None = None
    calibrate_utterances: Collection[str] | None = None
    if truth.is_dir():
        c = read_corpus(corpus)
        labelled = set(c.train_ids[:CALIBRATION_UTTERANCES])
        calibrate_from = truth
        calibrate_utterances = [f"{s}/{u}" for s, ids in c.speakers.items() for u in ids
                                if u in labelled]
    summary = align_corpus(corpus, corpus, train=True, save_model=aligner, progress=progress,
                           cancel=cancel, calibrate_from=calibrate_from,
                           calibrate_utterances=calibrate_utterances)
    hmm = load_hmm(aligner)
    save_bigram(train_bigram(corpus, features=hmm.features, cancel=cancel), layout.phone_bigram)
    evaluation = None
    if truth.is_dir():
        # AlignSummary.calibration is typed object; it is a BoundaryCalibration or None
        calibration = summary.calibration
        held_out = calibration.utterances if isinstance(calibration, BoundaryCalibration) else ()
        evaluation = evaluate_alignments(truth, corpus, exclude=held_out)
        report: dict[str, Any] = {k: (list(v) if isinstance(v, tuple) else v)
                                  for k, v in asdict(evaluation).items()}
        report["calibration_utterances"] = list(held_out)
        report["note"] = ("boundaries calibrated on the truth of calibration_utterances, which "
                          "are left out of these figures")
        write_text_atomic(layout.alignment_eval, json.dumps(report, indent=2))
    return summary, evaluation
