"""Speaker voices of the demo lab: espeak-ng variants with drawn pitch, rate and vocal tract.

Consumes a random generator (or the named seeds below) and a range set; produces
:class:`pipeline.speech.espeak.VoiceSpec` values, one per simulated speaker.

Two range sets (:data:`VOICE_RANGES`):

- ``"default"``: today's demo voices (pitch 55-79 for the female variants, 20-49 for the male
  ones, 130-189 wpm, pitch range 35-69, the variants' own formants). :func:`other_voices` with
  these ranges makes exactly the draws the demo has always made, so a demo study of a given seed
  keeps its voices.
- ``"wide"``: wider pitch (45-94 / 10-59), rate (110-229 wpm) and pitch range (20-89), and a
  vocal-tract scale: every formant frequency of the variant times 0.88-1.14 (a shorter or longer
  vocal tract, :attr:`~pipeline.speech.espeak.VoiceSpec.formant_scale`).

:data:`HELD_OUT_VOICE_SEEDS` names the seeds of voices kept for measuring how facelab does on
speakers it was never tuned on (:func:`held_out_voices`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.speech.espeak import VoiceSpec

#: The variants the audio-only voices take in turn (:func:`other_voices`).
VARIANT_CYCLE: tuple[str, ...] = ("m1", "f1", "m3", "f3", "m5", "f4", "m7", "f5", "m2", "m4",
                                  "m6", "m8", "f2", "m1", "f1", "m3")
#: The espeak-ng variants a held-out voice is drawn from (8 male, 5 female).
VARIANTS: tuple[str, ...] = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "m8",
                             "f1", "f2", "f3", "f4", "f5")

#: Seeds of the held-out voices (:func:`held_out_voices`). NEVER tune anything on these voices:
#: no parameter, threshold or design choice of facelab may be chosen by looking at what it does
#: on them. They exist only to be measured once a change is finished (issue 15), so that the
#: figures they give stand for speakers facelab has never met. Fixed before any measurement.
HELD_OUT_VOICE_SEEDS: tuple[int, ...] = (150501, 150502, 150503, 150504, 150505, 150506,
                                         150507, 150508)


@dataclass(frozen=True)
class VoiceRanges:
    """Where a voice's settings are drawn from.

    Integer ranges are half-open ``[low, high)`` (``numpy`` ``integers``); ``formant_scale`` is
    a closed interval drawn uniformly, or None to keep the variant's own formants (and draw
    nothing for them).

    Attributes
    ----------
    female_pitch, male_pitch : espeak pitch (0-100) of the female (``f*``) and male variants.
    rate_wpm : speaking rate, words per minute.
    pitch_range : espeak pitch range (0-100).
    formant_scale : factor on every formant frequency (vocal-tract length), or None.
    """

    female_pitch: tuple[int, int] = (55, 80)
    male_pitch: tuple[int, int] = (20, 50)
    rate_wpm: tuple[int, int] = (130, 190)
    pitch_range: tuple[int, int] = (35, 70)
    formant_scale: tuple[float, float] | None = None


#: The named range sets.
VOICE_RANGES: dict[str, VoiceRanges] = {
    "default": VoiceRanges(),
    "wide": VoiceRanges(female_pitch=(45, 95), male_pitch=(10, 60), rate_wpm=(110, 230),
                        pitch_range=(20, 90), formant_scale=(0.88, 1.14)),
}


def voice_ranges(ranges: str | VoiceRanges) -> VoiceRanges:
    """The :class:`VoiceRanges` of a name of :data:`VOICE_RANGES` (or the ranges themselves).

    Raises
    ------
    FacelabError
        An unknown name.
    """
    if isinstance(ranges, VoiceRanges):
        return ranges
    if ranges not in VOICE_RANGES:
        raise FacelabError(f"is {ranges!r}; expected one of {', '.join(VOICE_RANGES)}",
                           field="voice ranges")
    return VOICE_RANGES[ranges]


def draw_voice(name: str, variant: str, rng: np.random.Generator,
               ranges: str | VoiceRanges = "default") -> VoiceSpec:
    """One voice of ``variant``: pitch, rate, pitch range (and formant scale) drawn in that order.

    Parameters
    ----------
    name
        The speaker's name (``spk02``).
    variant
        An espeak-ng variant (``m1`` .. ``m8``, ``f1`` .. ``f5``); ``f*`` draw a female pitch.
    rng
        The draws come from it, in the order pitch, rate, pitch range, formant scale (the last
        only when the ranges have one).
    ranges
        A name of :data:`VOICE_RANGES` or a :class:`VoiceRanges`.
    """
    r = voice_ranges(ranges)
    pitch = int(rng.integers(*(r.female_pitch if variant.startswith("f") else r.male_pitch)))
    rate = int(rng.integers(*r.rate_wpm))
    pitch_range = int(rng.integers(*r.pitch_range))
    scale = 1.0 if r.formant_scale is None else round(float(rng.uniform(*r.formant_scale)), 2)
    return VoiceSpec(name=name, variant=variant, rate_wpm=rate, pitch=pitch,
                     pitch_range=pitch_range, formant_scale=scale)


def other_voices(n: int, rng: np.random.Generator,
                 ranges: str | VoiceRanges = "default") -> list[VoiceSpec]:
    """``n`` audio-only voices ``spk02``, ``spk03``, ...: the variants of :data:`VARIANT_CYCLE`
    in turn, with pitches, rates and pitch ranges drawn from ``rng`` (:func:`draw_voice`).

    With the default ranges these are the draws of the demo lab's voices since its first
    version (the same ``rng`` state gives the same voices).
    """
    return [draw_voice(f"spk{k + 2:02d}", VARIANT_CYCLE[k % len(VARIANT_CYCLE)], rng, ranges)
            for k in range(n)]


def held_out_voices(n: int = len(HELD_OUT_VOICE_SEEDS),
                    ranges: str | VoiceRanges = "wide") -> list[VoiceSpec]:
    """The first ``n`` held-out voices ``ho01``, ``ho02``, ...: one per seed of
    :data:`HELD_OUT_VOICE_SEEDS`, its variant drawn from :data:`VARIANTS` and its settings
    from ``ranges`` (the wide ranges by default), all from ``default_rng(seed)``.

    Never tune on these voices (see :data:`HELD_OUT_VOICE_SEEDS`).

    Raises
    ------
    FacelabError
        ``n`` outside 1..len(HELD_OUT_VOICE_SEEDS).
    """
    if not 1 <= n <= len(HELD_OUT_VOICE_SEEDS):
        raise FacelabError(f"must be between 1 and {len(HELD_OUT_VOICE_SEEDS)} (the named "
                           f"held-out seeds), got {n}", field="n")
    voices = []
    for k, seed in enumerate(HELD_OUT_VOICE_SEEDS[:n]):
        rng = np.random.default_rng(seed)
        variant = VARIANTS[int(rng.integers(len(VARIANTS)))]
        voices.append(draw_voice(f"ho{k + 1:02d}", variant, rng, ranges))
    return voices
