"""The Turkish phone set ``tr29`` (FORMATS.md §7): 29 phonemes plus ``sil`` and ``sp``."""
from __future__ import annotations

#: The 29 phonemes, one per letter of the Turkish alphabet, in alphabet order.
TR29_PHONES: tuple[str, ...] = (
    "a", "b", "c", "C1", "d", "e", "f", "g", "G1", "h", "I1", "i", "j", "k", "l",
    "m", "n", "o", "O1", "p", "r", "s", "S1", "t", "u", "U1", "v", "y", "z",
)
SILENCE = "sil"
SHORT_PAUSE = "sp"
#: Every label a ``phones`` tier may carry.
TR29_LABELS: tuple[str, ...] = TR29_PHONES + (SILENCE, SHORT_PAUSE)
PAUSES = frozenset({SILENCE, SHORT_PAUSE})

#: Turkish letter -> tr29 label.
LETTER_TO_PHONE: dict[str, str] = {
    "a": "a", "b": "b", "c": "c", "ç": "C1", "d": "d", "e": "e", "f": "f", "g": "g",
    "ğ": "G1", "h": "h", "ı": "I1", "i": "i", "j": "j", "k": "k", "l": "l", "m": "m",
    "n": "n", "o": "o", "ö": "O1", "p": "p", "r": "r", "s": "s", "ş": "S1", "t": "t",
    "u": "u", "ü": "U1", "v": "v", "y": "y", "z": "z",
}
VOWELS = frozenset({"a", "e", "I1", "i", "o", "O1", "u", "U1"})


def is_tr29(label: str) -> bool:
    """True when ``label`` is a tr29 phone, ``sil`` or ``sp`` (case-sensitive)."""
    return label in TR29_LABELS
