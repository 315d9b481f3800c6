"""Turkish text to speech with phone timings: the voices of ``facelab say`` and the Face tab.

Consumes a line of Turkish text (any punctuation, numbers and abbreviations: they are
normalised by :func:`pipeline.speech.g2p.transcribe`) and a voice choice — an espeak-ng Turkish
variant (``m1`` … ``m8``, ``f1`` … ``f5``, or any other shipped variant), a speaking rate in
words per minute and a pitch 0–100 — and produces

- :func:`speak`: a :class:`pipeline.speech.espeak.Speech` (mono float32 at 22050 Hz with tr29
  phone timings that tile it), spoken by the same engine as the demo lab's voices;
- :func:`write_wav`: its samples as a 16-bit WAV, atomically.

Mike speaking the result is :mod:`pipeline.mpeg4.text_to_face`.

This wraps :mod:`pipeline.speech.espeak` without changing it: the demo's voices stay
deterministic (the engine is only asked to speak; its settings are set on every call).
"""
from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np
import soundfile

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import FacelabError
from pipeline.speech.espeak import VoiceSpec, available_variants, synthesize
from pipeline.speech.g2p import transcribe

#: The voices offered first (the GUI's list): espeak's Turkish male and female variants.
MAIN_VOICES = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "m8", "f1", "f2", "f3", "f4", "f5")
DEFAULT_VOICE = "m1"
DEFAULT_RATE_WPM = 160
DEFAULT_PITCH = 50
#: espeak's speaking-rate range, words per minute.
RATE_RANGE_WPM = (80, 450)
#: espeak's pitch range (0 lowest, 100 highest; 50 is the voice's own).
PITCH_RANGE = (0, 100)


def voice_names() -> tuple[str, ...]:
    """Every voice :func:`speak` accepts: :data:`MAIN_VOICES` first, then espeak's others."""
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
    spec = make_voice(voice, rate_wpm=rate_wpm, pitch=pitch)
    return synthesize(list(text_words(text)), spec)


def write_wav(samples: np.ndarray, rate_hz: int, path: str | PathLike) -> Path:
    """Write mono ``samples`` (float, ±1) as 16-bit PCM WAV, atomically."""

    path = Path(path)
    with atomic_path(path) as tmp:
        soundfile.write(str(tmp), np.clip(np.asarray(samples, float), -1, 1), int(rate_hz),
                        subtype="PCM_16", format="WAV")
    return path


