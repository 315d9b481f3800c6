"""The demo lab's voices (pipeline/demo/voices.py): draws, ranges and the held-out voices."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.demo.voices import (
    HELD_OUT_VOICE_SEEDS,
    VARIANTS,
    VOICE_RANGES,
    VoiceRanges,
    held_out_voices,
    other_voices,
    voice_ranges,
)
from pipeline.speech.espeak import FORMANT_SCALE_RANGE, VoiceSpec, available_variants

_OLD_VARIANTS = ("m1", "f1", "m3", "f3", "m5", "f4", "m7", "f5", "m2", "m4", "m6", "m8",
                 "f2", "m1", "f1", "m3")


def _old_other_voices(n, rng):
    """pipeline.demo.build.other_voices as it was before voices.py, verbatim."""
    voices = []
    for k in range(n):
        variant = _OLD_VARIANTS[k % len(_OLD_VARIANTS)]
        female = variant.startswith("f")
        pitch = int(rng.integers(55, 80) if female else rng.integers(20, 50))
        voices.append(VoiceSpec(name=f"spk{k + 2:02d}", variant=variant,
                                rate_wpm=int(rng.integers(130, 190)), pitch=pitch,
                                pitch_range=int(rng.integers(35, 70))))
    return voices


@pytest.mark.parametrize("seed", [0, 1, 8, 12345])
def test_default_ranges_make_the_old_demo_draws_and_leave_the_generator_where_it_did(seed):
    old_rng, new_rng = np.random.default_rng(seed), np.random.default_rng(seed)
    old_rng.permutation(50)                       # the demo draws its sentences first
    new_rng.permutation(50)
    assert other_voices(20, new_rng) == _old_other_voices(20, old_rng)
    assert new_rng.random() == old_rng.random()   # the draws after the voices are unchanged too


def test_default_voices_keep_the_variants_own_formants():
    assert {v.formant_scale for v in other_voices(16, np.random.default_rng(3))} == {1.0}


@pytest.mark.parametrize("name", sorted(VOICE_RANGES))
def test_draws_lie_within_their_ranges_and_repeat_with_the_seed(name):
    r = VOICE_RANGES[name]
    voices = other_voices(64, np.random.default_rng(7), name)
    assert voices == other_voices(64, np.random.default_rng(7), name)
    for v in voices:
        low, high = r.female_pitch if v.variant.startswith("f") else r.male_pitch
        assert low <= v.pitch < high
        assert r.rate_wpm[0] <= v.rate_wpm < r.rate_wpm[1]
        assert r.pitch_range[0] <= v.pitch_range < r.pitch_range[1]
        if r.formant_scale is None:
            assert v.formant_scale == 1.0
        else:
            assert r.formant_scale[0] - 0.005 <= v.formant_scale <= r.formant_scale[1] + 0.005


def test_wide_ranges_are_wider_than_the_default_and_fit_espeak():
    default, wide = VOICE_RANGES["default"], VOICE_RANGES["wide"]
    for field in ("female_pitch", "male_pitch", "rate_wpm", "pitch_range"):
        (a, b), (c, d) = getattr(default, field), getattr(wide, field)
        assert c < a and d > b, field
    assert wide.formant_scale is not None
    assert FORMANT_SCALE_RANGE[0] <= wide.formant_scale[0] < 1 < wide.formant_scale[1] \
        <= FORMANT_SCALE_RANGE[1]
    assert 0 <= wide.male_pitch[0] and wide.female_pitch[1] <= 101
    # the demo's prosody scales the rate by 0.8-1.25; espeak takes 80-450 wpm
    assert wide.rate_wpm[0] * 0.8 >= 80 and (wide.rate_wpm[1] - 1) * 1.25 <= 450


def test_wide_draws_spread_over_the_wide_ranges():
    voices = other_voices(200, np.random.default_rng(11), "wide")
    scales = np.array([v.formant_scale for v in voices])
    assert scales.min() < 0.92 and scales.max() > 1.10
    rates = np.array([v.rate_wpm for v in voices])
    assert rates.min() < 130 and rates.max() >= 190


def test_held_out_voices_are_fixed_distinct_and_from_the_wide_ranges():
    assert len(HELD_OUT_VOICE_SEEDS) >= 6 and len(set(HELD_OUT_VOICE_SEEDS)) == len(HELD_OUT_VOICE_SEEDS)
    voices = held_out_voices()
    assert len(voices) == len(HELD_OUT_VOICE_SEEDS)
    assert voices == held_out_voices()
    assert held_out_voices(6) == voices[:6]
    assert len({v.name for v in voices}) == len(voices)
    assert len({(v.variant, v.pitch, v.rate_wpm, v.formant_scale) for v in voices}) == len(voices)
    assert all(v.variant in VARIANTS and v.variant in available_variants() for v in voices)
    wide = VOICE_RANGES["wide"]
    assert all(wide.rate_wpm[0] <= v.rate_wpm < wide.rate_wpm[1] for v in voices)
    assert any(v.formant_scale != 1.0 for v in voices)
    # none of them is a development voice (the demo's voices of seed 0)
    development = other_voices(16, np.random.default_rng(0))
    assert not {(v.variant, v.pitch, v.rate_wpm) for v in voices} & \
        {(v.variant, v.pitch, v.rate_wpm) for v in development}


@pytest.mark.parametrize("n", [0, len(HELD_OUT_VOICE_SEEDS) + 1])
def test_asking_for_more_held_out_voices_than_seeds_is_an_error(n):
    with pytest.raises(FacelabError, match="held-out"):
        held_out_voices(n)


def test_unknown_ranges_name_the_choices():
    with pytest.raises(FacelabError, match="default, wide"):
        voice_ranges("narrow")
    custom = VoiceRanges(rate_wpm=(100, 101))
    assert {v.rate_wpm for v in other_voices(5, np.random.default_rng(0), custom)} == {100}
