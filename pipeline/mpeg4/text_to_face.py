"""Mike speaking typed Turkish text (``facelab say``, the Face tab's text mode).

Consumes a line of Turkish text and a voice (:mod:`pipeline.speech.tts`) and a trained model
(:mod:`pipeline.codebook.model`); produces

- :func:`say`: a :class:`pipeline.mpeg4.video_export.FaceAnimation` synthesized from the voice's
  speech by the model with the voice's own phone timings as the alignment (no forced alignment);
- :func:`write_say`: the result as ``X.mp4`` (H.264 with the audio), ``X.fap`` (with ``X.wav``
  beside it, which the Face tab plays with it) or ``X.wav`` (with ``X.TextGrid`` beside it, which
  ``facelab synthesize`` and the Face tab read as its alignment). Every file is written
  atomically; a failure removes the files of the same call that it had already written.
"""
from __future__ import annotations

import contextlib
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.audio import ANALYSIS_RATE_HZ, Audio, resample
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.fap import write_fap
from pipeline.formats.textgrid import write_textgrid
from pipeline.mpeg4.video_export import VIEWS, FaceAnimation, export_video, speech_alignment, synthesized_faps
from pipeline.speech.tts import DEFAULT_PITCH, DEFAULT_RATE_WPM, DEFAULT_VOICE, make_voice, speak, write_wav

#: What ``write_say`` writes for each ``--out`` suffix (the first is ``out`` itself).
OUTPUTS = {".mp4": (".mp4",), ".fap": (".fap", ".wav"), ".wav": (".wav", ".TextGrid")}


def animation_from_speech(speech, model, *, title: str = "", fps: float = 25.0):
    """Synthesize ``speech`` (a voice's :class:`Speech`) with ``model``, its phones as alignment.

    Returns
    -------
    pipeline.mpeg4.video_export.FaceAnimation
        one ``synthesized`` FAP track at ``fps`` and the voice's audio at 22050 Hz.
    """
    samples = np.asarray(speech.audio, dtype=float)
    audio = Audio(resample(samples, from_hz=speech.sample_rate, to_hz=ANALYSIS_RATE_HZ),
                  ANALYSIS_RATE_HZ)
    seq = synthesized_faps(model, audio, speech_alignment(speech), fps=fps)
    title = title or " ".join(w.text for w in speech.words)
    return FaceAnimation({"synthesized": seq}, samples, int(speech.sample_rate), title)


def say(text: str, model, *, voice: str = DEFAULT_VOICE, rate_wpm: float = DEFAULT_RATE_WPM,
        pitch: float = DEFAULT_PITCH, fps: float = 25.0,
        progress: ProgressFn | None = None, cancel: CancelFn | None = None):
    """Turkish ``text`` → the built-in voice → synthesis by ``model``: a FaceAnimation.

    The voice's phone timings are the alignment (no forced alignment). See :func:`speak`.
    """
    spec = make_voice(voice, rate_wpm=rate_wpm, pitch=pitch)     # check before speaking
    if progress is not None:
        progress(0.05, f"speaking with voice {spec.name}")
    speech = speak(text, voice=spec.name, rate_wpm=spec.rate_wpm, pitch=spec.pitch)
    check_cancel(cancel)
    if progress is not None:
        progress(0.4, f"{speech.duration_s:.2f} s of speech; synthesizing")
    animation = animation_from_speech(speech, model, fps=fps)
    if progress is not None:
        progress(1.0, "synthesized")
    return animation


def say_outputs(out_path: str | PathLike) -> tuple[Path, ...]:
    """The files :func:`write_say` writes for ``out_path`` (checked suffix)."""
    out = Path(out_path)
    suffixes = OUTPUTS.get(out.suffix.lower())
    if suffixes is None:
        raise FacelabError(f"has suffix {out.suffix!r}; expected one of "
                           f"{', '.join(OUTPUTS)}", path=out, field="--out")
    return tuple(out.with_suffix(s) for s in suffixes)


def write_say(animation, out_path: str | PathLike, *, speech=None, view: str = "front",
              exaggeration: float = 1.0, size: tuple[int, int] = (480, 480), progress: ProgressFn | None = None,
              cancel: CancelFn | None = None) -> tuple[Path, ...]:
    """Write a :func:`say` result as ``.mp4``, ``.fap`` (+ ``.wav``) or ``.wav`` (+ ``.TextGrid``).

    Parameters
    ----------
    animation : the synthesized animation (its audio is the voice's).
    out_path : ``X.mp4``, ``X.fap`` or ``X.wav``; the other files go beside it (:data:`OUTPUTS`).
    speech : the voice's :class:`Speech`, needed for the ``.TextGrid`` of an ``X.wav``.
    view, exaggeration, size : of the video (:func:`pipeline.mpeg4.video_export.export_video`).

    Returns
    -------
    The written paths, ``out_path`` first. On an error or a cancel none of them is left.
    """
    paths = say_outputs(out_path)
    if view not in VIEWS:
        raise FacelabError(f"is {view!r}; expected one of {', '.join(VIEWS)}", field="view")
    if paths[0].suffix.lower() == ".wav" and speech is None:
        raise FacelabError("needs the voice's speech for its TextGrid", path=paths[0])
    written: list[Path] = []
    try:
        for path in paths:
            check_cancel(cancel)
            suffix = path.suffix.lower()
            if suffix == ".mp4":
                export_video(animation, path, view=view, exaggeration=exaggeration, size=size,
                             progress=progress, cancel=cancel)
            elif suffix == ".fap":
                write_fap(animation.tracks["synthesized"], path)
            elif suffix == ".wav":
                write_wav(animation.samples, animation.rate_hz, path)
            else:
                write_textgrid(speech_alignment(speech), path)
            written.append(path)
    except BaseException:
        for path in written:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        raise
    if progress is not None:
        progress(1.0, f"written {paths[0].name}")
    return paths
