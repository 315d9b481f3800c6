"""Build the demo lab: a study that stands in for the paper's lab session, with ground truth.

Consumes a seed and a size; produces a study folder (layout in :mod:`pipeline.study.summary`):
``rig/`` (true calibration and ChArUco board views), ``recordings/takeNN/`` (stereo lossless video,
audio, frames.csv, utterances.csv), ``audio_only/spkNN/`` (other voices reading the same
sentences) and ``truth/`` (see docs/demo-lab.md, "Truth files"). The same seed always gives the
same study. The study is built in a temporary folder beside ``out`` and renamed at the end, so
an error or a cancel never leaves a half-built study.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from pipeline.core.atomic import atomic_folder, write_text_atomic
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.demo import takes as take_sim
from pipeline.demo import truth
from pipeline.demo.lab_config import (
    DEFAULT_OCCLUDERS,
    LAYOUTS,
    LabConfig,
    lab_config_toml,
    read_lab_config,
)
from pipeline.demo.rig import board_distance_mm, rig_head_distance_mm, true_rig
from pipeline.demo.takes import UtteranceSpec
from pipeline.demo.voices import other_voices
from pipeline.formats.markers import read_markers
from pipeline.speech.espeak import VoiceSpec, synthesize
from pipeline.speech.sentences import load_sentences, words_of
from pipeline.study.summary import summarize_study
from resources import resource_path

#: The audio-visual speaker: a female voice, as in the paper.
AV_SPEAKER = VoiceSpec(name="spk01", variant="f2", rate_wpm=150, pitch=58, pitch_range=55)
UTTERANCES_PER_TAKE = 5


def draw_prosody(uid: str, text: str, rng: np.random.Generator) -> UtteranceSpec:
    """Per-utterance speaking rate and per-word emphasis (one or two stressed words)."""
    words = tuple(words_of(text))
    emphasis = 1.0 + rng.normal(0.0, 0.04, len(words))
    for idx in rng.choice(len(words), size=min(len(words), int(rng.integers(1, 3))),
                          replace=False):
        emphasis[idx] = rng.uniform(1.15, 1.4)
    if len(words) > 3 and rng.random() < 0.3:          # a reduced, hurried word
        emphasis[int(rng.integers(len(words)))] = rng.uniform(0.8, 0.9)
    rate = float(np.clip(np.exp(rng.normal(0.0, 0.1)), 0.8, 1.25))
    return UtteranceSpec(uid, text, words, rate, tuple(float(e) for e in np.clip(emphasis, 0.8, 1.4)))


def _prepare_out(out: Path, overwrite: bool) -> None:
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FacelabError("the folder exists and is not empty; choose another folder or "
                               "pass --force to replace a demo study", path=out)
        if not (out / "study.toml").is_file():
            raise FacelabError("refusing to replace a folder that is not a facelab study",
                               path=out)


def build_demo(out: str | Path, *, utterances: int = 40, voices: int = 4, seed: int = 0,
               rig: str | None = None, lab: LabConfig | str | Path | None = None,
               markers: str | None = None, overwrite: bool = False,
               workers: int | None = None,
               progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Path:
    """Write a complete demo study to ``out`` and return its path.

    Parameters
    ----------
    out
        Study folder to create (must be absent or empty, or a study when ``overwrite``).
    utterances
        Number of sentences the audio-visual speaker reads (default 40; 200 is paper-sized).
    voices
        Number of audio-only voices reading the same sentences (default 4; 16 in the paper).
    seed
        Random seed: the same seed gives the same study.
    rig
        The stereo rig preset (:data:`pipeline.demo.rig.RIG_PRESETS`), replacing ``lab.rig``:
        ``"bumblebee"`` (the paper's parallel 120 mm camera, the default), ``"converging"`` (a
        toed-in 200 mm pair), ``"wide"`` or ``"random"``.
    lab
        The lab (:class:`pipeline.demo.lab_config.LabConfig`: rig, marker layout, head motion,
        occluders, light, stickers, voices) or the path of a lab file
        (:func:`pipeline.demo.lab_config.read_lab_config`); default ``LabConfig()``.
    markers
        The marker layout, replacing ``lab.markers``: ``"shipped"``, ``"paper-minimal"`` or the
        path of a layout file.
    workers
        Processes that render video (default: the number of cores, at most 4).
    progress, cancel
        ``progress(fraction, message)`` and ``cancel() -> bool`` callbacks.
    """
    out = Path(out).resolve()
    if not 1 <= utterances <= 1000:
        raise FacelabError(f"must be between 1 and 1000, got {utterances}", field="utterances")
    if not 0 <= voices <= 64:
        raise FacelabError(f"must be between 0 and 64, got {voices}", field="voices")
    if lab is None:
        lab = LabConfig()
    elif not isinstance(lab, LabConfig):
        lab = read_lab_config(lab)
    if rig is not None:
        lab = replace(lab, rig=rig)          # checks the preset
    if markers is not None:
        lab = replace(lab, markers=markers if markers in LAYOUTS else str(Path(markers).resolve()))
    markers_path = Path(resource_path(LAYOUTS[lab.markers]) if lab.markers in LAYOUTS
                        else lab.markers)
    layout = read_markers(markers_path)
    n_takes = -(-utterances // UTTERANCES_PER_TAKE)
    for k, event in enumerate(lab.occluders):
        if event.take > n_takes and lab.occluders != DEFAULT_OCCLUDERS:
            raise FacelabError(f"is take {event.take}, but {utterances} sentences make "
                               f"{n_takes} takes", field=f"occluder[{k}].take")
    _prepare_out(out, overwrite)
    report = progress or no_progress
    with atomic_folder(out) as work:
        _build_into(work, utterances=utterances, n_voices=voices, seed=seed, lab=lab,
                    layout=layout, markers=markers_path, workers=workers, progress=report,
                    cancel=cancel)
        check_cancel(cancel)
    report(1.0, "done")
    return out


def _build_into(study: Path, *, utterances: int, n_voices: int, seed: int, lab: LabConfig,
                layout, markers: Path, workers, progress, cancel) -> None:

    rng = np.random.default_rng(seed)
    sentences = load_sentences()
    if utterances > len(sentences):
        raise FacelabError(f"only {len(sentences)} sentences are shipped, asked for "
                           f"{utterances}", field="utterances")
    order = rng.permutation(len(sentences))[:utterances]
    texts = [sentences[i] for i in sorted(order)]
    uids = [f"u{k + 1:03d}" for k in range(utterances)]
    voices = other_voices(n_voices, rng, lab.voices)
    calibration = true_rig(np.random.default_rng([seed, 1]), lab.rig, ranges=lab.rig_ranges)
    distance = rig_head_distance_mm(lab.rig, calibration)

    truth.write_study_files(study, seed=seed, texts=dict(zip(uids, texts)),
                            av_speaker=AV_SPEAKER, voices=voices, calibration=calibration,
                            rig=lab.rig, markers=markers, layout=layout)
    write_text_atomic(study / "truth" / "lab.toml", lab_config_toml(lab))
    progress(0.0, "calibration board")
    truth.write_board(study, calibration, rng=np.random.default_rng([seed, 2]), cancel=cancel,
                      distance_mm=board_distance_mm(lab.rig, calibration),
                      progress=lambda f, m: progress(0.02 * f, f"calibration board: {m}"))
    check_cancel(cancel)

    # The audio-visual speaker: synthesize every sentence with its own prosody.
    av_specs = [draw_prosody(u, t, rng) for u, t in zip(uids, texts)]
    av_speech = []
    for k, spec in enumerate(av_specs):
        check_cancel(cancel)
        av_speech.append(synthesize(spec.words, AV_SPEAKER, emphasis=spec.emphasis,
                                    rate_factor=spec.rate_factor))
        progress(0.02 + 0.06 * (k + 1) / len(av_specs), f"voice {AV_SPEAKER.name}")

    takes = take_sim.plan_takes(av_specs, av_speech, per_take=UTTERANCES_PER_TAKE,
                                rng=np.random.default_rng([seed, 3]))
    style = take_sim.av_style(seed)
    jobs = [take_sim.simulate_take(plan, layout=layout, style=style,
                                   occluders=tuple(e for e in lab.occluders if e.take == i + 1),
                                   rng=np.random.default_rng([seed, 4, i]),
                                   calibration=calibration, head=lab.head, imaging=lab.imaging,
                                   head_distance_mm=distance)
            for i, plan in enumerate(takes)]
    points = take_sim.render_takes(study, jobs, calibration=calibration, seed=seed,
                                   workers=workers, cancel=cancel, stickers=lab.stickers, layout=layout,
                                   exposure_s=lab.imaging.exposure_ms / 1000.0,
                                   progress=lambda f, m: progress(0.09 + 0.78 * f, m))
    for job in jobs:
        truth.write_take_truth(study, job, points[job.name], layout=layout)

    # Audio-only voices read the same sentences; their visual truth is the same face driven by
    # their own timing and prosody.
    # Each utterance draws its prosody and its motion from streams of its own, so how many numbers
    # one utterance's motion takes (it depends on its speech) never shifts the next utterance.
    for v, voice in enumerate(voices):
        for k, spec in enumerate(av_specs):
            check_cancel(cancel)
            mine = draw_prosody(spec.uid, spec.text, np.random.default_rng([seed, 5, v, k, 0]))
            speech = synthesize(mine.words, voice, emphasis=mine.emphasis,
                                rate_factor=mine.rate_factor)
            motion = take_sim.simulate_utterance(speech, mine, layout=layout, style=style,
                                                 rng=np.random.default_rng([seed, 5, v, k, 1]))
            truth.write_audio_only(study, voice.name, mine, speech, motion, layout=layout)
        progress(0.87 + 0.12 * (v + 1) / max(len(voices), 1), f"voice {voice.name}")


def describe_demo(study: str | Path) -> str:
    """A short human summary of a built demo study: what is where."""

    summary = summarize_study(study)
    lines = [f"Demo study written to {summary.path}",
             f"  recordings: {len(summary.recordings)} takes, "
             f"{sum(r.n_frames for r in summary.recordings)} stereo frames, "
             f"{sum(r.n_utterances for r in summary.recordings)} utterances",
             "  speakers:   " + ", ".join(f"{s.speaker} ({s.kind}, {s.n_utterances} utt., "
                                           f"{s.duration_s:.0f} s)" for s in summary.speakers),
             f"  audio:      {summary.total_audio_s:.0f} s in all",
             f"  rig:        {summary.path / 'rig' / 'calibration.yaml'} and board views in rig/board/",
             f"  truth:      {summary.path / 'truth'} (see docs/demo-lab.md)"]
    if summary.problems:
        lines.append(f"  problems:   {len(summary.problems)} (run: facelab validate {summary.path})")
        lines.extend(f"    {p}" for p in summary.problems[:10])
    else:
        lines.append("  validate:   no problems found")
    return "\n".join(lines)
