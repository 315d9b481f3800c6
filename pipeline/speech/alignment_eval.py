"""Alignment evaluation: phone-boundary accuracy of alignments against the truth.

Consumes two :class:`~pipeline.formats.textgrid.Alignment` objects (:func:`boundary_errors`)
or two folders of TextGrids with the same relative paths (:func:`evaluate_alignments`, e.g. a
corpus's truth and the output of :func:`pipeline.speech.alignment.align_corpus`); produces signed
boundary errors in seconds and their summary, an :class:`AlignEval` (fractions within 10, 20
and 40 ms, median and mean absolute error in ms), overall or per boundary class
(:func:`boundary_class`, :func:`summarize_by_class`).
"""
from __future__ import annotations

import difflib
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import PAUSES, VOWELS
from pipeline.formats.textgrid import Alignment, read_textgrid

#: Stops and affricates of tr29 (a closure, then a release burst).
STOPS = frozenset({"p", "b", "t", "d", "k", "g", "c", "C1"})
#: Fricatives of tr29 (frication noise; ``h`` included).
FRICATIVES = frozenset({"f", "v", "s", "z", "S1", "j", "h"})
#: Nasals, liquids and the glide ``y``: voiced, formant-like, hard to tell from a vowel.
SONORANTS = frozenset({"m", "n", "l", "r", "y"})
#: The boundary classes of :func:`boundary_class`, in the order they are tried.
BOUNDARY_CLASSES: tuple[str, ...] = ("pause", "stop closure", "stop release", "fricative",
                                     "vowel-sonorant", "other")


def matched_boundaries(truth: Alignment, hypothesis: Alignment):
    """Yield ``(i, j)``: the boundary after truth phone i is the one after hypothesis phone j.

    The two label sequences are matched (difflib, longest matching blocks); a boundary counts
    when the phones on both sides of it are matched, consecutively, in both sequences.
    """
    a = [iv.label for iv in truth.phones]
    b = [iv.label for iv in hypothesis.phones]
    matcher = difflib.SequenceMatcher(a=a, b=b, autojunk=False)
    for block in matcher.get_matching_blocks():
        for k in range(block.size - 1):
            yield block.a + k, block.b + k


def boundary_errors(truth: Alignment, hypothesis: Alignment) -> tuple[np.ndarray, int]:
    """Signed boundary errors (hypothesis − truth, seconds) between matched phones
    (:func:`matched_boundaries`).

    Returns
    -------
    errors_s : (K,) one per counted boundary.
    n_truth : the number of boundaries in ``truth`` (``len(truth.phones) - 1``).
    """
    errors = [hypothesis.phones[j].end_s - truth.phones[i].end_s
              for i, j in matched_boundaries(truth, hypothesis)]
    return np.asarray(errors, dtype=float), max(len(truth.phones) - 1, 0)


def boundary_class(left: str, right: str) -> str:
    """The class of the boundary between tr29 phones ``left`` and ``right``.

    The first that applies of :data:`BOUNDARY_CLASSES`:

    - ``pause``: either side is ``sil`` or ``sp`` (the utterance's ends and its pauses);
    - ``stop closure``: into a stop or affricate (where the closure's silence starts);
    - ``stop release``: out of a stop or affricate (its burst into the next phone);
    - ``fricative``: into or out of a fricative (where frication noise starts or stops);
    - ``vowel-sonorant``: a vowel and a nasal, liquid or ``y``, either way round (the smooth
      transitions where espeak-ng's events lag the sound: docs/alignment.md);
    - ``other``: the rest (two sonorants, two vowels, ``ğ``).
    """
    pair = {left, right}
    if pair & PAUSES:
        return "pause"
    if right in STOPS:
        return "stop closure"
    if left in STOPS:
        return "stop release"
    if pair & FRICATIVES:
        return "fricative"
    if (left in VOWELS and right in SONORANTS) or (left in SONORANTS and right in VOWELS):
        return "vowel-sonorant"
    return "other"


def classified_boundary_errors(truth: Alignment,
                               hypothesis: Alignment) -> tuple[np.ndarray, tuple[str, ...]]:
    """Signed boundary errors (s) as :func:`boundary_errors` gives them, with the
    :func:`boundary_class` of each (from the truth's labels on its two sides)."""
    pairs = list(matched_boundaries(truth, hypothesis))
    errors = np.asarray([hypothesis.phones[j].end_s - truth.phones[i].end_s for i, j in pairs],
                        dtype=float)
    classes = tuple(boundary_class(truth.phones[i].label, truth.phones[i + 1].label)
                    for i, _ in pairs)
    return errors, classes


def summarize_by_class(errors_s: np.ndarray, classes: Sequence[str]) -> dict[str, AlignEval]:
    """An :class:`AlignEval` of the errors of every class of :data:`BOUNDARY_CLASSES` that
    occurs in ``classes`` (one class per error), in that order."""
    errors_s = np.asarray(errors_s, dtype=float)
    if errors_s.shape != (len(classes),):
        raise FacelabError(f"has {errors_s.size} errors for {len(classes)} classes",
                           field="classes")
    labels = np.asarray(classes, dtype=object)
    return {c: summarize_errors(errors_s[labels == c]) for c in BOUNDARY_CLASSES
            if np.any(labels == c)}


@dataclass(frozen=True)
class AlignEval:
    """Boundary accuracy of a folder of alignments against the truth.

    Attributes
    ----------
    n_files : utterances compared; missing : truth files without an output (relative paths).
    n_boundaries : boundaries counted (between matched phones); n_truth_boundaries : all of them.
    within_10ms, within_20ms, within_40ms : fraction of counted boundaries with |error| ≤ the bound.
    median_abs_ms, mean_abs_ms : of |error|; mean_signed_ms : hypothesis later than truth > 0.
    """
    n_files: int
    missing: tuple[str, ...]
    n_boundaries: int
    n_truth_boundaries: int
    within_10ms: float
    within_20ms: float
    within_40ms: float
    median_abs_ms: float
    mean_abs_ms: float
    mean_signed_ms: float

    def table(self) -> str:
        """A small printable table."""
        rows = [("utterances", f"{self.n_files}"),
                ("boundaries counted", f"{self.n_boundaries} of {self.n_truth_boundaries}"),
                ("within 10 ms", f"{100 * self.within_10ms:.1f} %"),
                ("within 20 ms", f"{100 * self.within_20ms:.1f} %"),
                ("within 40 ms", f"{100 * self.within_40ms:.1f} %"),
                ("median |error|", f"{self.median_abs_ms:.1f} ms"),
                ("mean |error|", f"{self.mean_abs_ms:.1f} ms"),
                ("mean error (late > 0)", f"{self.mean_signed_ms:+.1f} ms")]
        if self.missing:
            rows.append(("missing outputs", f"{len(self.missing)}: {', '.join(self.missing[:5])}"))
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def summarize_errors(errors_s: np.ndarray, *, n_files: int = 1, n_truth: int | None = None,
                     missing: Sequence[str] = ()) -> AlignEval:
    """An :class:`AlignEval` from signed boundary errors in seconds."""
    e = np.abs(np.asarray(errors_s, dtype=float))
    frac = (lambda bound: float(np.mean(e <= bound + 1e-9))) if e.size else (lambda bound: float("nan"))
    stat = (lambda f: float(1000 * f(e))) if e.size else (lambda f: float("nan"))
    return AlignEval(n_files=n_files, missing=tuple(missing), n_boundaries=int(e.size),
                     n_truth_boundaries=int(e.size if n_truth is None else n_truth),
                     within_10ms=frac(0.010), within_20ms=frac(0.020), within_40ms=frac(0.040),
                     median_abs_ms=stat(np.median), mean_abs_ms=stat(np.mean),
                     mean_signed_ms=float(1000 * np.mean(errors_s)) if e.size else float("nan"))


def evaluate_alignments(truth_dir: str | PathLike, out_dir: str | PathLike, *,
                        exclude: Collection[str] = ()) -> AlignEval:
    """Compare every ``*.TextGrid`` under ``truth_dir`` with the same relative path in ``out_dir``.

    ``exclude``: utterances to leave out, as relative paths without the suffix
    (``SPEAKER/UID``), e.g. those a boundary calibration was learned from.

    Raises
    ------
    FacelabError
        A folder that does not exist, no truth TextGrid, or no output for any of them.
    """
    truth_dir, out_dir = Path(truth_dir), Path(out_dir)
    for folder in (truth_dir, out_dir):
        if not folder.is_dir():
            raise FacelabError("is not a folder", path=folder)
    truths = sorted(truth_dir.rglob("*.TextGrid"))
    if not truths:
        raise FacelabError("holds no .TextGrid files", path=truth_dir)
    left_out = set(exclude)
    truths = [p for p in truths if p.relative_to(truth_dir).with_suffix("").as_posix() not in left_out]
    if not truths:
        raise FacelabError("has no TextGrid left once the excluded utterances are left out",
                           path=truth_dir)
    errors, n_truth, n_files, missing = [], 0, 0, []
    for path in truths:
        rel = path.relative_to(truth_dir)
        hyp = out_dir / rel
        if not hyp.is_file():
            missing.append(str(rel))
            continue
        e, n = boundary_errors(read_textgrid(path), read_textgrid(hyp))
        errors.append(e)
        n_truth += n
        n_files += 1
    if not n_files:
        raise FacelabError(f"has none of the {len(truths)} TextGrids of {truth_dir} "
                           f"(expected the same relative paths, e.g. {truths[0].relative_to(truth_dir)})",
                           path=out_dir)
    return summarize_errors(np.concatenate(errors), n_files=n_files, n_truth=n_truth, missing=missing)
