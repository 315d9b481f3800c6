"""Boundary calibration: learn the labelling convention of hand-labelled utterances.

A flat-start aligner (:mod:`pipeline.speech.hmm`) puts every boundary where its models' likelihoods
change, which is not always where the people (or the speech engine) who labelled a corpus put
it: where a vowel starts after a nasal, whether a stop's closure at the start of an utterance
belongs to the stop, how much of a final vowel's fade is still the vowel. Those differences are
systematic for each kind of boundary, so a few labelled utterances measure them. This is the
post-correction step of HMM segmentation (Toledano et al. 2003, "Automatic phonetic
segmentation", IEEE TSAP 11(6); Matoušek et al. 2003): for every boundary, the signed offset
between the aligner and the labels, estimated per boundary kind, is subtracted.

Consumes pairs of (labelled, automatic) :class:`~pipeline.formats.textgrid.Alignment` of the
same utterances (the automatic ones made without calibration); produces a
:class:`BoundaryCalibration`, json-able (it is stored in the aligner's model file,
:func:`pipeline.speech.hmm.save_hmm`), that :func:`apply_calibration` uses on new alignments.

Estimation: boundaries are matched by :func:`pipeline.speech.alignment_eval.matched_boundaries`, as
the evaluation matches them. Each boundary has keys from general to specific: its position and the manner classes on
both sides (``START sil>STOP``, ``NAS>V``, ``END V>sil``), then the left phone with the right
class (``m>V``), then both phones (``m>a``). The offset of a key is its parent's plus the
median of the errors left after the parent's offset, shrunk toward the parent by n / (n +
``SHRINK``) (n boundaries of the key); a key seen fewer than ``MIN_COUNT`` times is not kept,
so rare boundaries take their parent's offset. Offsets are clipped to ±``MAX_SHIFT_S``.

Application: every boundary of an alignment moves by minus the offset of its most specific
known key, in time order, each phone keeping at least ``MIN_PHONE_S``.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.common import check_format, format_string
from pipeline.formats.phoneset import SHORT_PAUSE, SILENCE, VOWELS
from pipeline.formats.textgrid import Alignment, Interval
from pipeline.speech.alignment_eval import matched_boundaries

#: The kind of the calibration object: ``format = "facelab-boundary-calibration/1"``.
KIND = "boundary-calibration"
SHRINK = 5.0
MIN_COUNT = 3
MAX_SHIFT_S = 0.040
MIN_PHONE_S = 0.010

#: Manner classes of the tr29 phones (and the pauses), the most general boundary keys.
MANNER: dict[str, str] = {
    **{v: "V" for v in VOWELS},
    **{c: "STOP" for c in ("p", "b", "t", "d", "k", "g", "c", "C1")},
    **{c: "FRIC" for c in ("f", "v", "s", "z", "S1", "j", "h")},
    "m": "NAS", "n": "NAS", "l": "LIQ", "r": "LIQ", "y": "GLI", "G1": "G1",
    SILENCE: SILENCE, SHORT_PAUSE: SHORT_PAUSE,
}



def boundary_keys(left: str, right: str, *, first: bool, last: bool) -> tuple[str, str, str]:
    """The keys of the boundary between phones ``left`` and ``right``, general to specific.

    ``first``: the boundary ends the utterance's first interval; ``last``: it starts its last.
    """
    where = "START " if first else "END " if last else ""
    lc, rc = MANNER.get(left, left), MANNER.get(right, right)
    return (f"{where}{lc}>{rc}", f"{where}{left}>{rc}", f"{where}{left}>{right}")


@dataclass(frozen=True)
class BoundaryCalibration:
    """Signed boundary offsets (automatic − labelled, seconds) by boundary key.

    Attributes
    ----------
    offsets : key → offset (s) to subtract from boundaries of that key.
    counts : key → labelled boundaries it was estimated from.
    utterances : names of the labelled utterances it was learned from (``SPEAKER/UID``), so an
        evaluation can leave them out.
    n_boundaries : matched boundaries used.
    """
    offsets: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    utterances: tuple[str, ...] = ()
    n_boundaries: int = 0

    def __bool__(self) -> bool:
        return bool(self.offsets)

    def offset(self, left: str, right: str, *, first: bool, last: bool) -> float:
        """Offset (s) of the most specific known key of this boundary; 0 when none is known."""
        for key in reversed(boundary_keys(left, right, first=first, last=last)):
            if key in self.offsets:
                return float(self.offsets[key])
        return 0.0

    def to_json(self) -> dict:
        return {"format": format_string(KIND), "n_boundaries": self.n_boundaries,
                "utterances": list(self.utterances),
                "offsets_ms": {k: round(1000 * v, 3) for k, v in sorted(self.offsets.items())},
                "counts": {k: int(v) for k, v in sorted(self.counts.items())}}

    @classmethod
    def from_json(cls, data: dict | None, *, where: str = "calibration") -> BoundaryCalibration:
        """Read :meth:`to_json`'s dict (None or {}: no calibration).

        Raises
        ------
        FacelabError
            Not an object, another kind or a newer major version, or offsets that are not
            numbers.
        """
        if not data:
            return cls()
        if not isinstance(data, dict):
            raise FacelabError(f"is a {type(data).__name__}; expected an object with format = "
                               f"{format_string(KIND)!r}", field=where)
        try:
            check_format(data.get("format"), KIND, path=None)
        except FacelabError as exc:
            raise FacelabError(exc.message, field=f"{where}.format") from None
        try:
            offsets = {str(k): float(v) / 1000.0 for k, v in dict(data.get("offsets_ms", {})).items()}
            counts = {str(k): int(v) for k, v in dict(data.get("counts", {})).items()}
        except (TypeError, ValueError) as exc:
            raise FacelabError(f"has an offset or count that is not a number ({exc})",
                               field=f"{where}.offsets_ms") from None
        if not all(np.isfinite(v) for v in offsets.values()):
            raise FacelabError("has an offset that is not finite", field=f"{where}.offsets_ms")
        return cls(offsets=offsets, counts=counts,
                   utterances=tuple(str(u) for u in data.get("utterances", ())),
                   n_boundaries=int(data.get("n_boundaries", 0)))


#: The delay (s) of espeak-ng's vowel events after a nasal, liquid or glide: the middle of the
#: 10-20 ms documented in :mod:`pipeline.speech.espeak` and docs/alignment.md.
ESPEAK_VOWEL_EVENT_DELAY_S = 0.015


def espeak_convention() -> BoundaryCalibration:
    """The labelling convention of the demo lab's speech engine, known without labelled data.

    libespeak-ng sends a vowel's phoneme event only after the vowel's start frames when it
    follows a liquid or nasal (``synthesize.c``, ``Generate``), so its phone timings start
    such a vowel :data:`ESPEAK_VOWEL_EVENT_DELAY_S` after its sound starts, where an acoustic
    aligner puts it. This calibration (offset −15 ms for ``NAS>V``, ``LIQ>V``, ``GLI>V``,
    the glide ``y`` being a sonorant too) moves those boundaries to the engine's convention.
    It is for speech from that engine (the demo lab); never for recorded speech, whose
    labellers put a vowel's start at its sound.
    """
    keys = ("NAS>V", "LIQ>V", "GLI>V")
    return BoundaryCalibration(offsets={k: -ESPEAK_VOWEL_EVENT_DELAY_S for k in keys},
                               counts=dict.fromkeys(keys, 0))


def learn_calibration(pairs: Iterable[tuple[str, Alignment, Alignment]], *,
                      shrink: float = SHRINK, min_count: int = MIN_COUNT,
                      max_shift_s: float = MAX_SHIFT_S) -> BoundaryCalibration:
    """Estimate the offsets from ``(name, labelled, automatic)`` alignments of the same audio.

    The automatic alignments must be made *without* calibration. See the module docstring for
    the estimator.

    Raises
    ------
    FacelabError
        No boundary of any pair could be matched.
    """
    rows, names = [], []
    for name, labelled, automatic in pairs:
        names.append(str(name))
        n = len(labelled.phones)
        for i, j in matched_boundaries(labelled, automatic):
            keys = boundary_keys(labelled.phones[i].label, labelled.phones[i + 1].label,
                                 first=i == 0, last=i + 1 == n - 1)
            rows.append((keys, automatic.phones[j].end_s - labelled.phones[i].end_s))
    if not rows:
        raise FacelabError("no boundary of the labelled utterances matches the aligner's phones",
                           field="labelled")
    errors = np.array([e for _, e in rows])
    offsets, counts = {}, {}
    parent_of = np.zeros(len(rows))                       # offset of each row's parent key
    for level in range(3):
        groups: dict[str, list[int]] = {}
        for r, (keys, _) in enumerate(rows):
            groups.setdefault(keys[level], []).append(r)
        next_parent = parent_of.copy()
        for key, members in groups.items():
            n = len(members)
            if n < min_count or key in offsets:      # rare, or the same key as the level above
                continue
            idx = np.array(members)
            base = parent_of[idx[0]]
            value = base + float(np.median(errors[idx] - base)) * n / (n + shrink)
            value = float(np.clip(value, -max_shift_s, max_shift_s))
            offsets[key], counts[key] = value, n
            next_parent[idx] = value
        parent_of = next_parent
    return BoundaryCalibration(offsets=offsets, counts=counts, utterances=tuple(names),
                               n_boundaries=len(rows))


def apply_calibration(phones: Sequence[Interval], calibration: BoundaryCalibration, *,
                      min_phone_s: float = MIN_PHONE_S) -> list[Interval]:
    """Move every inner boundary of a phone tier by minus its calibrated offset.

    The first start and last end stay; boundaries are moved in time order and each phone keeps
    at least ``min_phone_s`` (a boundary that cannot move that far stops short).
    """
    phones = list(phones)
    if not calibration or len(phones) < 2:
        return phones
    n = len(phones)
    for k in range(n - 1):
        left, right = phones[k], phones[k + 1]
        target = left.end_s - calibration.offset(left.label, right.label,
                                                 first=k == 0, last=k + 1 == n - 1)
        lo = left.start_s + min_phone_s
        hi = right.end_s - min_phone_s
        if lo > hi:
            continue
        b = float(min(max(target, lo), hi))
        phones[k] = Interval(left.start_s, b, left.label)
        phones[k + 1] = Interval(b, right.end_s, right.label)
    return phones
