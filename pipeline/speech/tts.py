"""Turkish text to speech with phone timings, and from it Mike speaking (``facelab say``).

Consumes a line of Turkish text (any punctuation, numbers and abbreviations: they are
normalised by :func:`pipeline.speech.g2p.transcribe`) and a voice choice — an espeak-ng Turkish
variant (``m1`` … ``m8``, ``f1`` … ``f5``, or any other shipped variant), a speaking rate in
words per minute and a pitch 0–100 — and produces

- :func:`speak`: a :class:`pipeline.speech.espeak.Speech` (mono float32 at 22050 Hz with tr29
  phone timings that tile it), spoken by the same engine as the demo lab's voices;
- :func:`say`: a :class:`pipeline.mpeg4.video_export.FaceAnimation` synthesized from that speech by a
  trained model with the voice's own phone timings as the alignment (no forced alignment);
- :func:`write_say`: the result as ``X.mp4`` (H.264 with the audio), ``X.fap`` (with ``X.wav``
  beside it, which the Face tab plays with it) or ``X.wav`` (with ``X.TextGrid`` beside it, which
  ``facelab synthesize`` and the Face tab read as its alignment). Every file is written
  atomically; a failure removes the files of the same call that it had already written.

This wraps :mod:`pipeline.speech.espeak` without changing it: the demo's voices stay
deterministic (the engine is only asked to speak; its settings are set on every call).
"""
from __future__ import annotations

import contextlib
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError, check_cancel

#: The voices offered first (the GUI's list): espeak's Turkish male and female variants.
MAIN_VOICES = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "m8", "f1", "f2", "f3", "f4", "f5")
DEFAULT_VOICE = "m1"
DEFAULT_RATE_WPM = 160
DEFAULT_PITCH = 50
#: espeak's speaking-rate range, words per minute.
RATE_RANGE_WPM = (80, 450)
#: espeak's pitch range (0 lowest, 100 highest; 50 is the voice's own).
PITCH_RANGE = (0, 100)
#: What ``write_say`` writes for each ``--out`` suffix (the first is ``out`` itself).
OUTPUTS = {".mp4": (".mp4",), ".fap": (".fap", ".wav"), ".wav": (".wav", ".TextGrid")}


def voice_names() -> tuple[str, ...]:
    """Every voice :func:`speak` accepts: :data:`MAIN_VOICES` first, then espeak's others."""
    from pipeline.speech.espeak import available_variants
    shipped = available_variants()
    return tuple(v for v in MAIN_VOICES if v in shipped) + \
        tuple(v for v in shipped if v not in MAIN_VOICES)


def make_voice(voice: str = DEFAULT_VOICE, *, rate_wpm: float = DEFAULT_RATE_WPM,
               pitch: float = DEFAULT_PITCH):
    """A checked :class:`pipeline.speech.espeak.VoiceSpec`.

    Parameters
    ----------
    voice : an espeak Turkish variant name (``m1``; ``tr+m1`` is accepted too).
    rate_wpm : speaking rate, words per minute (80–450).
    pitch : 0–100 (50: the variant's own pitch).

    Raises
    ------
    FacelabError
        An unknown voice (the message lists the main ones), a rate or pitch out of range.
    """
    from pipeline.speech.espeak import VoiceSpec
    name = str(voice).strip().removeprefix("tr+")
    if name not in voice_names():
        raise FacelabError(f"is {voice!r}, which is not a voice of the built-in Turkish voice "
                           f"(try {', '.join(MAIN_VOICES)})", field="voice")
    lo, hi = RATE_RANGE_WPM
    if not (np.isfinite(rate_wpm) and lo <= rate_wpm <= hi):
        raise FacelabError(f"is {rate_wpm!r} words per minute; expected {lo}–{hi}", field="rate")
    lo, hi = PITCH_RANGE
    if not (np.isfinite(pitch) and lo <= pitch <= hi):
        raise FacelabError(f"is {pitch!r}; expected {lo}–{hi} (50: the voice's own)",
                           field="pitch")
    return VoiceSpec(name=name, variant=name, rate_wpm=int(round(rate_wpm)),
                     pitch=int(round(pitch)))


def text_words(text: str) -> tuple[str, ...]:
    """The words to speak: ``text`` normalised by :func:`pipeline.speech.g2p.transcribe`.

    Raises
    ------
    FacelabError
        Empty text, text without words, or a word with letters outside the Turkish alphabet
        (the message names the word and the letters).
    """
    from pipeline.speech.g2p import transcribe
    if not isinstance(text, str) or not text.strip():
        raise FacelabError(f"is empty ({text!r}): give the Turkish words to say", field="text")
    try:
        return transcribe(text).words
    except FacelabError as error:
        raise FacelabError(error.message, field="text") from None


def speak(text: str, *, voice: str = DEFAULT_VOICE, rate_wpm: float = DEFAULT_RATE_WPM,
          pitch: float = DEFAULT_PITCH):
    """``text`` spoken by the built-in Turkish voice.

    Returns
    -------
    pipeline.speech.espeak.Speech
        audio (n,) float32 at 22050 Hz; tr29 phones (``sil`` first and last) tiling
        [0, n / 22050] s; one word timing per normalised word.
    """
    from pipeline.speech.espeak import synthesize
    spec = make_voice(voice, rate_wpm=rate_wpm, pitch=pitch)
    return synthesize(list(text_words(text)), spec)


def animation_from_speech(speech, model, *, title: str = "", fps: float = 25.0):
    """Synthesize ``speech`` (a voice's :class:`Speech`) with ``model``, its phones as alignment.

    Returns
    -------
    pipeline.mpeg4.video_export.FaceAnimation
        one ``synthesized`` FAP track at ``fps`` and the voice's audio at 22050 Hz.
    """
    from pipeline.core.audio import ANALYSIS_RATE_HZ, Audio, resample
    from pipeline.mpeg4.video_export import FaceAnimation, speech_alignment, synthesized_faps
    samples = np.asarray(speech.audio, dtype=float)
    audio = Audio(resample(samples, from_hz=speech.sample_rate, to_hz=ANALYSIS_RATE_HZ),
                  ANALYSIS_RATE_HZ)
    seq = synthesized_faps(model, audio, speech_alignment(speech), fps=fps)
    title = title or " ".join(w.text for w in speech.words)
    return FaceAnimation({"synthesized": seq}, samples, int(speech.sample_rate), title)


def say(text: str, model, *, voice: str = DEFAULT_VOICE, rate_wpm: float = DEFAULT_RATE_WPM,
        pitch: float = DEFAULT_PITCH, fps: float = 25.0, progress=None, cancel=None):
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


def write_wav(samples: np.ndarray, rate_hz: int, path: str | PathLike) -> Path:
    """Write mono ``samples`` (float, ±1) as 16-bit PCM WAV, atomically."""
    import soundfile

    from pipeline.core.atomic import atomic_path
    path = Path(path)
    with atomic_path(path) as tmp:
        soundfile.write(str(tmp), np.clip(np.asarray(samples, float), -1, 1), int(rate_hz),
                        subtype="PCM_16", format="WAV")
    return path


def write_say(animation, out_path: str | PathLike, *, speech=None, view: str = "front",
              exaggeration: float = 1.0, size: tuple[int, int] = (480, 480), progress=None,
              cancel=None) -> tuple[Path, ...]:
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
    from pipeline.formats.fap import write_fap
    from pipeline.formats.textgrid import write_textgrid
    from pipeline.mpeg4.video_export import VIEWS, export_video, speech_alignment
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
