"""Import phone alignments made by Praat or the Montreal Forced Aligner (MFA) as tr29 TextGrids.

Consumes TextGrid files in Praat's long or short text format (UTF-8, UTF-16 with a byte-order
mark, or UTF-16 without one), with a phones tier named ``phones``, ``<speaker> - phones`` (MFA's
multi-speaker output) or given by name, and optionally a words tier; and a mapping file
(``resources/mfa_tr_to_tr29.tsv`` format: ``mfa_phone<TAB>tr29 labels``). Produces an
:class:`~pipeline.formats.textgrid.Alignment` in tr29 (FORMATS.md §5, §7) that
:func:`~pipeline.formats.textgrid.write_textgrid` accepts, and, for a folder tree, the same
tree of tr29 TextGrids.

Labels are mapped after Unicode NFC with tie bars and stress marks removed (``t͡ʃ`` = ``tʃ`` →
``C1``); a mapping to several labels (a geminate ``t̪ː`` → ``t t``) splits the interval evenly.
Gaps are filled; empty labels and labels mapped to ``sil``/``sp`` are pauses: runs of adjacent
pauses merge into one, ``sil`` at the ends of the file and inside it where one was labelled
``sil``, else ``sp``. Labels without a mapping (MFA's ``spn`` for an unknown word) are refused,
each listed with its times.
"""
from __future__ import annotations

import re
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.phoneset import SHORT_PAUSE, SILENCE, TR29_LABELS, is_tr29
from pipeline.formats.textgrid import Alignment, Interval, check_alignment, write_textgrid
from resources import resource_path

#: The shipped mapping of MFA's Turkish phones to tr29.
DEFAULT_MAPPING = resource_path("mfa_tr_to_tr29.tsv")
#: Pass as ``mapping`` for TextGrids already labelled in tr29 (Praat, hand-labelled).
TR29_IDENTITY = "tr29"
MappingArg = str | PathLike | Mapping[str, tuple[str, ...]] | None

_IGNORED_MARKS = dict.fromkeys(map(ord, "\u0361\u035cˈˌ"))
_TOKEN = re.compile(r'"((?:[^"]|"")*)"|\[[^\]"\n]*\]|!.*|<(exists|absent)>'
                    r'|([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)')
_TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class ImportSummary:
    """What :func:`import_textgrids` did: the files written and the files refused (with why)."""

    written: tuple[Path, ...]
    failed: tuple[tuple[Path, str], ...]


def _key(label: str) -> str:
    return unicodedata.normalize("NFC", label).translate(_IGNORED_MARKS).strip()


def load_mapping(path: str | PathLike) -> dict[str, tuple[str, ...]]:
    """Read a phone mapping: ``mfa_phone<TAB>tr29 label(s) separated by spaces``, one a line.

    Returns
    -------
    dict
        Normalised source label → tuple of tr29 labels.

    Raises
    ------
    FacelabError
        Unreadable file, a line without a TAB, a target outside tr29 (file, line and label
        named), or a source phone listed twice.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise FacelabError(f"cannot be read as UTF-8 text ({exc})", path=path) from None
    mapping: dict[str, tuple[str, ...]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        source, tab, target = line.partition("\t")
        labels, field = tuple(target.split()), f"line {number}"
        if not tab or not _key(source) or not labels:
            raise FacelabError(f"is {line!r}; expected 'mfa_phone<TAB>tr29 label(s)'", path=path,
                               field=field)
        bad = [t for t in labels if not is_tr29(t)]
        if bad:
            raise FacelabError(f"maps {source!r} to {bad[0]!r}, which is not a tr29 label "
                               f"({' '.join(TR29_LABELS)})", path=path, field=field)
        if _key(source) in mapping:
            raise FacelabError(f"lists {source!r} a second time", path=path, field=field)
        mapping[_key(source)] = labels
    return mapping


def _resolve_mapping(mapping: MappingArg) -> dict[str, tuple[str, ...]] | None:
    """None stays None (decided per file); otherwise :func:`_mapping_of`."""
    return None if mapping is None else _mapping_of(mapping)


def _mapping_of(mapping: str | PathLike | Mapping[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    """Label → tr29 labels: ``"tr29"`` is the identity; a path is loaded; a dict is normalised."""
    if isinstance(mapping, str) and mapping == TR29_IDENTITY:
        return {label: (label,) for label in TR29_LABELS}
    if isinstance(mapping, (str, PathLike)):
        return load_mapping(mapping)
    return {_key(k): tuple(v) for k, v in mapping.items()}


# --- reading Praat's text formats ----------------------------------------------------------

def _decode(data: bytes, path: Path) -> str:
    if data.startswith(b"\xef\xbb\xbf"):
        return data[3:].decode("utf-8")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        return data.decode("utf-16")
    head = data[:200]
    if head.count(0) > len(head) // 4:                 # UTF-16 without a byte-order mark
        even_zeros = head[0::2].count(0) > head[1::2].count(0)
        return data.decode("utf-16-be" if even_zeros else "utf-16-le")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FacelabError(f"is neither UTF-8 nor UTF-16 text (byte {exc.start})",
                           path=path) from None


def _tokens(text: str) -> list:
    """Praat's reading rule: only numbers, "strings" ("" escapes a quote) and <flags> count."""
    out: list = []
    for m in _TOKEN.finditer(text):
        if m.group(1) is not None:
            out.append(m.group(1).replace('""', '"'))
        elif m.group(2) is not None:
            out.append(m.group(2) == "exists")
        elif m.group(3) is not None:
            out.append(float(m.group(3)))
    return out


def read_praat_textgrid(path: str | PathLike) -> tuple[float, float, dict[str, tuple[str, list]]]:
    """Parse a TextGrid (long or short text format) into (xmin, xmax, tiers).

    Returns
    -------
    tuple
        ``xmin_s``, ``xmax_s`` and a dict tier name → ``(class, entries)``: class
        ``"IntervalTier"`` with entries ``(start_s, end_s, label)`` or ``"TextTier"`` (a point
        tier) with entries ``(time_s, label)``, in file order.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FacelabError(f"cannot be read ({exc.strerror or exc})", path=path) from None
    tokens = _tokens(_decode(data, path))
    position = 0

    def take(kind):
        nonlocal position
        if position >= len(tokens) or not isinstance(tokens[position], kind):
            found = tokens[position] if position < len(tokens) else "the end of the file"
            raise FacelabError(f"is not a Praat TextGrid: expected a {kind.__name__} at token "
                               f"{position}, found {found!r}", path=path)
        position += 1
        return tokens[position - 1]

    if tokens[:2] != ["ooTextFile", "TextGrid"]:
        raise FacelabError("is not a Praat TextGrid text file (no 'ooTextFile' / 'TextGrid' "
                           "header)", path=path)
    position = 2
    xmin, xmax = take(float), take(float)
    exists = take(bool) if position < len(tokens) and isinstance(tokens[position], bool) else True
    tiers: dict[str, tuple[str, list]] = {}
    for _ in range(int(take(float)) if exists else 0):
        kind, name = take(str), take(str)
        take(float), take(float)
        count = int(take(float))
        if kind == "IntervalTier":
            tiers[name] = (kind, [(take(float), take(float), take(str)) for _ in range(count)])
        elif kind == "TextTier":
            tiers[name] = (kind, [(take(float), take(str)) for _ in range(count)])
        else:
            raise FacelabError(f"tier {name!r} has unknown class {kind!r}", path=path)
    return xmin, xmax, tiers


# --- mapping one file ----------------------------------------------------------------------

def _pick_tiers(tiers: dict, phones_tier: str | None, words_tier: str | None,
                path: Path) -> tuple[str, str | None]:
    names = list(tiers)
    listed = ", ".join(map(repr, names)) or "none"
    interval = [n for n in names if tiers[n][0] == "IntervalTier"]
    if phones_tier is None:
        candidates = [n for n in names if n.lower() == "phones"] \
            or [n for n in names if n.lower().endswith(" - phones")]
        if not candidates and len(interval) == 1:
            candidates = interval
        if len(candidates) != 1:
            why = "several phone tiers" if candidates else "no phones tier"
            raise FacelabError(f"has {why} (tiers: {listed}); name one with phones_tier / "
                               "--tier", path=path)
        phones_tier = candidates[0]
    elif phones_tier not in tiers:
        raise FacelabError(f"has no tier {phones_tier!r} (tiers: {listed})", path=path)
    if phones_tier not in interval:
        raise FacelabError("is a point tier; expected an IntervalTier", path=path,
                           field=f"tier {phones_tier!r}")
    if words_tier is None:
        speaker = phones_tier[:-len(" - phones")] if phones_tier.lower().endswith(" - phones") \
            else None
        guesses = ([f"{speaker} - words"] if speaker else []) + ["words"]
        words_tier = next((n for g in guesses for n in names if n.lower() == g.lower()), None)
    elif words_tier not in tiers:
        raise FacelabError(f"has no tier {words_tier!r} (tiers: {listed})", path=path)
    if words_tier is not None and words_tier not in interval:
        raise FacelabError("is a point tier; expected an IntervalTier", path=path,
                           field=f"tier {words_tier!r}")
    return phones_tier, words_tier


def _filled(entries: list, start: float, end: float) -> list[tuple[float, float, str]]:
    """Intervals sorted, gaps filled with empty labels, from ``start`` to ``end``."""
    out, t = [], start
    for a, b, label in sorted(entries):
        if a > t + _TOLERANCE_S:
            out.append((t, a, ""))
        a = max(a, t)
        if b > a + _TOLERANCE_S:
            out.append((a, b, label.strip()))
            t = b
    if end > t + _TOLERANCE_S:
        out.append((t, end, ""))
    return out


def _map_labels(intervals, mapping: dict[str, tuple[str, ...]], path: Path, field: str):
    """(start, end, tr29 label or "" for a pause) per interval; unmapped labels refused."""
    out, unmapped = [], []
    for a, b, label in intervals:
        key = _key(label)
        if not key:
            out.append((a, b, ""))
        elif key in mapping:
            targets = mapping[key]
            edges = [a + (b - a) * k / len(targets) for k in range(len(targets) + 1)]
            out += [(x, y, t) for x, y, t in zip(edges, edges[1:], targets)]
        else:
            unmapped.append((label, a, b))
    if unmapped:
        where = "; ".join(f"{label!r} at {a:.3f}–{b:.3f} s" for label, a, b in unmapped)
        hint = " ('spn' is MFA's unknown word: add it to the dictionary and realign)" \
            if any(_key(u[0]) == "spn" for u in unmapped) else ""
        raise FacelabError(f"has {len(unmapped)} label(s) with no tr29 mapping: {where}{hint}",
                           path=path, field=field)
    return out


def _merge_pauses(intervals) -> tuple[Interval, ...]:
    """Merge runs of pauses: ``sil`` at either end or where one was labelled sil, else ``sp``."""
    merged: list[list] = []
    for a, b, label in intervals:
        pause = label in ("", SILENCE, SHORT_PAUSE)
        if pause and merged and merged[-1][3]:
            merged[-1][1] = b
            merged[-1][2] = SILENCE if SILENCE in (merged[-1][2], label) else merged[-1][2]
        else:
            merged.append([a, b, label, pause])
    result = []
    for k, (a, b, label, pause) in enumerate(merged):
        if pause:
            at_end = k == 0 or k == len(merged) - 1
            label = SILENCE if at_end or label == SILENCE else SHORT_PAUSE
        result.append(Interval(float(a), float(b), label))
    return tuple(result)


def import_textgrid(path: str | PathLike, *, mapping: MappingArg = None,
                    phones_tier: str | None = None, words_tier: str | None = None) -> Alignment:
    """Read a Praat or MFA TextGrid and return its alignment in tr29.

    Parameters
    ----------
    path
        The TextGrid (long or short text format; UTF-8 or UTF-16).
    mapping
        How labels become tr29: a mapping file, a dict (label → tuple of tr29 labels),
        ``"tr29"`` for files already in tr29, or None: ``"tr29"`` when every label of the
        phones tier is a tr29 label or empty, else the shipped MFA mapping
        (``resources/mfa_tr_to_tr29.tsv``).
    phones_tier, words_tier
        Tier names; by default ``phones`` or ``<speaker> - phones`` (or the only
        IntervalTier), and ``words`` or ``<speaker> - words`` when present.

    Returns
    -------
    Alignment
        ``phones`` tiling [0, xmax] s without gaps (``sil`` first and last where the file
        starts or ends silent), ``words`` without pauses (None when there is no words tier).

    Raises
    ------
    FacelabError
        Unreadable or malformed file, missing or ambiguous tier, labels without a mapping
        (each listed with its times), or a file starting before 0 s.
    """
    path = Path(path)
    resolved = _resolve_mapping(mapping)
    xmin, xmax, tiers = read_praat_textgrid(path)
    if xmin < -_TOLERANCE_S or xmax <= max(xmin, 0.0):
        raise FacelabError(f"spans {xmin:.3f}–{xmax:.3f} s; expected 0 ≤ xmin < xmax", path=path)
    phones_name, words_name = _pick_tiers(tiers, phones_tier, words_tier, path)
    intervals = _filled(tiers[phones_name][1], 0.0, xmax)
    if resolved is None:
        tr29 = all(not _key(label) or is_tr29(_key(label)) for _, _, label in intervals)
        resolved = _mapping_of(TR29_IDENTITY if tr29 else DEFAULT_MAPPING)
    field = f"tier {phones_name!r}"
    phones = _merge_pauses(_map_labels(intervals, resolved, path, field))
    words = None
    if words_name is not None:
        words = tuple(Interval(float(a), float(b), label.strip())
                      for a, b, label in _filled(tiers[words_name][1], 0.0, xmax) if label.strip())
    alignment = Alignment(phones=phones, words=words, duration_s=float(xmax))
    check_alignment(alignment, path=path)
    return alignment


def import_textgrids(src_dir: str | PathLike, out_dir: str | PathLike, *,
                     mapping: MappingArg = None, phones_tier: str | None = None,
                     words_tier: str | None = None,
                     progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> ImportSummary:
    """Import every TextGrid under ``src_dir`` into ``out_dir``, mirroring relative paths.

    Each file goes through :func:`import_textgrid` and is written as ``NAME.TextGrid``
    (long format, tr29). A file that fails is listed in the summary with its message and the
    run goes on.

    Parameters
    ----------
    progress
        ``callable(fraction, message)``, called after each file.
    cancel
        ``callable() -> bool``, checked before each file.

    Raises
    ------
    FacelabError
        ``src_dir`` is not a folder, holds no ``*.TextGrid``, or is ``out_dir`` itself; an
        unreadable mapping file.
    CancelledError
        When ``cancel()`` returns True.
    """
    src, out = Path(src_dir), Path(out_dir)
    if not src.is_dir():
        raise FacelabError("is not a folder", path=src)
    if out.resolve() == src.resolve():
        raise FacelabError("is the source folder; the import would overwrite its files",
                           path=out)
    resolved = _resolve_mapping(mapping)
    files = sorted(p for p in src.rglob("*") if p.suffix.lower() == ".textgrid" and p.is_file()
                   and not p.resolve().is_relative_to(out.resolve()))
    if not files:
        raise FacelabError("holds no *.TextGrid file", path=src)
    written, failed = [], []
    for k, file in enumerate(files):
        check_cancel(cancel)
        relative = file.relative_to(src)
        try:
            alignment = import_textgrid(file, mapping=resolved, phones_tier=phones_tier,
                                        words_tier=words_tier)
            target = out / relative.with_suffix(".TextGrid")
            write_textgrid(alignment, target)
            written.append(target)
        except (FacelabError, OSError) as exc:
            failed.append((file, str(exc)))
        if progress is not None:
            progress((k + 1) / len(files), str(relative))
    return ImportSummary(tuple(written), tuple(failed))
