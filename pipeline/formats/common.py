"""What every interchange format shares (FORMATS.md, "Conventions everywhere").

- the ``format = "facelab-<kind>/<major>"`` string every top-level file carries, and the rule
  that a reader refuses another kind or a higher major version;
- loading a TOML file with a clear message for a missing file or a syntax error;
- typed access to a key of a table, with a message that names the file, the key and the bad value;
- the audio check that recordings and corpora share (readable, not empty, mono);
- reading a UTF-8 CSV file with an exact header (rows with their line numbers), and writing one.

Consumes file paths and parsed tables; produces plain values or raises :class:`FacelabError`.
"""
from __future__ import annotations

import csv
import io
import math
import re
import tomllib
from os import PathLike
from pathlib import Path
from typing import Any

import soundfile

from pipeline.core.errors import FacelabError

#: The major version of every format this build reads and writes.
FORMAT_MAJOR = 1

_FORMAT_RE = re.compile(r"^facelab-([a-z0-9_-]+)/(\d+)(?:\.(\d+))?$")


def format_string(kind: str) -> str:
    """The format string facelab writes for ``kind``: ``"facelab-<kind>/1"``."""
    return f"facelab-{kind}/{FORMAT_MAJOR}"


def parse_format(value: Any) -> tuple[str, int] | None:
    """Split ``"facelab-<kind>/<major>[.<minor>]"`` into ``(kind, major)``; None if it is not one."""
    if not isinstance(value, str):
        return None
    match = _FORMAT_RE.match(value.strip())
    if match is None:
        return None
    return match.group(1), int(match.group(2))


def check_format(value: Any, kind: str, *, path: str | PathLike | None) -> None:
    """Refuse a missing or malformed format string, another kind, or a higher major version.

    Parameters
    ----------
    value
        The ``format`` value found in the file (None when the key is absent).
    kind
        The kind the reader expects, e.g. ``"markers"``.
    path
        The file, named in the message.
    """
    expected = format_string(kind)
    if value is None:
        raise FacelabError(f"has no format key; expected format = \"{expected}\"",
                           path=path, field="format")
    parsed = parse_format(value)
    if parsed is None:
        raise FacelabError(f"format {value!r} is not a facelab format string; expected {expected!r}",
                           path=path, field="format")
    found_kind, major = parsed
    if found_kind != kind:
        raise FacelabError(f"format {value!r} is a facelab-{found_kind} file, not facelab-{kind}",
                           path=path, field="format")
    if major > FORMAT_MAJOR:
        raise FacelabError(f"format {value!r} is version {major}; this facelab reads version "
                           f"{FORMAT_MAJOR} of facelab-{kind} only", path=path, field="format")


def require_file(path: str | PathLike, *, what: str = "file") -> Path:
    """Return ``path`` as a Path, or raise naming it when it is not an existing file."""
    path = Path(path)
    if not path.is_file():
        reason = "is a folder, not a file" if path.is_dir() else "does not exist"
        raise FacelabError(f"{what} {reason}", path=path)
    return path


def load_toml(path: str | PathLike, *, kind: str | None = None) -> dict:
    """Read a UTF-8 TOML file; with ``kind``, also check its format string.

    Raises
    ------
    FacelabError
        When the file is missing, not UTF-8, not valid TOML (the message gives TOML's line and
        column) or of another kind / a higher version.
    """
    path = require_file(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise FacelabError(f"is not UTF-8 text (byte {exc.start})", path=path) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FacelabError(f"is not valid TOML: {exc}", path=path) from None
    if kind is not None:
        check_format(data.get("format"), kind, path=path)
    return data


_TYPE_NAMES = {bool: "true/false", int: "an integer", float: "a number", str: "a string",
               list: "a list", dict: "a table"}


def get_field(table: dict, key: str, types: type | tuple[type, ...], *,
              path: str | PathLike | None, where: str | None = None,
              default: Any = ..., finite: bool = True) -> Any:
    """Fetch ``table[key]`` and check its type, naming file, place and bad value on failure.

    ``float`` accepts integers too (returned as float); ``int`` and ``float`` refuse booleans.
    With ``default`` given, a missing key returns it; otherwise a missing key is an error.
    """
    field = f"{where}: {key}" if where else key
    if key not in table:
        if default is not ...:
            return default
        raise FacelabError("is missing", path=path, field=field)
    value = table[key]
    types = types if isinstance(types, tuple) else (types,)
    numeric = float in types and isinstance(value, int) and not isinstance(value, bool)
    ok = numeric or (isinstance(value, types) and not (isinstance(value, bool) and bool not in types))
    if not ok:
        wanted = " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in types)
        raise FacelabError(f"is {value!r}; expected {wanted}", path=path, field=field)
    if numeric:
        value = float(value)
    if finite and isinstance(value, float) and not math.isfinite(value):
        raise FacelabError(f"is {value!r}; expected a finite number", path=path, field=field)
    return value


def check_audio_file(path: str | PathLike) -> tuple[int, int]:
    """Check an audio file is readable, not empty and mono.

    Returns
    -------
    (sample_rate_hz, n_samples)
    """
    path = require_file(path, what="audio file")
    try:
        info = soundfile.info(str(path))
    except (RuntimeError, soundfile.LibsndfileError) as exc:
        raise FacelabError(f"cannot be read as audio: {exc}", path=path) from None
    if info.channels != 1:
        raise FacelabError(f"has {info.channels} channels; facelab needs mono audio", path=path)
    if info.frames <= 0:
        raise FacelabError("is empty (no samples)", path=path)
    return int(info.samplerate), int(info.frames)


def read_csv_rows(path: str | PathLike, header: list[str]) -> list[tuple[int, list[str]]]:
    """Rows of a UTF-8 CSV file whose first line is exactly ``header``, as (line number, cells).

    Blank lines are skipped; a row with another number of columns is refused.
    """
    path = require_file(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FacelabError(f"is not UTF-8 text (byte {exc.start})", path=path) from None
    reader = csv.reader(io.StringIO(text, newline=""))
    found = next(reader, None)
    if found is None or [c.strip() for c in found] != header:
        raise FacelabError(f"header is {','.join(found or [])!r}; expected {','.join(header)!r}",
                           path=path, field="line 1")
    rows = []
    for row in reader:
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise FacelabError(f"has {len(row)} columns; expected {len(header)} ({','.join(header)})",
                               path=path, field=f"line {reader.line_num}")
        rows.append((reader.line_num, row))
    return rows


def csv_text(header: list[str], rows) -> str:
    """CSV text (``\\n`` line ends) of ``header`` and ``rows``."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return out.getvalue()


def read_text_file(path: str | PathLike) -> str:
    """A UTF-8 text file's content; a clear error naming the file when it is unreadable."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise FacelabError(f"is not UTF-8 text ({exc.reason} at byte {exc.start})",
                           path=path) from None
    except OSError as exc:
        raise FacelabError(f"cannot be read ({exc.strerror or exc})", path=path) from None
