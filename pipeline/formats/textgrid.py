"""Phone alignments as Praat TextGrids (FORMATS.md §5 and §7), via praatio.

Consumes a long- or short-format TextGrid with an IntervalTier ``phones`` (tr29 labels,
covering the whole file without gaps) and optionally an IntervalTier ``words``; produces
:class:`Alignment`. Writes long-format TextGrids. Empty-label intervals of ``words`` are pauses
and are dropped on reading (and filled in again on writing).
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from praatio import textgrid as praat_textgrid
from praatio.data_classes.interval_tier import IntervalTier

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import FacelabError
from pipeline.formats.common import require_file
from pipeline.formats.phoneset import is_tr29

PHONES = "phones"
WORDS = "words"
_TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class Interval:
    """A labelled span of the audio, seconds."""
    start_s: float
    end_s: float
    label: str


@dataclass(frozen=True)
class Alignment:
    """A phone alignment: contiguous ``phones`` from 0 to ``duration_s``; optional ``words``."""
    phones: tuple[Interval, ...]
    words: tuple[Interval, ...] | None
    duration_s: float


def check_alignment(alignment: Alignment, *, path: str | PathLike | None = None,
                    check_labels: bool = True) -> None:
    """Refuse gaps, overlaps, empty labels, incomplete cover or (optionally) non-tr29 labels."""
    phones = alignment.phones
    field = f"tier {PHONES!r}"
    if not phones:
        raise FacelabError("is empty", path=path, field=field)
    t = 0.0
    for iv in phones:
        if iv.end_s <= iv.start_s:
            raise FacelabError(f"interval {iv.start_s:.3f}–{iv.end_s:.3f} s has no duration",
                               path=path, field=field)
        if iv.start_s > t + _TOLERANCE_S:
            raise FacelabError(f"has a gap from {t:.3f} s to {iv.start_s:.3f} s", path=path, field=field)
        if iv.start_s < t - _TOLERANCE_S:
            raise FacelabError(f"intervals overlap at {iv.start_s:.3f} s (the previous one ends at "
                               f"{t:.3f} s)", path=path, field=field)
        if not iv.label:
            raise FacelabError(f"has a gap (an empty label) from {iv.start_s:.3f} s to {iv.end_s:.3f} s",
                               path=path, field=field)
        t = iv.end_s
    if abs(t - alignment.duration_s) > _TOLERANCE_S:
        raise FacelabError(f"ends at {t:.3f} s but the file lasts {alignment.duration_s:.3f} s "
                           f"(the tier must cover it all)", path=path, field=field)
    if check_labels:
        unknown = [iv for iv in phones if not is_tr29(iv.label)]
        if unknown:
            where = "; ".join(f"{iv.label!r} at {iv.start_s:.3f}–{iv.end_s:.3f} s" for iv in unknown)
            labels = sorted({iv.label for iv in unknown})
            raise FacelabError(f"has labels outside tr29: {', '.join(map(repr, labels))} ({where})",
                               path=path, field=field)
    previous_end = 0.0
    for iv in alignment.words or ():
        if iv.end_s <= iv.start_s or iv.start_s < previous_end - _TOLERANCE_S \
                or iv.end_s > alignment.duration_s + _TOLERANCE_S:
            raise FacelabError(f"interval {iv.label!r} at {iv.start_s:.3f}–{iv.end_s:.3f} s overlaps "
                               f"another or lies outside 0–{alignment.duration_s:.3f} s",
                               path=path, field=f"tier {WORDS!r}")
        previous_end = iv.end_s


def _intervals(tier, name: str, path: Path) -> list[Interval]:
    if not isinstance(tier, IntervalTier):
        raise FacelabError("is a point tier; expected an IntervalTier", path=path, field=f"tier {name!r}")
    return [Interval(float(e.start), float(e.end), str(e.label).strip()) for e in tier.entries]


def read_textgrid(path: str | PathLike, *, check_labels: bool = True) -> Alignment:
    """Read a TextGrid with a ``phones`` tier (and optionally ``words``).

    Parameters
    ----------
    check_labels
        Refuse ``phones`` labels outside tr29 (the message lists each with its times).

    Raises
    ------
    FacelabError
        Missing file, unreadable TextGrid, no ``phones`` tier, gaps / overlaps / empty labels in
        ``phones``, or (with ``check_labels``) labels outside tr29.
    """
    path = require_file(path, what="TextGrid")
    try:
        tg = praat_textgrid.openTextgrid(str(path), includeEmptyIntervals=True, reportingMode="silence")
    except Exception as exc:  # noqa: BLE001 - praatio raises many kinds on malformed input
        raise FacelabError(f"cannot be read as a Praat TextGrid: {exc}", path=path) from None
    if PHONES not in tg.tierNames:
        raise FacelabError(f"has no {PHONES!r} tier (tiers: {', '.join(tg.tierNames) or 'none'})",
                           path=path, field=f"tier {PHONES!r}")
    phones = _intervals(tg.getTier(PHONES), PHONES, path)
    start = float(tg.minTimestamp)
    if phones and phones[0].start_s > start + _TOLERANCE_S:
        raise FacelabError(f"has a gap from {start:.3f} s to {phones[0].start_s:.3f} s", path=path,
                           field=f"tier {PHONES!r}")
    words = None
    if WORDS in tg.tierNames:
        words = tuple(iv for iv in _intervals(tg.getTier(WORDS), WORDS, path) if iv.label)
    alignment = Alignment(phones=tuple(phones), words=words, duration_s=float(tg.maxTimestamp))
    check_alignment(alignment, path=path, check_labels=check_labels)
    return alignment


def write_textgrid(alignment: Alignment, path: str | PathLike) -> None:
    """Write ``alignment`` as a long-format TextGrid (UTF-8), atomically; checked first."""
    check_alignment(alignment, path=path, check_labels=False)
    end = alignment.duration_s
    tg = praat_textgrid.Textgrid(minTimestamp=0.0, maxTimestamp=end)
    tg.addTier(IntervalTier(PHONES, [(iv.start_s, iv.end_s, iv.label) for iv in alignment.phones],
                            0.0, end))
    if alignment.words is not None:
        tg.addTier(IntervalTier(WORDS, [(iv.start_s, iv.end_s, iv.label) for iv in alignment.words],
                                0.0, end))
    with atomic_path(path) as tmp:
        tg.save(str(tmp), format="long_textgrid", includeBlankSpaces=True, reportingMode="error")
