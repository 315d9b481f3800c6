"""Tests of pipeline.speech.espeak: libespeak-ng Turkish speech with tr29 phone timings."""
from __future__ import annotations

import hashlib
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import PAUSES, TR29_LABELS, TR29_PHONES
from pipeline.speech.espeak import (
    ESPEAK_TO_TR29,
    SAMPLE_RATE,
    Speech,
    VoiceSpec,
    available_variants,
    espeak_to_tr29,
    scale_formants,
    synthesize,
)
from pipeline.speech.sentences import letters_to_phones, load_sentences, words_of

PLAIN = VoiceSpec("spk01")
ROOT = Path(__file__).resolve().parents[1]


def median_f0_hz(audio: np.ndarray, sample_rate: int, *, fmin: float = 60.0,
                 fmax: float = 400.0) -> float:
    """Median F0 (Hz) over voiced 40 ms frames by the normalised autocorrelation peak."""
    frame, hop = int(0.04 * sample_rate), int(0.01 * sample_rate)
    lo, hi = int(sample_rate / fmax), int(sample_rate / fmin)
    estimates = []
    for start in range(0, audio.shape[0] - frame, hop):
        x = audio[start:start + frame].astype(np.float64)
        x -= x.mean()
        if np.sqrt(np.mean(x ** 2)) < 0.02:
            continue
        r = np.correlate(x, x, "full")[frame - 1:]
        r /= r[0]
        lag = lo + int(np.argmax(r[lo:hi]))
        if r[lag] > 0.5:
            estimates.append(sample_rate / lag)
    return float(np.median(estimates)) if estimates else float("nan")


def word_stats(speech: Speech, index: int) -> tuple[float, float, float]:
    """(duration s, RMS, median F0 Hz) of one word's audio."""
    word = speech.words[index]
    seg = speech.audio[int(word.start_s * speech.sample_rate):int(word.end_s * speech.sample_rate)]
    return (word.end_s - word.start_s, float(np.sqrt(np.mean(seg.astype(np.float64) ** 2))),
            median_f0_hz(seg, speech.sample_rate))


def speech_span_s(speech: Speech) -> float:
    return speech.phones[-1].start_s - speech.phones[0].end_s


def labels(speech: Speech) -> list[str]:
    return [p.label for p in speech.phones]


def assert_tiles(speech: Speech) -> None:
    phones = speech.phones
    assert phones[0].start_s == 0.0
    assert phones[-1].end_s == pytest.approx(speech.audio.shape[0] / speech.sample_rate)
    for a, b in zip(phones, phones[1:]):
        assert a.end_s == b.start_s
    assert all(p.end_s > p.start_s for p in phones)
    assert phones[0].label == "sil" and phones[-1].label == "sil"
    assert all(p.label in TR29_LABELS for p in phones)
    assert all((p.word_index == -1) == (p.label in PAUSES) for p in phones)


def test_median_f0_estimator_finds_a_known_pulse_train():
    t = np.arange(SAMPLE_RATE) / SAMPLE_RATE
    signal = 0.3 * np.sign(np.sin(2 * np.pi * 130.0 * t)) * (1 + 0.3 * np.sin(2 * np.pi * 3 * t))
    assert median_f0_hz(signal, SAMPLE_RATE) == pytest.approx(130.0, rel=0.02)


def test_baba_gives_b_a_b_a_between_silences():
    speech = synthesize(["baba"], PLAIN)
    assert speech.sample_rate == 22050
    assert speech.audio.dtype == np.float32 and speech.audio.ndim == 1
    assert np.abs(speech.audio).max() <= 1.0
    assert labels(speech) == ["sil", "b", "a", "b", "a", "sil"]
    assert_tiles(speech)
    assert speech.words[0].text == "baba"
    assert speech.words[0].start_s == speech.phones[1].start_s
    assert speech.words[0].end_s == speech.phones[-2].end_s


def test_soyle_starts_with_s1_o1_and_palatal_letters_map_to_their_phones():
    assert labels(synthesize(["şöyle"], PLAIN))[1:3] == ["S1", "O1"]
    words = ["ılık", "çocuk", "cam", "jandarma", "güzel", "kül", "iki", "lale"]
    speech = synthesize(words, PLAIN)
    for index, word in enumerate(words):
        assert [p.label for p in speech.phones if p.word_index == index] == \
            letters_to_phones(word), word


def test_silence_at_both_ends_is_silent_audio():
    speech = synthesize(["merhaba", "dünya"], VoiceSpec("spk03", "f2"))
    assert_tiles(speech)
    inner = speech.audio[int(speech.phones[1].start_s * SAMPLE_RATE):
                         int(speech.phones[-2].end_s * SAMPLE_RATE)]
    inner_rms = np.sqrt(np.mean(inner ** 2))
    assert inner_rms > 0.03
    lead, trail = speech.phones[0], speech.phones[-1]
    assert lead.end_s == pytest.approx(0.2, abs=1e-3)
    assert 0.2 - 1e-3 <= trail.end_s - trail.start_s <= 0.3 + 1e-3
    assert not speech.audio[:int(lead.end_s * SAMPLE_RATE)].any()
    tail = speech.audio[int(trail.start_s * SAMPLE_RATE):]
    assert np.sqrt(np.mean(tail ** 2)) < 0.1 * inner_rms      # espeak's last phone fades
    assert np.abs(tail[-int(0.05 * SAMPLE_RATE):]).max() < 1e-3


def test_yumusak_g_lengthens_the_vowel_as_g1():
    speech = synthesize(["dağ", "ağaç", "değil"], PLAIN)
    assert_tiles(speech)
    assert labels(speech)[1:-1] == ["d", "a", "G1", "a", "G1", "a", "C1", "d", "e", "G1",
                                    "i", "l"]
    # espeak's one long 'a' of "dağ" is shared by a and G1
    a, g1 = speech.phones[2], speech.phones[3]
    starts = [t for name, t in speech.espeak_phones if name.strip("'") == "a"]
    assert a.start_s == pytest.approx(starts[0], abs=1e-4)
    assert g1.start_s - a.start_s == pytest.approx(g1.end_s - g1.start_s, abs=1e-3)


def test_sentence_list_words_get_one_phone_per_letter():
    sentences = load_sentences()[::20]
    voice = VoiceSpec("spk02", "m3")
    for sentence in sentences:
        words = words_of(sentence)
        speech = synthesize(words, voice)
        assert_tiles(speech)
        assert [w.text for w in speech.words] == words
        for index, word in enumerate(words):
            got = [p.label for p in speech.phones if p.word_index == index]
            assert got == letters_to_phones(word), (sentence, word)
            assert speech.words[index].start_s <= speech.words[index].end_s


@pytest.mark.parametrize("low, high", [("m1", "f2"), ("m8", "f5"), ("m3", "f1")])
def test_voice_variants_differ_in_median_f0(low, high):
    words = words_of("Bugün hava çok güzel, biraz yürüyelim mi?")
    f0_low = median_f0_hz(synthesize(words, VoiceSpec("a", low)).audio, SAMPLE_RATE)
    f0_high = median_f0_hz(synthesize(words, VoiceSpec("b", high)).audio, SAMPLE_RATE)
    assert f0_high > 1.4 * f0_low


def test_pitch_parameter_raises_f0():
    words = words_of("Bugün hava çok güzel")
    f0 = [median_f0_hz(synthesize(words, VoiceSpec("a", "m3", pitch=p)).audio, SAMPLE_RATE)
          for p in (20, 50, 80)]
    assert f0[0] < f0[1] < f0[2]
    assert f0[2] > 1.3 * f0[0]


def test_rate_factor_scales_duration():
    words = words_of("Yarın sabah erkenden yola çıkacağız")
    span = {f: speech_span_s(synthesize(words, PLAIN, rate_factor=f)) for f in (0.7, 1.0, 1.4)}
    assert span[0.7] > 1.25 * span[1.0] > 1.25 * 1.2 * span[1.4]
    assert span[0.7] / span[1.4] == pytest.approx(2.0, rel=0.25)


def test_emphasis_makes_the_word_slower_louder_higher_and_leaves_neighbours():
    words = ["bugün", "hava", "çok", "güzel"]
    plain = synthesize(words, PLAIN)
    loud = synthesize(words, PLAIN, emphasis=[1.0, 1.0, 1.4, 1.0])
    soft = synthesize(words, PLAIN, emphasis=[1.0, 1.0, 0.8, 1.0])
    d0, r0, f0 = word_stats(plain, 2)
    d1, r1, f1 = word_stats(loud, 2)
    d2, r2, _ = word_stats(soft, 2)
    assert d1 > 1.2 * d0 and r1 > 1.25 * r0 and f1 > 1.05 * f0
    assert d2 < 0.95 * d0 and r2 < 0.8 * r0
    for neighbour in (0, 3):
        assert word_stats(loud, neighbour)[0] == pytest.approx(word_stats(plain, neighbour)[0],
                                                               rel=0.1)
    assert labels(loud) == labels(plain)


def test_emphasis_on_every_word_of_a_long_sentence_keeps_every_word(rng):
    words = words_of("Ördek yavruları annesinin peşinden yürüdü, bütün gün oynadılar")
    emphasis = rng.uniform(0.8, 1.4, len(words))
    speech = synthesize(words, VoiceSpec("spk04", "m5"), emphasis=emphasis)
    assert_tiles(speech)
    for index, word in enumerate(words):
        assert [p.label for p in speech.phones if p.word_index == index] == \
            letters_to_phones(word), word
    plain = synthesize(words, VoiceSpec("spk04", "m5"))
    assert speech_span_s(speech) != pytest.approx(speech_span_s(plain), rel=0.01)


def test_emphasis_survives_a_question_ending_in_a_clitic():
    words = words_of("Bu akşam sinemaya gitmek ister misin")
    plain = synthesize(words, PLAIN)
    loud = synthesize(words, PLAIN, emphasis=[1.0, 1.0, 1.4, 1.0, 1.0, 1.0])
    assert word_stats(loud, 2)[0] > 1.2 * word_stats(plain, 2)[0]
    assert labels(loud) == labels(plain)


def test_numbers_and_unusual_words_do_not_crash():
    speech = synthesize(["saat", "3", "oldu", "2024", "e-posta", "Ali'nin", "<b>&"], PLAIN)
    assert_tiles(speech)
    assert len(speech.words) == 7
    starts = [w.start_s for w in speech.words]
    assert starts == sorted(starts)


def assert_identical(a: Speech, b: Speech) -> None:
    """Same samples, phone and word timings and espeak events, exactly."""
    assert a.sample_rate == b.sample_rate
    np.testing.assert_array_equal(a.audio, b.audio)
    assert a.phones == b.phones
    assert a.words == b.words
    assert a.espeak_phones == b.espeak_phones


def fingerprint(speech: Speech) -> str:
    """sha1 of the samples and the repr of the phone timings (as a subprocess prints it)."""
    return hashlib.sha1(speech.audio.tobytes()).hexdigest() + repr(speech.phones)


A_WORDS, A_VOICE = ["merhaba", "dünya"], VoiceSpec("a", "m1")
#: Everything else that espeak could carry over: another variant (a breathy one), rate,
#: pitch, range, a longer sentence with <prosody> emphasis, a Klatt voice, a faster rate.
OTHERS = [
    (words_of("Bugün hava çok güzel, biraz yürüyelim mi?"),
     VoiceSpec("b", "f2", rate_wpm=220, pitch=80, pitch_range=20),
     dict(emphasis=[1.0, 1.4, 1.0, 0.8, 1.2, 1.0, 1.0])),
    (["bir", "iki", "üç"], VoiceSpec("c", "klatt", pitch=30), dict(rate_factor=1.3)),
    (["ağabey", "geldi"], VoiceSpec("d", "m7", rate_wpm=120, pitch=10, pitch_range=90), {}),
]


def test_the_same_input_gives_identical_speech_with_other_syntheses_between():
    first = synthesize(A_WORDS, A_VOICE)
    again = [synthesize(A_WORDS, A_VOICE)]
    for words, voice, kwargs in OTHERS:
        synthesize(words, voice, **kwargs)
        again.append(synthesize(A_WORDS, A_VOICE))
    for speech in again:
        assert_identical(first, speech)
    emphasised = [synthesize(*OTHERS[0][:2], **OTHERS[0][2]) for _ in range(2)]
    assert_identical(*emphasised)


def test_a_b_a_in_one_process_equals_a_in_a_fresh_process():
    script = ("import hashlib; from pipeline.speech.espeak import VoiceSpec, synthesize\n"
              f"s = synthesize({A_WORDS!r}, {A_VOICE!r})\n"
              "print(hashlib.sha1(s.audio.tobytes()).hexdigest() + repr(s.phones))\n")
    fresh = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                           check=True, cwd=ROOT).stdout.strip()
    in_process = [fingerprint(synthesize(A_WORDS, A_VOICE))]
    for words, voice, kwargs in OTHERS:
        synthesize(words, voice, **kwargs)
        in_process.append(fingerprint(synthesize(A_WORDS, A_VOICE)))
    assert in_process == [fresh] * len(in_process)


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
def test_the_library_is_unloaded_between_syntheses():
    """What keeps calls independent: no copy of libespeak-ng (and its statics) stays mapped."""
    synthesize(["baba"], PLAIN)
    assert "libespeak-ng" not in Path("/proc/self/maps").read_text()


def test_threads_give_the_same_speech_as_serial_calls():
    jobs = [(["merhaba", "dünya"], VoiceSpec("a", "m2")), (["güle", "güle"], VoiceSpec("b", "f3")),
            (["iyi", "akşamlar"], VoiceSpec("c", "", rate_wpm=190, pitch=70))] * 2
    serial = [synthesize(w, v) for w, v in jobs]
    with ThreadPoolExecutor(3) as pool:
        parallel = list(pool.map(lambda job: synthesize(*job), jobs))
    for a, b in zip(serial, parallel):
        assert_identical(a, b)


def test_voice_settings_do_not_leak_between_calls():
    words = ["bir", "iki", "üç"]
    first = synthesize(words, PLAIN)
    other = synthesize(words, VoiceSpec("x", "f4", rate_wpm=300, pitch=90, pitch_range=10))
    again = synthesize(words, PLAIN)
    assert_identical(first, again)
    assert median_f0_hz(other.audio, SAMPLE_RATE) > 1.3 * median_f0_hz(again.audio, SAMPLE_RATE)


def test_a_fresh_process_repeats_the_same_calls_exactly():
    script = ("import sys, hashlib; from pipeline.speech.espeak import VoiceSpec, synthesize\n"
              "for v in ('m1', 'f2', 'm1'):\n"
              "    s = synthesize(['merhaba', 'dünya'], VoiceSpec('a', v))\n"
              "    print(hashlib.sha1(s.audio.tobytes()).hexdigest(), s.phones[-2].end_s)\n")
    runs = [subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                           check=True, cwd=ROOT).stdout for _ in range(2)]
    assert runs[0] == runs[1] and len(runs[0].splitlines()) == 3
    lines = runs[0].splitlines()
    assert lines[0] == lines[2] != lines[1]       # m1, f2, m1: the second m1 is the first


def test_available_variants_include_the_speaker_voices():
    variants = available_variants()
    assert {f"m{i}" for i in range(1, 9)} | {f"f{i}" for i in range(1, 6)} <= set(variants)


def test_espeak_mnemonics_map_into_tr29():
    assert espeak_to_tr29("'a") == "a"
    assert espeak_to_tr29(",i") == "i"
    assert espeak_to_tr29("a:") == "a"
    assert espeak_to_tr29("tS") == "C1"
    assert espeak_to_tr29("dZ") == "c"
    assert espeak_to_tr29("Z") == "j"
    assert espeak_to_tr29("j") == "y"
    assert espeak_to_tr29("@") == "I1"
    assert espeak_to_tr29("W") == "O1"
    assert espeak_to_tr29("Y") == "U1"
    for pause in ("_", "_:", "_!"):
        assert espeak_to_tr29(pause) == "sp"
    assert espeak_to_tr29("") is None and espeak_to_tr29("Q") is None
    assert set(ESPEAK_TO_TR29.values()) <= set(TR29_PHONES)
    # every letter phone but G1 (realised as length or as j) is some mnemonic's label
    assert set(TR29_PHONES) - set(ESPEAK_TO_TR29.values()) == {"G1"}


@pytest.mark.parametrize("kwargs, field", [
    (dict(words=[]), "words"),
    (dict(words="baba"), "words"),
    (dict(words=["iki kelime"]), "word 0"),
    (dict(words=["baba"], emphasis=[1.0, 1.2]), "emphasis"),
    (dict(words=["baba"], emphasis=[3.0]), "emphasis"),
    (dict(words=["baba"], rate_factor=5.0), "voice 'spk01'"),
    (dict(words=["baba"], voice=VoiceSpec("spk09", "nosuch")), "voice 'spk09'"),
    (dict(words=["baba"], voice=VoiceSpec("spk09", "m1+x")), "voice 'spk09'"),
    (dict(words=["baba"], voice=VoiceSpec("spk09", pitch=120)), "voice 'spk09'"),
    (dict(words=["baba"], voice=VoiceSpec("spk09", formant_scale=1.5)), "voice 'spk09'"),
    (dict(words=["baba"], voice=VoiceSpec("spk09", formant_scale=float("nan"))), "voice 'spk09'"),
])
def test_bad_input_raises_facelab_error_naming_the_field(kwargs, field):
    kwargs.setdefault("voice", PLAIN)
    words, voice = kwargs.pop("words"), kwargs.pop("voice")
    with pytest.raises(FacelabError) as info:
        synthesize(words, voice, **kwargs)
    assert info.value.field == field


def spectral_centroid_hz(audio: np.ndarray, sample_rate: int) -> float:
    """Power-weighted mean frequency of the louder 46 ms frames."""
    n = 1024
    frames = audio[:audio.shape[0] // n * n].astype(np.float64).reshape(-1, n) * np.hanning(n)
    power = np.abs(np.fft.rfft(frames, axis=1)) ** 2
    loud = power.sum(1) > 0.05 * power.sum(1).max()
    return float((power[loud] @ np.fft.rfftfreq(n, 1 / sample_rate)).sum() / power[loud].sum())


def test_scale_formants_scales_every_formant_line_and_adds_the_missing_ones():
    text = "language variant\nname x\nformant 1 96 97 100\nformant 3 110 70 150\necho 140 10\n"
    lines = scale_formants(text, 1.1).splitlines()
    assert "formant 1 106 97 100" in lines and "formant 3 121 70 150" in lines
    assert "echo 140 10" in lines and "name x" in lines
    assert sorted(int(x.split()[1]) for x in lines if x.startswith("formant")) == list(range(9))
    assert "formant 5 110 100 100" in lines


def test_formant_scale_one_is_the_shipped_variant_and_others_move_the_spectrum():
    words = words_of("Bugün hava çok güzel, biraz yürüyelim mi?")
    shipped = synthesize(words, VoiceSpec("a", "m3"))
    one = synthesize(words, VoiceSpec("a", "m3", formant_scale=1.0))
    assert np.array_equal(shipped.audio, one.audio) and shipped.phones == one.phones
    low = synthesize(words, VoiceSpec("a", "m3", formant_scale=0.85))
    high = synthesize(words, VoiceSpec("a", "m3", formant_scale=1.2))
    centroid = [spectral_centroid_hz(s.audio, SAMPLE_RATE) for s in (low, shipped, high)]
    assert centroid[0] < 0.97 * centroid[1] and centroid[2] > 1.03 * centroid[1], centroid
    assert labels(low) == labels(shipped) == labels(high)
    assert np.array_equal(synthesize(words, VoiceSpec("a", "m3", formant_scale=0.85)).audio, low.audio)
    # a shipped voice after a scaled one is the shipped voice again
    assert np.array_equal(synthesize(words, VoiceSpec("a", "m3")).audio, shipped.audio)
    plain = synthesize(words, VoiceSpec("a", formant_scale=1.2))
    assert spectral_centroid_hz(plain.audio, SAMPLE_RATE) > \
        1.03 * spectral_centroid_hz(synthesize(words, VoiceSpec("a")).audio, SAMPLE_RATE)
