"""The demo lab's Turkish sentence list and letter-based phone counts.

Consumes ``resources/sentences_tr.txt`` (UTF-8, one sentence a line, ``#`` comment lines)
and produces plain lists of sentences and words. Turkish is written almost phonemically,
so the letter-to-phone rule (one tr29 phone per letter, FORMATS.md §7) is the reference
pronunciation for coverage counts and for checking synthesized phone sequences.
"""
from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

from pipeline.core.errors import FacelabError
from pipeline.formats.common import read_text_file
from pipeline.formats.phoneset import LETTER_TO_PHONE, TR29_PHONES
from resources import resource_path

#: The shipped sentence list.
DEFAULT_SENTENCES = resource_path("sentences_tr.txt")

# A word is a run of letters (any script, so Turkish letters are kept), digits or
# apostrophes inside a word ("Ali'nin"); everything else separates or is stripped.
_CIRCUMFLEX = str.maketrans("âîû", "aiu")
_WORD = re.compile(r"[^\W_]+(?:['’][^\W_]+)*")


def turkish_lower(text: str) -> str:
    """Lower-case ``text`` with Turkish rules (``İ`` → ``i``, ``I`` → ``ı``)."""
    return text.replace("İ", "i").replace("I", "ı").lower().replace("i̇", "i")


def letters_to_phones(word: str) -> list[str]:
    """The tr29 phones of ``word`` by the one-phone-per-letter rule.

    The circumflex vowels ``â î û`` count as ``a i u``; other characters outside the
    Turkish alphabet (digits, apostrophes, ``q w x``) are skipped.

    Examples
    --------
    >>> letters_to_phones("Şöyle")
    ['S1', 'O1', 'y', 'l', 'e']
    """
    plain = turkish_lower(word).translate(_CIRCUMFLEX)
    return [LETTER_TO_PHONE[c] for c in plain if c in LETTER_TO_PHONE]


def load_sentences(path: str | PathLike | None = None) -> list[str]:
    """Read a sentence list: one sentence a line, blank and ``#`` lines skipped.

    Parameters
    ----------
    path
        UTF-8 text file; ``None`` reads the shipped ``resources/sentences_tr.txt``.

    Returns
    -------
    list of str
        The sentences, stripped, in file order.

    Raises
    ------
    FacelabError
        When the file cannot be read, is not UTF-8 or holds no sentence.
    """
    path = Path(DEFAULT_SENTENCES if path is None else path)
    text = read_text_file(path)
    sentences = [line.strip() for line in text.splitlines()]
    sentences = [s for s in sentences if s and not s.startswith("#")]
    if not sentences:
        raise FacelabError("holds no sentence (only blank or '#' lines)", path=path)
    return sentences


def words_of(sentence: str) -> list[str]:
    """Split ``sentence`` into words, stripping punctuation and keeping Turkish letters.

    Examples
    --------
    >>> words_of("Çok güzel, değil mi?")
    ['Çok', 'güzel', 'değil', 'mi']
    """
    return _WORD.findall(sentence)


def phone_coverage(sentences: Iterable[str]) -> dict[str, int]:
    """Count each tr29 phone over ``sentences`` by the one-phone-per-letter rule.

    Returns
    -------
    dict
        Every label of ``TR29_PHONES`` (in that order) to its count; 0 where absent.
    """
    counts = Counter(p for s in sentences for w in words_of(s) for p in letters_to_phones(w))
    return {p: counts.get(p, 0) for p in TR29_PHONES}
