"""Tests of pipeline.speech.sentences and the shipped resources/sentences_tr.txt."""
from __future__ import annotations

import re
from collections import Counter

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import LETTER_TO_PHONE, TR29_PHONES
from pipeline.speech.sentences import (
    DEFAULT_SENTENCES,
    letters_to_phones,
    load_sentences,
    phone_coverage,
    turkish_lower,
    words_of,
)

TURKISH_LETTERS = "abcçdefgğhıijklmnoöprsştuüvyz"


@pytest.fixture(scope="module")
def shipped() -> list[str]:
    return load_sentences()


def test_shipped_list_has_200_everyday_sentences_of_3_to_9_words(shipped):
    assert len(shipped) >= 200
    assert len(set(shipped)) == len(shipped)
    for sentence in shipped:
        assert 3 <= len(words_of(sentence)) <= 9, sentence
        assert not re.search(r"\d", sentence), sentence
        assert not re.search(r"\b[A-ZÇĞİÖŞÜ]{2,}\b|\.\w", sentence), sentence   # abbreviations
        letters = {c for c in turkish_lower(sentence) if c.isalpha()}
        assert letters <= set(TURKISH_LETTERS), (sentence, letters - set(TURKISH_LETTERS))


def test_shipped_file_has_a_header_and_is_utf8():
    text = DEFAULT_SENTENCES.read_bytes().decode("utf-8")
    assert text.startswith("#")


def test_every_phone_is_covered_at_least_20_times(shipped):
    coverage = phone_coverage(shipped)
    assert list(coverage) == list(TR29_PHONES)
    assert min(coverage.values()) >= 20, {p: n for p, n in coverage.items() if n < 20}
    for phone in ("p", "b", "m", "o", "O1", "u", "U1"):
        assert coverage[phone] >= 60, phone


def test_coverage_matches_an_independent_letter_count(shipped):
    text = turkish_lower(" ".join(shipped))
    letters = Counter(c for c in text if c in LETTER_TO_PHONE)
    coverage = phone_coverage(shipped)
    for letter, phone in LETTER_TO_PHONE.items():
        assert coverage[phone] == letters[letter]


def test_coverage_known_answer():
    coverage = phone_coverage(["Baba ağaç!", "Işık"])
    expected = dict.fromkeys(TR29_PHONES, 0) | {"b": 2, "a": 4, "G1": 1, "C1": 1, "I1": 2,
                                                "S1": 1, "k": 1}
    assert coverage == expected


def test_turkish_lower_handles_dotted_and_dotless_i():
    assert turkish_lower("IŞIK İZMİR Iğdır") == "ışık izmir ığdır"
    assert letters_to_phones("İğne") == ["i", "G1", "n", "e"]
    assert letters_to_phones("Işık") == ["I1", "S1", "I1", "k"]
    assert letters_to_phones("hâlâ") == ["h", "a", "l", "a"]


def test_words_of_strips_punctuation_and_keeps_turkish_letters():
    assert words_of("Çok güzel, değil mi?") == ["Çok", "güzel", "değil", "mi"]
    assert words_of("  Şu... öğle — yemeği!  ") == ["Şu", "öğle", "yemeği"]
    assert words_of("«Ali'nin» evi") == ["Ali'nin", "evi"]
    assert words_of("") == []


@given(st.lists(st.text(alphabet=TURKISH_LETTERS + TURKISH_LETTERS.upper(), min_size=1,
                        max_size=12), min_size=1, max_size=8),
       st.sampled_from([" ", ", ", "; ", " - ", "... "]))
def test_words_of_round_trips_joined_words(words, separator):
    assert words_of(separator.join(words) + "?") == words
    for word in words:
        assert len(letters_to_phones(word)) == len(word)


def test_load_sentences_reads_comments_and_blank_lines(tmp_path):
    path = tmp_path / "s.txt"
    path.write_text("# header\n\n  Bir iki üç.  \n# more\nDört beş altı.\n", encoding="utf-8")
    assert load_sentences(path) == ["Bir iki üç.", "Dört beş altı."]


@pytest.mark.parametrize("content", [b"", b"# only a header\n\n   \n"])
def test_empty_list_is_refused_naming_the_file(tmp_path, content):
    path = tmp_path / "empty.txt"
    path.write_bytes(content)
    with pytest.raises(FacelabError, match="empty.txt"):
        load_sentences(path)


def test_unreadable_or_non_utf8_file_is_refused_naming_the_file(tmp_path):
    with pytest.raises(FacelabError, match="missing.txt"):
        load_sentences(tmp_path / "missing.txt")
    path = tmp_path / "latin1.txt"
    path.write_bytes("Güzel bir gün.\n".encode("latin-1"))
    with pytest.raises(FacelabError, match="latin1.txt.*UTF-8"):
        load_sentences(path)
    with pytest.raises(FacelabError, match="folder"):
        (tmp_path / "folder").mkdir()
        load_sentences(tmp_path / "folder")
