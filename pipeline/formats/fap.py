"""MPEG-4 ASCII ``.fap`` files (FORMATS.md §8): writer and tolerant reader.

Consumes and produces :class:`~pipeline.formats.faps.FapSequence`. The writer emits the form that
Xface, Greta, visage and VREng all parse (MPEG4.md §5.6)::

    2.1 <name-without-spaces> <integer fps> <N>
    <68 mask values 0|1, FAP 1 first>
    <frame number> <one integer per masked FAP, ascending FAP order>
    ... one mask line and one values line per frame, frames 0 … N−1, final newline

The reader also accepts what those players write and names what it met in
:attr:`FapFileInfo.variant` (``"standard"`` for the form above, else ``+``-joined features):
``v2.0`` (values divided by 20, as VREng does), ``v2.2``, ``69-mask`` (Greta), ``spaced-name``,
``float-fps``, ``float-values``, ``tabs``, ``crlf``, ``trailing-space``, ``comments``
(``#`` lines), ``blank-lines``, ``frames-from-1``, ``high-level`` (FAP 1/2 present),
``no-final-newline``. A malformed file raises :class:`~pipeline.core.errors.FacelabError` naming
the file and the line.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import cast

import numpy as np
import numpy.typing as npt

from pipeline.core.atomic import atomic_write
from pipeline.core.errors import FacelabError
from pipeline.formats.faps import FAP_MAX, FAP_MIN, N_FAPS, FapSequence

VERSION = "2.1"
#: Versions the reader accepts, with the factor its values are divided by.
_VERSIONS = {"2.0": 20.0, "2.1": 1.0, "2.2": 1.0}
_N_VISEME, _N_EXPRESSION = 4, 6


@dataclass(frozen=True)
class FapFileInfo:
    """What a ``.fap`` header and body said.

    Attributes
    ----------
    version : header version (``"2.1"``).
    name : header name (may contain spaces in Greta files).
    fps : header frame rate, Hz.
    n_frames : number of frames.
    variant : ``"standard"`` or the ``+``-joined features met (module docstring).
    first_frame : the number of the first frame (0, or 1 in some VREng files).
    """
    version: str
    name: str
    fps: float
    n_frames: int
    variant: str
    first_frame: int = 0


# --- writer ------------------------------------------------------------------------------

def _clean_name(name: str) -> str:
    cleaned = re.sub(r"\s+", "_", name.strip())
    return cleaned or "facelab"


def fap_text(seq: FapSequence, *, name: str = "facelab", high_level: bool = False) -> str:
    """The ``.fap`` text of ``seq`` (see :func:`write_fap`)."""
    fps = float(seq.fps)
    if fps != round(fps):
        raise FacelabError(f"fps is {fps:g}; a .fap file needs a whole number of frames per "
                           f"second (resample first)", field="fps")
    mask = np.asarray(seq.mask, dtype=bool).copy()
    viseme = seq.viseme if high_level and seq.viseme is not None else None
    expression = seq.expression if high_level and seq.expression is not None else None
    mask[0], mask[1] = viseme is not None, expression is not None
    values = np.asarray(seq.values, dtype=float)
    present = np.isfinite(values) & mask
    present[:, :2] = mask[:2]
    ints = np.rint(np.clip(np.nan_to_num(values), FAP_MIN, FAP_MAX)).astype(np.int64)
    lines = [f"{VERSION} {_clean_name(name)} {int(round(fps))} {seq.n_frames}"]
    for k in range(seq.n_frames):
        lines.append(" ".join("1" if p else "0" for p in present[k]))
        parts = [str(k)]
        if viseme is not None:
            parts += [str(int(v)) for v in viseme[k]]
        if expression is not None:
            parts += [str(int(v)) for v in expression[k]]
        parts += [str(int(v)) for v in ints[k, 2:][present[k, 2:]]]
        lines.append(" ".join(parts))
    return "\n".join(lines) + "\n"


def write_fap(seq: FapSequence, path: str | PathLike, *, name: str | None = None,
              high_level: bool = False) -> Path:
    """Write ``seq`` as a ``.fap`` file every player reads (atomically).

    Parameters
    ----------
    seq : the FAPs; ``fps`` must be a whole number. Values are clipped to the FAPs' ranges
        and rounded to integers; a NaN sample is written as "not masked" in that frame.
    path : the file.
    name : header name; whitespace becomes ``_``; default the file's stem.
    high_level : also write FAP 1 / FAP 2 (4 and 6 integers) where ``seq`` has them — only
        Xface and visage read those, so the default leaves them out.

    Returns
    -------
    Path
    """
    path = Path(path)
    text = fap_text(seq, name=path.stem if name is None else name, high_level=high_level)
    with atomic_write(path, newline="") as handle:
        handle.write(text)
    return path


# --- reader ------------------------------------------------------------------------------

def _number(token: str, path: Path, line: int, what: str, features: set) -> float:
    try:
        return float(int(token))
    except ValueError:
        pass
    try:
        value = float(token)
    except ValueError:
        raise FacelabError(f"{what} {token!r} is not a number", path=path,
                           field=f"line {line}") from None
    if not np.isfinite(value):
        raise FacelabError(f"{what} {token!r} is not finite", path=path, field=f"line {line}")
    features.add("float-values")
    return value


def _lines(text: str, features: set) -> list[tuple[int, list[str]]]:
    """(line number, tokens) of the lines that carry data."""
    if "\r\n" in text:
        features.add("crlf")
    if text and not text.endswith("\n"):
        features.add("no-final-newline")
    out = []
    for number, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped:
            features.add("blank-lines")
            continue
        if stripped.startswith("#"):
            features.add("comments")
            continue
        if "\t" in raw:
            features.add("tabs")
        if raw.rstrip("\r\n") != raw.rstrip():
            features.add("trailing-space")
        out.append((number, stripped.split()))
    return out


def _header(number: int, tokens: list[str], path: Path, features: set):
    if len(tokens) < 4:
        raise FacelabError(f"header {' '.join(tokens)!r} has {len(tokens)} fields; expected "
                           f"'<version> <name> <fps> <frames>'", path=path, field=f"line {number}")
    version = tokens[0]
    key = next((v for v in _VERSIONS if _same_version(version, v)), None)
    if key is None:
        raise FacelabError(f"version {version!r} is not a FAP file version (2.0, 2.1 or 2.2)",
                           path=path, field=f"line {number}")
    if key != "2.1":
        features.add(f"v{key}")
    if len(tokens) > 4:
        features.add("spaced-name")
    try:
        fps = float(tokens[-2])
        n_frames = int(tokens[-1])
    except ValueError:
        raise FacelabError(f"header fps {tokens[-2]!r} and frame count {tokens[-1]!r} must be "
                           f"numbers", path=path, field=f"line {number}") from None
    if not (np.isfinite(fps) and fps > 0) or n_frames < 0:
        raise FacelabError(f"header fps {tokens[-2]} / frame count {tokens[-1]} out of range",
                           path=path, field=f"line {number}")
    if fps != int(fps):
        features.add("float-fps")
    return key, " ".join(tokens[1:-2]), fps, n_frames


def _same_version(token: str, version: str) -> bool:
    try:
        return abs(float(token) - float(version)) < 1e-6
    except ValueError:
        return False


def _mask(number: int, tokens: list[str], path: Path, features: set) -> np.ndarray:
    if len(tokens) == N_FAPS + 1:
        features.add("69-mask")
    elif len(tokens) != N_FAPS:
        raise FacelabError(f"mask line has {len(tokens)} values; expected {N_FAPS} (or 69)",
                           path=path, field=f"line {number}")
    if any(t not in ("0", "1") for t in tokens):
        bad = next(t for t in tokens if t not in ("0", "1"))
        raise FacelabError(f"mask value {bad!r} is not 0 or 1", path=path, field=f"line {number}")
    return np.array([t == "1" for t in tokens], dtype=bool)


def _frame(number: int, tokens: list[str], mask: np.ndarray, path: Path, features: set[str]
           ) -> tuple[int, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """Parse one values line: (frame number, viseme, expression, (68,) values)."""
    n_low = int(mask[2:].sum())
    n_high = _N_VISEME * mask[0] + _N_EXPRESSION * mask[1]
    expected = 1 + n_high + n_low
    if len(tokens) != expected:
        word = "short" if len(tokens) < expected else "long"
        raise FacelabError(f"{word} value line: {len(tokens)} values after the mask line "
                           f"(line {number - 1} or before) asked for {expected} (frame number + "
                           f"{n_high + n_low} values)", path=path, field=f"line {number}")
    frame = _number(tokens[0], path, number, "frame number", features)
    if frame != int(frame):
        raise FacelabError(f"frame number {tokens[0]!r} is not a whole number", path=path,
                           field=f"line {number}")
    numbers = [_number(t, path, number, "value", features) for t in tokens[1:]]
    at = 0
    viseme = expression = None
    if mask[0]:
        viseme, at = np.array(numbers[:_N_VISEME], dtype=np.int64), _N_VISEME
    if mask[1]:
        expression = np.array(numbers[at:at + _N_EXPRESSION], dtype=np.int64)
        at += _N_EXPRESSION
    values = np.full(N_FAPS + 1, np.nan)
    values[np.flatnonzero(mask[2:]) + 2] = numbers[at:]
    return int(frame), viseme, expression, values[:N_FAPS]


def read_fap(path: str | PathLike) -> tuple[FapSequence, FapFileInfo]:
    """Read a ``.fap`` file written by facelab, Xface, Greta, visage or VREng.

    Returns
    -------
    sequence : FapSequence
        values (N, 68) in FAP units (a version 2.0 file's values divided by 20); a FAP masked
        in some frames but not others is NaN where not masked; ``mask`` is True for FAPs
        present in any frame.
    info : FapFileInfo

    Raises
    ------
    FacelabError
        naming the line: a short or long value line, a bad mask line, frame numbers out of
        order or with a gap, a header whose frame count is not the number of frames.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FacelabError(f"cannot read: {exc.strerror}", path=path) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    features: set[str] = set()
    lines = _lines(text, features)
    if not lines:
        raise FacelabError("empty file: no header line", path=path, field="line 1")
    header_line = lines[0][0]
    version, name, fps, n_header = _header(*lines[0], path, features)
    body = lines[1:]
    if len(body) % 2:
        number, _ = body[-1]
        raise FacelabError("mask line without a values line after it", path=path,
                           field=f"line {number}")
    frames: list[int] = []
    rows: list[np.ndarray] = []
    visemes: list[np.ndarray | None] = []
    expressions: list[np.ndarray | None] = []
    masks: list[np.ndarray] = []
    for (m_line, m_tokens), (v_line, v_tokens) in zip(body[0::2], body[1::2]):
        mask = _mask(m_line, m_tokens, path, features)
        frame, vis, expr, values = _frame(v_line, v_tokens, mask, path, features)
        if frames and frame <= frames[-1]:
            raise FacelabError(f"frame numbers out of order: frame {frame} after frame "
                               f"{frames[-1]}", path=path, field=f"line {v_line}")
        if frames and frame != frames[-1] + 1:
            raise FacelabError(f"frame {frame} follows frame {frames[-1]}: frames must be "
                               f"consecutive", path=path, field=f"line {v_line}")
        if not frames and frame not in (0, 1):
            raise FacelabError(f"first frame is number {frame}; expected 0 (or 1)", path=path,
                               field=f"line {v_line}")
        frames.append(frame)
        rows.append(values)
        masks.append(mask[:N_FAPS])
        visemes.append(vis)
        expressions.append(expr)
    if len(frames) != n_header:
        raise FacelabError(f"header says {n_header} frames but the file has {len(frames)}",
                           path=path, field=f"line {header_line}")
    first = frames[0] if frames else 0
    if first == 1:
        features.add("frames-from-1")
    sequence = _sequence(rows, masks, visemes, expressions, fps, version, features)
    info = FapFileInfo(version=version, name=name, fps=fps, n_frames=len(frames),
                       variant="+".join(sorted(features)) or "standard", first_frame=first)
    return sequence, info


def _stack_high(items: list, width: int, features: set) -> np.ndarray | None:
    if all(i is None for i in items):
        return None
    features.add("high-level")
    return np.array([np.zeros(width, np.int64) if i is None else i for i in items])


def _sequence(rows, masks, visemes, expressions, fps, version, features) -> FapSequence:
    n = len(rows)
    values = np.array(rows).reshape(n, N_FAPS) / _VERSIONS[version]
    frame_masks = np.array(masks, dtype=bool).reshape(n, N_FAPS)
    # reducing axis 0 of an (n, 68) array gives a (68,) array, never a scalar
    mask = cast(npt.NDArray[np.bool_], frame_masks.any(axis=0))
    values[:, ~mask] = 0.0
    values[:, :2] = 0.0
    viseme = _stack_high(visemes, _N_VISEME, features)
    expression = _stack_high(expressions, _N_EXPRESSION, features)
    return FapSequence(fps=float(fps), values=values, mask=mask, viseme=viseme,
                       expression=expression)
