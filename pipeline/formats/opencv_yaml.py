"""A safe reader of OpenCV FileStorage YAML (the subset ``cv2.FileStorage`` writes).

``cv2.FileStorage`` corrupts the heap on a matrix whose ``rows``/``cols`` disagree with its data
and raises ``SystemError`` on empty, truncated or binary files, so facelab reads these files
itself (issue #16) and keeps OpenCV for writing them. What is read:

- an optional ``%YAML:1.0`` / ``%YAML 1.2`` directive and ``---``;
- a top-level block mapping ``key: value`` (keys at column 0, each at most once);
- values: plain, ``"double"`` or ``'single'``-quoted scalars; flow sequences and mappings
  (``[ … ]``, ``{ … }``, over several lines); nested block mappings and sequences (read as
  :class:`Nested`: facelab's keys never hold one); and ``!!opencv-matrix`` (``rows``, ``cols``,
  ``dt``, ``data``) or ``!!opencv-nd-matrix`` (``sizes``, ``dt``, ``data``) as block or flow
  mappings, returned as numpy arrays.

Every size is checked before anything is allocated: the file is at most :data:`MAX_BYTES`, a
matrix at most :data:`MAX_ELEMENTS` elements, and ``rows × cols × channels`` must equal the
number of values in ``data``. Consumes the bytes of a file; produces ``{key: value}`` or raises
:class:`~pipeline.core.errors.FacelabError` naming the file, the key and the line.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError

#: Largest file read, bytes (a calibration file is about 2 KB).
MAX_BYTES = 1 << 20
#: Largest matrix read, elements.
MAX_ELEMENTS = 1 << 16
_MAX_DEPTH = 16
_MATRIX_TAGS = {"!!opencv-matrix": "matrix", "!<tag:yaml.org,2002:opencv-matrix>": "matrix",
                "!!opencv-nd-matrix": "nd-matrix", "!<tag:yaml.org,2002:opencv-nd-matrix>": "nd-matrix"}
#: Value ranges of OpenCV's integer depths (u c w s i); f d h are floating point.
_INT_RANGES = {"u": (0, 255), "c": (-128, 127), "w": (0, 65535), "s": (-32768, 32767),
               "i": (-2 ** 31, 2 ** 31 - 1)}
_FLOAT_DEPTHS = {"f": np.float32, "h": np.float16}
_KEY_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_\-]*|\"[^\"]*\"|'[^']*')\s*:(?:\s+(.*))?$")
_INT_RE = re.compile(r"^[-+]?(?:0|[1-9][0-9]*)$")
_HEX_RE = re.compile(r"^[-+]?0[xX][0-9a-fA-F]+$")
_REAL_RE = re.compile(r"^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$")
_SPECIAL_REALS = {".nan": math.nan, ".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf}


@dataclass(frozen=True)
class Nested:
    """A block mapping or sequence under a key (kept as its raw lines; facelab reads none)."""
    lines: tuple[str, ...]


class _Fail(Exception):
    """A parse error inside one value; becomes a FacelabError naming the key and line."""


def read_opencv_yaml(path: str | PathLike) -> dict[str, object]:
    """Read a FileStorage YAML file into ``{key: value}`` (see the module docstring).

    Values are ``int``, ``float``, ``str``, lists and dicts of them (flow collections),
    :class:`Nested`, or (rows, cols) / (rows, cols, channels) numpy arrays for matrices.

    Raises
    ------
    FacelabError
        The file is missing, larger than :data:`MAX_BYTES`, not UTF-8, not this YAML, or holds
        a matrix whose sizes disagree with its data.
    """
    path = Path(path)
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_BYTES + 1)
    except OSError as exc:
        raise FacelabError(f"cannot be read ({exc.strerror or exc})", path=path) from None
    if len(data) > MAX_BYTES:
        raise FacelabError(f"is larger than {MAX_BYTES // 1024} KB; not a calibration file", path=path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FacelabError(f"is not OpenCV FileStorage YAML (not UTF-8 text at byte {exc.start})",
                           path=path) from None
    if "\x00" in text:
        raise FacelabError("is not OpenCV FileStorage YAML (it holds NUL bytes)", path=path)
    return _document(text.splitlines(), path)


def _document(lines: list[str], path: Path) -> dict[str, object]:
    start = 0
    while start < len(lines) and (_blank(lines[start]) or lines[start].startswith("%")):
        start += 1
    if start < len(lines) and lines[start].rstrip() in ("---", "--- !!map"):
        start += 1
    result: dict[str, object] = {}
    first_line: dict[str, int] = {}
    i = start
    while i < len(lines):
        line = lines[i]
        if _blank(line):
            i += 1
            continue
        if line.rstrip() == "...":
            break
        if line[0] in " \t":
            raise FacelabError("is not OpenCV FileStorage YAML: an indented line where a key was "
                               "expected", path=path, field=f"line {i + 1}")
        match = _KEY_RE.match(line.rstrip())
        if match is None:
            raise FacelabError(f"is not OpenCV FileStorage YAML: expected 'key: value', found "
                               f"{line[:60]!r}", path=path, field=f"line {i + 1}")
        key = match.group(1).strip("\"'")
        if key in first_line:
            raise FacelabError(f"is given twice (lines {first_line[key]} and {i + 1})", path=path,
                               field=key)
        first_line[key] = i + 1
        j = i + 1
        while j < len(lines) and (_blank(lines[j]) or lines[j][0] in " \t"):
            j += 1
        try:
            result[key] = _value(_strip_comment(match.group(2) or ""), lines[i + 1:j])
        except _Fail as exc:
            raise FacelabError(f"{exc} (line {i + 1})", path=path, field=key) from None
        i = j
    if not result:
        raise FacelabError("holds no keys; expected OpenCV FileStorage YAML", path=path)
    return result


def _blank(line: str) -> bool:
    stripped = line.strip()
    return not stripped or stripped.startswith("#")


def _strip_comment(text: str) -> str:
    """``text`` without a trailing ``# comment`` (outside quotes)."""
    quote = ""
    for k, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#" and (k == 0 or text[k - 1] in " \t"):
            return text[:k].rstrip()
    return text.strip()


def _value(rest: str, block: list[str]) -> object:
    body = [_strip_comment(line) for line in block if not _blank(line)]
    tag = ""
    if rest.startswith("!"):
        tag, _, rest = rest.partition(" ")
        rest = rest.strip()
        if tag not in _MATRIX_TAGS:
            raise _Fail(f"has the tag {tag!r}; only !!opencv-matrix and !!opencv-nd-matrix are read")
    if tag:
        if rest.startswith("{"):
            content = _flow(" ".join([rest, *body]))
        elif rest:
            raise _Fail(f"{tag} must be followed by a mapping, not {rest[:40]!r}")
        else:
            content = _block_mapping(block)
        if not isinstance(content, dict):
            raise _Fail(f"{tag} must be a mapping")
        return _matrix(content, _MATRIX_TAGS[tag])
    if not rest:
        return Nested(tuple(block))
    if rest[0] in "[{":
        return _flow(" ".join([rest, *body]))
    if body:
        raise _Fail("a scalar continues on the next line; facelab reads one-line scalars only")
    return _scalar(rest)


def _block_mapping(block: list[str]) -> dict[str, object]:
    """The indented ``key: value`` lines of a matrix; deeper lines continue the value above."""
    lines = [line for line in block if not _blank(line)]
    if not lines:
        raise _Fail("the matrix has no rows, cols, dt and data")
    indent = len(lines[0]) - len(lines[0].lstrip())
    out: dict[str, object] = {}
    k = 0
    while k < len(lines):
        line = lines[k]
        if len(line) - len(line.lstrip()) != indent:
            raise _Fail(f"the matrix's keys are not aligned: {line.strip()[:40]!r}")
        match = _KEY_RE.match(line.strip())
        if match is None:
            raise _Fail(f"expected 'key: value' in the matrix, found {line.strip()[:40]!r}")
        more = k + 1
        while more < len(lines) and len(lines[more]) - len(lines[more].lstrip()) > indent:
            more += 1
        key = match.group(1).strip("\"'")
        if key in out:
            raise _Fail(f"the matrix gives {key!r} twice")
        text = " ".join([_strip_comment(match.group(2) or ""), *(_strip_comment(x) for x in lines[k + 1:more])])
        out[key] = _flow(text) if text.lstrip()[:1] in ("[", "{") else _scalar(text.strip())
        k = more
    return out


def _matrix(content: dict[str, object], kind: str) -> np.ndarray:
    if kind == "matrix":
        rows, cols = (_size(content, key) for key in ("rows", "cols"))
        shape = [rows, cols]
    else:
        sizes = content.get("sizes")
        if not isinstance(sizes, list) or not 1 <= len(sizes) <= 2 \
                or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s for s in sizes):
            raise _Fail(f"sizes is {sizes!r}; expected a list of one or two sizes ≥ 0")
        shape = [int(s) for s in sizes] + ([1] if len(sizes) == 1 else [])
    dt = content.get("dt")
    match = re.fullmatch(r"([1-4]?)([ucwsifdh])", dt) if isinstance(dt, str) else None
    if match is None:
        raise _Fail(f"dt is {dt!r}; expected one of u c w s i f d h, optionally after a channel count 1–4")
    channels = int(match.group(1) or 1)
    count = shape[0] * shape[1] * channels
    if count > MAX_ELEMENTS:
        raise _Fail(f"declares {shape[0]}×{shape[1]}×{channels} elements; at most {MAX_ELEMENTS} are read")
    data = content.get("data", [])
    if not isinstance(data, list):
        raise _Fail(f"data is {data!r}; expected a list of numbers")
    if len(data) != count:
        raise _Fail(f"declares {shape[0]}×{shape[1]}" + (f"×{channels}" if channels > 1 else "")
                    + f" = {count} values but data holds {len(data)}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data):
        bad = next(v for v in data if not isinstance(v, (int, float)) or isinstance(v, bool))
        raise _Fail(f"data holds {bad!r}; expected numbers")
    values = np.array(data, dtype=np.float64)
    if match.group(2) in _INT_RANGES:
        low, high = _INT_RANGES[match.group(2)]
        if not np.all((values >= low) & (values <= high) & (values == np.round(values))):
            raise _Fail(f"data holds values outside dt {dt!r}")
    elif match.group(2) in _FLOAT_DEPTHS:               # the values OpenCV stores, widened
        with np.errstate(over="ignore"):
            values = values.astype(_FLOAT_DEPTHS[match.group(2)]).astype(np.float64)
    return values.reshape(shape + ([channels] if channels > 1 else []))


def _size(content: dict[str, object], key: str) -> int:
    value = content.get(key)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise _Fail(f"{key} is {value!r}; expected an integer ≥ 0")
    return value


def _scalar(text: str) -> object:
    """An int, a float or a string, resolved as OpenCV does."""
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "\"'":
        return _unquote(text)
    if text[:1] in "\"'":
        raise _Fail(f"unterminated quoted string {text[:40]!r}")
    if _INT_RE.match(text) or _HEX_RE.match(text):
        if len(text) > 40:
            raise _Fail(f"the integer {text[:40]}… is too long")
        return int(text, 0) if _HEX_RE.match(text) else int(text)
    if _REAL_RE.match(text) and any(c.isdigit() for c in text):
        if len(text) > 400:
            raise _Fail(f"the number {text[:40]}… is too long")
        return float(text)
    if text.lower() in _SPECIAL_REALS:
        return _SPECIAL_REALS[text.lower()]
    return text


def _unquote(text: str) -> str:
    inner = text[1:-1]
    if text[0] == "'":
        return inner.replace("''", "'")
    escapes = {"n": "\n", "t": "\t", "\\": "\\", '"': '"', "r": "\r", "0": "\0"}
    return re.sub(r"\\(.)", lambda m: escapes.get(m.group(1), m.group(1)), inner)


def _flow(text: str) -> object:
    value, at = _flow_value(text, 0, 0)
    if text[at:].strip():
        raise _Fail(f"unexpected text after a flow collection: {text[at:].strip()[:40]!r}")
    return value


def _flow_value(text: str, at: int, depth: int) -> tuple[object, int]:
    """Parse one flow value of ``text`` from ``at``; return it and the index after it."""
    if depth > _MAX_DEPTH:
        raise _Fail(f"flow collections nested deeper than {_MAX_DEPTH}")
    at = _skip_space(text, at)
    if at >= len(text):
        raise _Fail("a flow collection ends early (missing ] or })")
    opener = text[at]
    if opener not in "[{":
        return _flow_scalar(text, at)
    closer = "]" if opener == "[" else "}"
    items: list[object] = []
    mapping: dict[str, object] = {}
    at += 1
    while True:
        at = _skip_space(text, at)
        if at < len(text) and text[at] == closer:
            return (items if opener == "[" else mapping), at + 1
        if opener == "{":
            key, at = _flow_scalar(text, at, key=True)
            at = _skip_space(text, at)
            if at >= len(text) or text[at] != ":":
                raise _Fail(f"expected ':' after {key!r} in a flow mapping")
            value, at = _flow_value(text, at + 1, depth + 1)
            mapping[str(key)] = value
        else:
            value, at = _flow_value(text, at, depth + 1)
            items.append(value)
        at = _skip_space(text, at)
        if at < len(text) and text[at] == ",":
            at += 1
        elif at >= len(text) or text[at] != closer:
            raise _Fail(f"expected ',' or {closer!r} in a flow collection, found "
                        f"{text[at:at + 20]!r}" if at < len(text) else "a flow collection is not closed")


def _flow_scalar(text: str, at: int, *, key: bool = False) -> tuple[object, int]:
    if at < len(text) and text[at] in "\"'":
        quote = text[at]
        end = at + 1
        while end < len(text):
            if text[end] == "\\" and quote == '"':
                end += 2
                continue
            if text[end] == quote:
                if quote == "'" and text[end + 1:end + 2] == "'":
                    end += 2
                    continue
                return _unquote(text[at:end + 1]), end + 1
            end += 1
        raise _Fail("an unterminated quoted string in a flow collection")
    stops = ",]}:" if key else ",]}"
    end = at
    while end < len(text) and text[end] not in stops:
        end += 1
    token = text[at:end].strip()
    if not token:
        raise _Fail(f"an empty value in a flow collection near {text[max(0, at - 10):at + 10]!r}")
    return (token if key else _scalar(token)), end


def _skip_space(text: str, at: int) -> int:
    while at < len(text) and text[at] in " \t\r\n":
        at += 1
    return at
