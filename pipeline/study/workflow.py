"""Run every pipeline stage that exists on a study, left to right.

Consumes a study folder (layout in :mod:`pipeline.study.summary`); produces the stages' outputs in it:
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
from dataclasses import asdict, dataclass
from pathlib import Path

from pipeline.codebook.model import load_model, save_model, train_model
from pipeline.core.atomic import write_text_atomic
from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError, check_cancel
from pipeline.evaluation.report import evaluate_corpus
from pipeline.evaluation.sweep import sweep, write_sweep
from pipeline.formats.corpus import read_corpus
from pipeline.formats.evaluation import write_evaluation
from pipeline.formats.fap import write_fap
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.mpeg4.fap_encoder import encode_faps
from pipeline.mpeg4.video_export import animation_from_take, export_video, synthesized_faps
from pipeline.speech.alignment import align_corpus
from pipeline.speech.alignment_eval import evaluate_alignments
from pipeline.speech.hmm import load_hmm
from pipeline.speech.phone_recognition import BIGRAM_FILE, save_bigram, train_bigram
from pipeline.tracking.corpus_builder import build_corpus
from pipeline.tracking.take_tracking import track_takes


@dataclass(frozen=True)
class WorkflowResult:
    study: Path
    tracking: tuple          # pipeline.tracking.take_tracking.TakeTracking per take
    corpus: Path | None
    alignment: object = None     # pipeline.speech.alignment.AlignSummary
    alignment_eval: object = None  # pipeline.speech.alignment.AlignEval, when the study has truth
    evaluation: dict | None = None  # the FORMATS.md §9 report
    sweep: dict | None = None       # facelab-sweep/1
    fap_files: tuple = ()           # the .fap files written
    video: Path | None = None       # the demo video of Mike


#: Labelled utterances per speaker the demo calibrates the aligner's boundaries with.
CALIBRATION_UTTERANCES = 10

#: (name, share of the total time) of each stage, for the progress bar.
STAGES = (("tracking", 0.5), ("corpus", 0.05), ("alignment", 0.3), ("codebook", 0.12),
          ("mpeg4", 0.03))


def run_all_stages(study: str | Path, *, progress=None, cancel=None) -> WorkflowResult:
    """Track every recording of ``study`` and build its corpus (replacing earlier results)."""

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
    add_visual_truth(study, corpus)
    check_cancel(cancel)
    done = STAGES[0][1] + STAGES[1][1]
    alignment, align_eval = align_study(study, corpus, cancel=cancel, progress=lambda f, m="":
                                        report(done + STAGES[2][1] * f, m))
    check_cancel(cancel)
    done += STAGES[2][1]
    report_json, sweep_json = codebook_study(study, corpus, cancel=cancel, progress=lambda f, m="":
                                             report(done + STAGES[3][1] * f, m))
    check_cancel(cancel)
    done += STAGES[3][1]
    faps, video = mpeg4_study(study, corpus, cancel=cancel, progress=lambda f, m="":
                              report(done + STAGES[4][1] * f, m))
    report(1.0, "done")
    return WorkflowResult(study, tuple(tracking), corpus, alignment, align_eval, report_json,
                          sweep_json, tuple(faps), video)


def mpeg4_study(study: Path, corpus: Path, *, progress=None, cancel=None):
    """FAP files of the test utterances (measured and synthesized) and a video of Mike."""

    report = progress or (lambda f, m="": None)
    info = read_corpus(corpus)
    layout = read_markers(info.markers_path)
    model = load_model(study / "results" / "model" / "codebook")
    av = info.av_speaker
    neutral = read_c3d(corpus / av / "neutral.c3d")
    out = study / "results" / "fap"
    written = []
    for i, uid in enumerate(info.test_ids):
        check_cancel(cancel)
        paths = info.utterance_paths(av, uid)
        write_fap(encode_faps(read_c3d(paths.c3d), neutral, layout), out / f"{uid}.measured.fap",
                  name=f"{uid}-measured")
        write_fap(synthesized_faps(model, load_audio(paths.wav), read_textgrid(paths.textgrid),
                                   layout=layout), out / f"{uid}.synthesized.fap",
                  name=f"{uid}-synthesized")
        written += [out / f"{uid}.measured.fap", out / f"{uid}.synthesized.fap"]
        report(0.5 * (i + 1) / max(len(info.test_ids), 1), f"FAPs {uid}")
    video = None
    if info.test_ids:
        uid = info.test_ids[0]
        animation = animation_from_take(info.utterance_paths(av, uid).c3d, model=model)
        video = export_video(animation, study / "results" / "video" / f"{uid}.mp4",
                             view="side-by-side", cancel=cancel,
                             progress=lambda f, m="": report(0.5 + 0.5 * f, m))
    return written, video


def codebook_study(study: Path, corpus: Path, *, progress=None, cancel=None):
    """Train the codebook on the train split, evaluate it and run the Figure 9 sweep."""

    report = progress or (lambda f, m="": None)
    model = train_model(corpus, cancel=cancel, progress=lambda f, m="": report(0.2 * f, m))
    save_model(model, study / "results" / "model" / "codebook")
    evaluation = evaluate_corpus(corpus, model=model, cancel=cancel,
                                 progress=lambda f, m="": report(0.2 + 0.3 * f, m))
    write_evaluation(evaluation, study / "results" / "evaluation.json")
    figure9 = sweep(corpus, model=model, cancel=cancel,
                    progress=lambda f, m="": report(0.5 + 0.5 * f, m))
    write_sweep(figure9, study / "results" / "sweep.json")
    return evaluation, figure9


def add_visual_truth(study: Path, corpus: Path) -> int:
    """Give the corpus's audio-only speakers the demo's visual truth (``spkNN/uNNN.c3d``).

    FORMATS.md §6: another speaker's ``.c3d`` is never used for training; ``facelab evaluate``
    uses it as the truth of that speaker's speaker-independence figures. Returns the number of
    files copied (0 for a study without demo truth).
    """


    truth = study / "truth" / "speakers"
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
                shutil.copyfile(source, corpus / speaker / f"{uid}.c3d")
                copied += 1
    return copied


def align_study(study: Path, corpus: Path, *, progress=None, cancel=None):
    """Train the aligner on the corpus's voices, align every utterance into the corpus, count
    the phone bigram of the train split's alignments (``results/model/phone_bigram.json``), and
    with demo truth: calibrate the boundaries on the truth of the first
    ``CALIBRATION_UTTERANCES`` train-split utterances of every speaker and score the other
    utterances' alignments against the truth."""


    model = study / "results" / "model" / "aligner"
    model.parent.mkdir(parents=True, exist_ok=True)
    truth = study / "truth" / "speakers"
    calibrate = {}
    if truth.is_dir():
        c = read_corpus(corpus)
        labelled = set(c.train_ids[:CALIBRATION_UTTERANCES])
        calibrate = {"calibrate_from": truth,
                     "calibrate_utterances": [f"{s}/{u}" for s, ids in c.speakers.items()
                                              for u in ids if u in labelled]}
    summary = align_corpus(corpus, corpus, train=True, save_model=model, progress=progress,
                           cancel=cancel, **calibrate)
    hmm = load_hmm(model)
    save_bigram(train_bigram(corpus, features=hmm.features, cancel=cancel),
                model.parent / BIGRAM_FILE)
    evaluation = None
    if truth.is_dir():
        held_out = summary.calibration.utterances if summary.calibration is not None else ()
        evaluation = evaluate_alignments(truth, corpus, exclude=held_out)
        report = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(evaluation).items()}
        report["calibration_utterances"] = list(held_out)
        report["note"] = ("boundaries calibrated on the truth of calibration_utterances, which "
                          "are left out of these figures")
        write_text_atomic(study / "results" / "alignment_eval.json", json.dumps(report, indent=2))
    return summary, evaluation
