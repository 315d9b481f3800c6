"""Turkish grapheme-to-phoneme conversion into the tr29 phone set (the paper's section 3.3).

Consumes a transcript (one line of Turkish text, FORMATS.md §6) and optionally a pronunciation
lexicon (``resources/lexicon_tr.tsv`` format: ``word<TAB>phones separated by spaces``);
produces a :class:`Transcription`: the normalised words and their tr29 phones (FORMATS.md §7),
and from it the phone sequence an aligner is given (``sil`` at both ends, ``sp`` allowed
between words).

Normalisation, in order:

- Unicode NFC; Turkish lower-casing (``İ`` → ``i``, ``I`` → ``ı``, the rest as usual), so
  ``IŞIK`` → ``ışık``; circumflex vowels ``â î û`` → ``a i u``.
- Punctuation is stripped; an apostrophe inside a word joins its parts (``Ankara'da`` →
  ``ankarada``); a hyphen separates words.
- Numbers are spelled out: integers (``1.000.000`` with thousands dots, up to the
  quintillions), decimals with ``virgül`` (``3,5`` and ``3.5`` → ``üç virgül beş``; a dot
  followed by exactly three digits is a thousands dot), dates ``dd.mm.yyyy``, ordinals
  (``3.`` followed by a word in lower case → ``üçüncü``; at the end of a sentence it is a full
  stop), years as ordinary numbers (``1923`` → ``bin dokuz yüz yirmi üç``), suffixes after an
  apostrophe joined to the last number word (``1923'te`` → ``... üçte``), ``%50`` →
  ``yüzde elli``.
- Abbreviations are spelled out: titles and dotted forms (``Dr.`` ``Prof.`` ``vb.`` ``vs.``
  ...), units (``TL``, ``km``, ``kg``, ``cm``, ``m²`` ...; the one-letter ones only after a
  number), and acronyms: an upper-case word that cannot be a Turkish syllable string
  (``TBMM``, ``CHP``, ``ABD``) is read letter by letter (``te be me me``); one that can
  (``NATO``, ``TÜBİTAK``, ``IŞIK``) is read as a word.
- Each letter is one tr29 phone (``LETTER_TO_PHONE``; ``ğ`` → ``G1``) unless the lexicon lists
  the word (a lexicon entry also wins over the abbreviation and acronym rules).

A letter outside the Turkish alphabet (``q w x ä`` ...) is refused with the word named.
"""
from __future__ import annotations

import functools
import re
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from pipeline.core.errors import FacelabError
from pipeline.formats.common import read_text_file
from pipeline.formats.phoneset import LETTER_TO_PHONE, SHORT_PAUSE, SILENCE, TR29_PHONES
from resources import resource_path

#: The pronunciation lexicon facelab ships (used when ``lexicon`` is None).
DEFAULT_LEXICON = resource_path("lexicon_tr.tsv")

_VOWELS = frozenset("aeıioöuü")
_CIRCUMFLEX = str.maketrans("âîûÂÎÛ", "aiuAİU")

ONES = ("sıfır", "bir", "iki", "üç", "dört", "beş", "altı", "yedi", "sekiz", "dokuz")
TENS = ("", "on", "yirmi", "otuz", "kırk", "elli", "altmış", "yetmiş", "seksen", "doksan")
SCALES = ("", "bin", "milyon", "milyar", "trilyon", "katrilyon", "kentilyon")
MONTHS = ("ocak", "şubat", "mart", "nisan", "mayıs", "haziran", "temmuz", "ağustos", "eylül",
          "ekim", "kasım", "aralık")
#: Names of the letters, for acronyms read letter by letter (TDK).
LETTER_NAMES: dict[str, str] = {
    "a": "a", "b": "be", "c": "ce", "ç": "çe", "d": "de", "e": "e", "f": "fe", "g": "ge",
    "ğ": "yumuşak ge", "h": "he", "ı": "ı", "i": "i", "j": "je", "k": "ke", "l": "le",
    "m": "me", "n": "ne", "o": "o", "ö": "ö", "p": "pe", "r": "re", "s": "se", "ş": "şe",
    "t": "te", "u": "u", "ü": "ü", "v": "ve", "y": "ye", "z": "ze",
}
#: Abbreviations written with a full stop (keys in lower case, without the stop).
DOTTED_ABBREVIATIONS: dict[str, str] = {
    "dr": "doktor", "prof": "profesör", "doç": "doçent", "yrd": "yardımcı", "av": "avukat",
    "müh": "mühendis", "vb": "ve benzeri", "vs": "vesaire", "örn": "örneğin", "bkz": "bakınız",
    "sn": "sayın", "no": "numara", "cad": "caddesi", "sok": "sokağı", "mah": "mahallesi",
    "apt": "apartmanı", "yy": "yüzyıl", "mö": "milattan önce", "ms": "milattan sonra",
    "tel": "telefon", "st": "saat", "dk": "dakika", "sa": "saat",
}
#: Dotted abbreviations that are also Turkish words ("av", "tel"): read out only when capitalised.
_ALSO_WORDS = frozenset({"av", "tel", "sok"})
#: Units and other abbreviations read out wherever they stand (keys as written).
UNITS: dict[str, str] = {
    "TL": "türk lirası", "km": "kilometre", "kg": "kilogram", "cm": "santimetre",
    "mm": "milimetre", "mg": "miligram", "ml": "mililitre", "gr": "gram", "lt": "litre",
    "km²": "kilometrekare", "m²": "metrekare", "cm²": "santimetrekare", "m³": "metreküp",
    "cm³": "santimetreküp", "km/sa": "kilometre saat", "kWh": "kilovatsaat",
}
#: Units read out only right after a number (elsewhere they are words or letters).
UNITS_AFTER_NUMBER: dict[str, str] = {
    "m": "metre", "g": "gram", "l": "litre", "sn": "saniye", "dk": "dakika", "sa": "saat",
    "ha": "hektar", "t": "ton",
}
#: Upper-case words that could be read as Turkish words but are spelled letter by letter.
SPELLED_ACRONYMS = frozenset({"AB", "AK", "İTÜ", "BM", "AŞ"})

_TOKEN = re.compile(r"""
    (?P<number>\d+(?:[.,]\d+)*)(?:['’](?P<nsuffix>[^\W\d_]+)|(?P<stop>\.(?!\d)))?
  | (?P<word>[^\W\d_]+(?:['’][^\W\d_]+)*(?:/[^\W\d_]+)?[²³]?)(?P<wstop>\.)?
  | (?P<symbol>[%&+])
""", re.VERBOSE)


@dataclass(frozen=True)
class Transcription:
    """A transcript as words and their tr29 phones.

    Attributes
    ----------
    words
        Normalised Turkish spelling, one item per spoken word (numbers and abbreviations
        spelled out).
    phones_per_word
        The tr29 phones of each word (no ``sil`` / ``sp``), same length as ``words``.
    allow_sp
        Whether an aligner may put an optional ``sp`` between words.
    """

    words: tuple[str, ...]
    phones_per_word: tuple[tuple[str, ...], ...]
    allow_sp: bool = True


def turkish_lower(text: str) -> str:
    """Lower-case with Turkish rules: ``İ`` → ``i``, ``I`` → ``ı``, the rest as ``str.lower``."""
    return text.replace("İ", "i").replace("I", "ı").lower().replace("i̇", "i")


def _normalise_word(word: str) -> str:
    return turkish_lower(unicodedata.normalize("NFC", word).translate(_CIRCUMFLEX))


# --- numbers -------------------------------------------------------------------------------

def _below_thousand(n: int) -> list[str]:
    hundreds, rest = divmod(n, 100)
    words = ([] if hundreds < 2 else [ONES[hundreds]]) + (["yüz"] if hundreds else [])
    tens, ones = divmod(rest, 10)
    return words + ([TENS[tens]] if tens else []) + ([ONES[ones]] if ones else [])


def cardinal_words(n: int) -> list[str]:
    """Turkish words of a non-negative integer (``1923`` → ``bin dokuz yüz yirmi üç``).

    ``100`` is ``yüz`` and ``1000`` is ``bin`` (no ``bir``); larger scales keep it
    (``bir milyon``). Raises FacelabError above 10²¹ − 1.
    """
    if n < 0 or n >= 1000 ** len(SCALES):
        raise FacelabError(f"number {n} is outside 0 … 10^{3 * len(SCALES)} − 1", field="number")
    if n == 0:
        return [ONES[0]]
    words: list[str] = []
    for power in range(len(SCALES) - 1, -1, -1):
        group = (n // 1000 ** power) % 1000
        if group == 0:
            continue
        if not (power == 1 and group == 1):
            words += _below_thousand(group)
        words += [SCALES[power]] if power else []
    return words


def _ordinal_suffix(word: str) -> str:
    """``-(I)ncI`` with vowel harmony; ``dört`` softens to ``dörd-``."""
    last_vowel = next(c for c in reversed(word) if c in _VOWELS)
    harmony = {"a": "ı", "ı": "ı", "e": "i", "i": "i", "o": "u", "u": "u", "ö": "ü", "ü": "ü"}
    v = harmony[last_vowel]
    stem = "dörd" if word == "dört" else word
    return stem + ("nc" + v if word[-1] in _VOWELS else v + "nc" + v)


def ordinal_words(n: int) -> list[str]:
    """Turkish ordinal of a non-negative integer (``3`` → ``üçüncü``, ``21`` → ``yirmi birinci``)."""
    words = cardinal_words(n)
    return words[:-1] + [_ordinal_suffix(words[-1])]


def _number_words(text: str) -> list[str]:
    """Words of a written number: ``1.000.000``, ``3,5``, ``3.5``, ``12.05.2024``, ``007``."""
    date = re.fullmatch(r"(\d{1,2})\.(\d{1,2})\.(\d{4})", text)
    if date and 1 <= int(date[1]) <= 31 and 1 <= int(date[2]) <= 12:
        return cardinal_words(int(date[1])) + [MONTHS[int(date[2]) - 1]] \
            + cardinal_words(int(date[3]))
    integer, _, fraction = text.rpartition(",") if "," in text else (text, "", "")
    groups = integer.split(".")
    if len(groups) > 1 and not (len(groups[0]) <= 3 and all(len(g) == 3 for g in groups[1:])):
        if len(groups) > 2 or fraction:                      # not a thousands pattern
            return [w for g in groups for w in _number_words(g)] \
                + (["virgül"] + _fraction_words(fraction) if fraction else [])
        integer, fraction = groups[0], groups[1]           # "3.5": a decimal point
    else:
        integer = "".join(groups)
    words = cardinal_words(int(integer))
    return words + (["virgül"] + _fraction_words(fraction) if fraction else [])


def _fraction_words(digits: str) -> list[str]:
    """Digits after the decimal comma: leading zeros one by one, then the rest as a number."""
    zeros = len(digits) - len(digits.lstrip("0"))
    rest = digits[zeros:]
    return [ONES[0]] * zeros + (cardinal_words(int(rest)) if rest else [])


def _join_suffix(words: list[str], suffix: str) -> list[str]:
    """Attach an apostrophe suffix to the last word (``dört`` + ``üncü`` → ``dördüncü``)."""
    last = words[-1]
    if last == "dört" and suffix[:1] in _VOWELS:
        last = "dörd"
    return words[:-1] + [last + suffix]


# --- acronyms ------------------------------------------------------------------------------

_ONSETS = re.compile(r"^(?:[^aeıioöuü]?|[bcçdfgğhjkpstvz][rl]|s[ptkmnlv])$")


def _pronounceable(word: str) -> bool:
    """Whether a lower-case word can be a string of Turkish syllables (loan onsets allowed)."""
    runs = re.split(r"[aeıioöuü]+", word)
    if len(runs) < 2:                                         # no vowel
        return False
    onset, middles, coda = runs[0], runs[1:-1], runs[-1]
    final_ok = len(coda) < 2 or (len(coda) == 2 and (coda[0] in "lrnmsşyzfhğ" or coda in
                                                      ("kt", "pt", "ks")))
    return bool(_ONSETS.match(onset)) and all(len(m) <= 3 for m in middles) and final_ok


def _is_spelled_acronym(token: str) -> bool:
    letters = token.translate(_CIRCUMFLEX)
    if len(letters) < 2 or not letters.isupper() or not letters.isalpha():
        return False
    return letters in SPELLED_ACRONYMS or not _pronounceable(_normalise_word(letters))


# --- words ---------------------------------------------------------------------------------

def _expand_number(match: re.Match, rest: str) -> list[str]:
    """Words of a number token; ``rest`` is the text after it (for the ordinal full stop)."""
    digits = match["number"]
    ordinal = bool(match["stop"]) and digits.isdigit() \
        and re.match(r"\s*[^\W\d_]", rest) is not None and not rest.lstrip()[0].isupper()
    words = ordinal_words(int(digits)) if ordinal else _number_words(digits)
    return _join_suffix(words, _normalise_word(match["nsuffix"])) if match["nsuffix"] else words


def _expand(text: str, lexicon: Mapping[str, tuple[str, ...]]) -> list[tuple[str, str]]:
    """(written token, spoken word) pairs: numbers, abbreviations and acronyms spelled out."""
    text = unicodedata.normalize("NFC", text)
    out: list[tuple[str, str]] = []
    after_number = False
    for match in _TOKEN.finditer(text):
        token = match.group(0)
        if match["number"]:
            words = _expand_number(match, text[match.end():])
        elif match["symbol"]:
            words = [{"%": "yüzde", "&": "ve", "+": "artı"}[match["symbol"]]]
        else:
            words = _expand_word(match["word"], bool(match["wstop"]), after_number, lexicon)
        out += [(token, w) for w in words]
        after_number = bool(match["number"])
    return out


def _expand_word(word: str, stop: bool, after_number: bool,
                 lexicon: Mapping[str, tuple[str, ...]]) -> list[str]:
    """The spoken words of one written word (an abbreviation, a unit, an acronym or itself)."""
    whole = _normalise_word(re.sub(r"['’]", "", word))
    if whole in lexicon:
        return [whole]
    base, _, suffix = re.sub(r"’", "'", word).partition("'")
    suffix = _normalise_word(suffix.replace("'", ""))
    lower = _normalise_word(base)
    if stop and lower in DOTTED_ABBREVIATIONS and (lower not in _ALSO_WORDS
                                                   or base[0].isupper()):
        spoken = DOTTED_ABBREVIATIONS[lower]
    elif base in UNITS:
        spoken = UNITS[base]
    elif after_number and base in UNITS_AFTER_NUMBER:
        spoken = UNITS_AFTER_NUMBER[base]
    elif _is_spelled_acronym(base):
        spoken = " ".join(LETTER_NAMES[c] if c in LETTER_NAMES else c
                          for c in _normalise_word(base))
    else:                                   # an ordinary word ("km/sa" aside, "/" splits)
        return [w for w in re.split(r"[/²³]", whole) if w]
    words = spoken.split()
    return _join_suffix(words, suffix) if suffix else words


# --- the lexicon ---------------------------------------------------------------------------

def load_lexicon(path: str | PathLike) -> dict[str, tuple[str, ...]]:
    """Read a pronunciation lexicon: ``word<TAB>phones separated by spaces``, one a line.

    Blank lines and lines starting with ``#`` are skipped. Words are normalised like
    transcripts (Turkish lower case, no circumflex); phones must be tr29 phonemes (not
    ``sil`` / ``sp``).

    Returns
    -------
    dict
        Normalised word → tuple of tr29 phones.

    Raises
    ------
    FacelabError
        Unreadable file, a line without a TAB, an empty word or pronunciation, a phone outside
        tr29 (the message names the file, the line and the phone), or a word listed twice.
    """
    path = Path(path)
    text = read_text_file(path)
    lexicon: dict[str, tuple[str, ...]] = {}
    first_line: dict[str, int] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        field = f"line {number}"
        word, tab, pronunciation = line.partition("\t")
        word, phones = _normalise_word(word.strip()), tuple(pronunciation.split())
        if not tab or not word or not phones:
            raise FacelabError(f"is {line!r}; expected 'word<TAB>phones separated by spaces'",
                               path=path, field=field)
        bad = [p for p in phones if p not in TR29_PHONES]
        if bad:
            raise FacelabError(f"word {word!r} uses phone {bad[0]!r}, which is not a tr29 phone "
                               f"({' '.join(TR29_PHONES)})", path=path, field=field)
        if word in lexicon:
            raise FacelabError(f"word {word!r} is listed twice (first on line "
                               f"{first_line[word]})", path=path, field=field)
        lexicon[word], first_line[word] = phones, number
    return lexicon


@functools.cache
def _default_lexicon() -> dict[str, tuple[str, ...]]:
    return load_lexicon(DEFAULT_LEXICON)


# --- the stage -----------------------------------------------------------------------------

def word_phones(word: str, *, path: str | PathLike | None = None) -> tuple[str, ...]:
    """The tr29 phones of a normalised word by the one-phone-per-letter rule.

    Raises
    ------
    FacelabError
        A letter outside the Turkish alphabet; the message names the word.
    """
    bad = sorted({c for c in word if c not in LETTER_TO_PHONE})
    if bad:
        raise FacelabError(f"word {word!r} has {'a letter' if len(bad) == 1 else 'letters'} "
                           f"outside the Turkish alphabet: {', '.join(map(repr, bad))}",
                           path=path, field="transcript")
    return tuple(LETTER_TO_PHONE[c] for c in word)


def transcribe(text: str, *, lexicon: Mapping[str, tuple[str, ...]] | str | PathLike | None = None,
               allow_sp: bool = True, path: str | PathLike | None = None) -> Transcription:
    """Turn a Turkish transcript into words and tr29 phones.

    Parameters
    ----------
    text
        One transcript (any punctuation, numbers and abbreviations allowed).
    lexicon
        Word → phones overrides: a mapping (as :func:`load_lexicon` returns), a lexicon
        file, or None for the shipped ``resources/lexicon_tr.tsv`` (pass ``{}`` for none).
    allow_sp
        Recorded in the result: whether an aligner may insert ``sp`` between words.
    path
        The transcript file, named in error messages.

    Returns
    -------
    Transcription

    Raises
    ------
    FacelabError
        A word with letters outside the Turkish alphabet (named, with ``path``), or a text
        without any word.
    """
    if not isinstance(text, str):
        raise FacelabError(f"must be text, got {type(text).__name__}", path=path,
                           field="transcript")
    if lexicon is None:
        lexicon = _default_lexicon()
    elif isinstance(lexicon, (str, PathLike)):
        lexicon = load_lexicon(lexicon)
    words, phones = [], []
    for written, spoken in _expand(text, lexicon):
        for word in spoken.split():
            word = _normalise_word(word)
            try:
                pronunciation = lexicon[word] if word in lexicon else word_phones(word)
            except FacelabError as exc:
                where = f" (written {written!r})" if _normalise_word(written) != word else ""
                raise FacelabError(exc.message + where, path=path, field=exc.field) from None
            words.append(word)
            phones.append(tuple(pronunciation))
    if not words:
        raise FacelabError(f"holds no word ({text[:60]!r})", path=path, field="transcript")
    return Transcription(tuple(words), tuple(phones), bool(allow_sp))


def phone_sequence(transcription: Transcription, *, sp_between_words: bool = False) -> list[str]:
    """The phones to align: ``sil``, the words' phones, ``sil``.

    Parameters
    ----------
    sp_between_words
        Put an ``sp`` between every two words (only when ``transcription.allow_sp``); an
        aligner that makes ``sp`` optional decides itself and leaves this False.

    Returns
    -------
    list of str
        tr29 labels, ``sil`` first and last.
    """
    sequence = [SILENCE]
    for k, phones in enumerate(transcription.phones_per_word):
        if k and sp_between_words and transcription.allow_sp:
            sequence.append(SHORT_PAUSE)
        sequence += phones
    return sequence + [SILENCE]
