"""Tests of pipeline.speech.g2p: Turkish text → words and tr29 phones.

References: Turkish orthography (number names, letter names written out by hand), an
independent number-words parser (round trip), libespeak-ng's own Turkish number reading, and
the demo speech engine's tr29 phone timings for the sentence list.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import LETTER_TO_PHONE, PAUSES, SHORT_PAUSE, SILENCE, TR29_PHONES
from pipeline.speech.espeak import VoiceSpec, synthesize
from pipeline.speech.g2p import (
    DEFAULT_LEXICON,
    Transcription,
    cardinal_words,
    load_lexicon,
    ordinal_words,
    phone_sequence,
    transcribe,
)
from pipeline.speech.sentences import load_sentences, words_of

ENGINE = VoiceSpec("t")


def spoken(text: str, **kwargs) -> str:
    return " ".join(transcribe(text, lexicon={}, **kwargs).words)


def engine_phones(words: list[str]) -> list[str]:
    """tr29 phones (no pauses) of the demo speech engine for ``words``."""
    return [p.label for p in synthesize(words, ENGINE).phones if p.label not in PAUSES]


def g2p_phones(text: str) -> list[str]:
    return [p for p in phone_sequence(transcribe(text)) if p not in PAUSES]


# --- an independent reader of Turkish number words ---------------------------------------

_UNITS = {w: i for i, w in enumerate(("sıfır", "bir", "iki", "üç", "dört", "beş", "altı", "yedi",
                                      "sekiz", "dokuz"))}
_TENS = {w: 10 * (i + 1) for i, w in enumerate(("on", "yirmi", "otuz", "kırk", "elli", "altmış",
                                                "yetmiş", "seksen", "doksan"))}
_BIG = {"bin": 10 ** 3, "milyon": 10 ** 6, "milyar": 10 ** 9, "trilyon": 10 ** 12}


def parse_number_words(words: list[str]) -> int:
    total, group = 0, 0
    for w in words:
        if w in _UNITS:
            group += _UNITS[w]
        elif w in _TENS:
            group += _TENS[w]
        elif w == "yüz":
            group = (group or 1) * 100
        else:
            total += (group or 1) * _BIG[w]
            group = 0
    return total + group


# --- case, punctuation, letters ----------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    ("IŞIK", "ışık"), ("İSTANBUL", "istanbul"), ("Işıl İnci", "ışıl inci"),
    ("ÇİĞDEM ŞÖYLE ÜZÜLDÜ", "çiğdem şöyle üzüldü"), ("Kâtip hâlâ Hûbî", "katip hala hubi"),
])
def test_turkish_case_rules_and_circumflex(text, words):
    assert spoken(text) == words


def test_one_phone_per_letter_as_the_phone_set_says():
    tr = transcribe("Ağaç, ığdır; çöğür üşüdü!", lexicon={})
    for word, phones in zip(tr.words, tr.phones_per_word):
        assert phones == tuple(LETTER_TO_PHONE[c] for c in word)
    assert "G1" in tr.phones_per_word[0]


@pytest.mark.parametrize("text, words", [
    ("Ankara'da", "ankarada"), ("Ali’nin kitabı", "alinin kitabı"),
    ("«Merhaba», dedi (sessizce)...", "merhaba dedi sessizce"),
    ("Çanakkale-İstanbul yolu?!", "çanakkale istanbul yolu"),
])
def test_punctuation_and_apostrophes(text, words):
    assert spoken(text) == words


@pytest.mark.parametrize("text, word, letter", [
    ("Bu bir quiz sorusu", "quiz", "q"), ("wifi var mı", "wifi", "w"),
    ("Taxi geldi", "taxi", "x"), ("Käse", "käse", "ä"),
])
def test_letters_outside_turkish_name_the_word_and_file(text, word, letter, tmp_path):
    transcript = tmp_path / "u001.txt"
    with pytest.raises(FacelabError) as info:
        transcribe(text, path=transcript)
    message = str(info.value)
    assert repr(word) in message and repr(letter) in message and str(transcript) in message


def test_empty_transcript_is_refused():
    with pytest.raises(FacelabError, match="no word"):
        transcribe(" ... !? ")


# --- numbers -----------------------------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    ("0", "sıfır"), ("7", "yedi"), ("10", "on"), ("19", "on dokuz"), ("100", "yüz"),
    ("101", "yüz bir"), ("1000", "bin"), ("1923", "bin dokuz yüz yirmi üç"),
    ("2024", "iki bin yirmi dört"), ("1000000", "bir milyon"), ("1.000.000", "bir milyon"),
    ("3.5", "üç virgül beş"), ("3,5", "üç virgül beş"), ("3,05", "üç virgül sıfır beş"),
    ("200", "iki yüz"), ("2000", "iki bin"), ("1.500", "bin beş yüz"),
    ("3000000000", "üç milyar"),
])
def test_numbers_spelled_out(text, words):
    assert spoken(text) == words


@pytest.mark.parametrize("text, words", [
    ("3. sınıf", "üçüncü sınıf"), ("1. gün", "birinci gün"), ("4. kat", "dördüncü kat"),
    ("21. yüzyıl", "yirmi birinci yüzyıl"), ("6. ay", "altıncı ay"), ("100. yıl", "yüzüncü yıl"),
    ("Sonuç 3.", "sonuç üç"), ("Sayı 3. Sonra", "sayı üç sonra"),
    ("4'üncü", "dördüncü"), ("1923'te", "bin dokuz yüz yirmi üçte"), ("90'lı", "doksanlı"),
    ("29.10.1923", "yirmi dokuz ekim bin dokuz yüz yirmi üç"), ("%50", "yüzde elli"),
])
def test_ordinals_years_dates_suffixes(text, words):
    assert spoken(text) == words


def test_ordinal_vowel_harmony():
    expected = ["birinci", "ikinci", "üçüncü", "dördüncü", "beşinci", "altıncı", "yedinci",
                "sekizinci", "dokuzuncu", "onuncu"]
    assert [ordinal_words(n)[-1] for n in range(1, 11)] == expected


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0, max_value=10 ** 15 - 1))
def test_number_words_round_trip_through_an_independent_parser(n):
    words = cardinal_words(n)
    assert parse_number_words(words) == n
    assert transcribe(str(n), lexicon={}).words == tuple(words)
    assert not (n >= 1000 and words[0] == "bir" and words[1] == "bin")   # "bin", not "bir bin"


def test_numbers_agree_with_espeak_reading_them(rng):
    """libespeak-ng spells digits out itself: its tr29 phones must equal the G2P's."""
    numbers = [0, 7, 10, 19, 100, 101, 1000, 1923, 2024, 1000000]
    numbers += [int(x) for x in rng.integers(0, 10 ** 9, size=12)]
    for n in numbers:
        assert g2p_phones(str(n)) == engine_phones([str(n)]), n
    assert g2p_phones("3,5") == engine_phones(["3,5"])


# --- abbreviations -----------------------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    ("Dr. Ayşe", "doktor ayşe"), ("Prof. Dr. Ali", "profesör doktor ali"),
    ("elma, armut vb. meyveler", "elma armut ve benzeri meyveler"),
    ("kalem, defter vs.", "kalem defter vesaire"), ("5 TL", "beş türk lirası"),
    ("3 km yol", "üç kilometre yol"), ("2 kg un", "iki kilogram un"),
    ("10 cm", "on santimetre"), ("120 m² ev", "yüz yirmi metrekare ev"),
    ("5 m ileride", "beş metre ileride"), ("m harfi", "m harfi"),
    ("TBMM", "te be me me"), ("CHP ve ABD", "ce he pe ve a be de"),
    ("NATO TÜBİTAK", "nato tübitak"), ("KDV'den", "ke de veden"),
    ("Bir av. Av. Mehmet", "bir av avukat mehmet"),
])
def test_abbreviations_and_acronyms(text, words):
    assert spoken(text) == words


# --- the lexicon -------------------------------------------------------------------------

def test_lexicon_overrides_words(tmp_path):
    path = tmp_path / "lex.tsv"
    path.write_text("# test lexicon\nAğabey\ta b i\ntbmm\tm e c l i s\n\n", encoding="utf-8")
    lexicon = load_lexicon(path)
    assert lexicon == {"ağabey": ("a", "b", "i"), "tbmm": ("m", "e", "c", "l", "i", "s")}
    tr = transcribe("Ağabey TBMM'de", lexicon=path)
    assert tr.words == ("ağabey", "te", "be", "me", "mede")   # the entry is for "tbmm" only
    assert tr.phones_per_word[0] == ("a", "b", "i")
    assert transcribe("TBMM", lexicon=lexicon).phones_per_word == (lexicon["tbmm"],)
    assert transcribe("ağabey", lexicon={}).phones_per_word[0] == ("a", "G1", "a", "b", "e", "y")


def test_shipped_lexicon_is_valid_and_used_by_default():
    lexicon = load_lexicon(DEFAULT_LEXICON)
    assert lexicon and all(set(p) <= set(TR29_PHONES) for p in lexicon.values())
    word, phones = next(iter(lexicon.items()))
    assert transcribe(word).phones_per_word == (phones,)


@pytest.mark.parametrize("content, needle", [
    ("ev\te v\nkedi\tk e D i\n", "line 2: word 'kedi' uses phone 'D'"),
    ("ev e v\n", "line 1"),
    ("ev\te v\nev\te e v\n", "line 2: word 'ev' is listed twice"),
    ("ev\t\n", "line 1"),
    ("ev\te sp v\n", "phone 'sp'"),
])
def test_bad_lexicon_lines_name_file_line_and_phone(tmp_path, content, needle):
    path = tmp_path / "bad.tsv"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(FacelabError) as info:
        load_lexicon(path)
    assert str(path) in str(info.value) and needle in str(info.value)


# --- the phone sequence ------------------------------------------------------------------

def test_phone_sequence_has_sil_at_both_ends_and_optional_sp():
    tr = transcribe("dağ evi", lexicon={})
    plain = phone_sequence(tr)
    assert plain == [SILENCE, "d", "a", "G1", "e", "v", "i", SILENCE]
    with_sp = phone_sequence(tr, sp_between_words=True)
    assert with_sp == plain[:4] + [SHORT_PAUSE] + plain[4:]
    no_sp = transcribe("dağ evi", lexicon={}, allow_sp=False)
    assert isinstance(no_sp, Transcription) and not no_sp.allow_sp
    assert phone_sequence(no_sp, sp_between_words=True) == plain


# --- agreement with the demo's speech engine ---------------------------------------------

def test_agrees_with_the_speech_engine_on_sentences(rng):
    sentences = load_sentences()
    sample = rng.choice(len(sentences), size=40, replace=False)
    agree = [g2p_phones(sentences[k]) == engine_phones(words_of(sentences[k])) for k in sample]
    assert np.mean(agree) == 1.0, [sentences[k] for k, ok in zip(sample, agree) if not ok]
