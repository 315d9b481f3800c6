"""What every interchange format shares (FORMATS.md, "Conventions everywhere").

- the ``format = "facelab-<kind>/<major>"`` string every top-level file carries, and the rule
  that a reader refuses another kind or a higher major version;
- loading a TOML file with a clear message for a missing file or a syntax error;
- typed access to a key of a table, with a message that names the file, the key and the bad value;
- the audio check that recordings and corpora share (readable, not empty, mono, a plausible
  rate, a sample count the file can hold: :func:`pipeline.core.audio.check_audio_header`);
- reading a UTF-8 CSV file with an exact header (rows with their line numbers), and writing one;
- contained names and paths: utterance ids and speaker names (:data:`ID_RULE`) become file and
  folder names, so they are checked with :func:`check_id`; a path taken from a manifest must be
  relative and is resolved with :func:`resolve_manifest_path` (inside a given folder, unless
  FORMATS.md lets it point to a shared file).

Consumes file paths and parsed tables; produces plain values or raises :class:`FacelabError`.
"""
from __future__ import annotations

import csv
import io
import math
import re
import tomllib
from os import PathLike
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from pipeline.core.audio import check_audio_header
from pipeline.core.errors import FacelabError

#: The major version of every format this build reads and writes.
FORMAT_MAJOR = 1

_FORMAT_RE = re.compile(r"^facelab-([a-z0-9_-]+)/(\d+)(?:\.(\d+))?$")
#: Largest text file (TOML, CSV, split list) a reader takes, bytes.
MAX_TEXT_BYTES = 256 << 20
#: The rule for utterance ids and speaker names (they become file and folder names).
ID_RULE = ("1–128 characters from A–Z a–z 0–9 _ . -, starting with a letter, a digit or _ "
           "(so never '.', '..' or a hidden name, and no / or \\)")
_ID_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}")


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
    try:
        is_file, is_dir = path.is_file(), path.is_dir()
    except OSError as exc:                             # a name too long for the file system
        raise FacelabError(f"{what} cannot be opened ({exc.strerror or exc})", path=path) from None
    if not is_file:
        raise FacelabError(f"{what} {'is a folder, not a file' if is_dir else 'does not exist'}", path=path)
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
    text = _read_text(path, "utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FacelabError(f"is not valid TOML: {exc}", path=path) from None
    except (ValueError, RecursionError) as exc:        # a huge integer, arrays nested too deep
        raise FacelabError(f"is not TOML facelab can read: {str(exc)[:200]}", path=path) from None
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
    """Check an audio file is readable, not empty and mono, with a plausible sample rate and a
    sample count the file can hold (:func:`pipeline.core.audio.check_audio_header`).

    Returns
    -------
    (sample_rate_hz, n_samples)
    """
    path = require_file(path, what="audio file")
    return check_audio_header(path)


def read_csv_rows(path: str | PathLike, header: list[str]) -> list[tuple[int, list[str]]]:
    """Rows of a UTF-8 CSV file whose first line is exactly ``header``, as (line number, cells).

    Blank lines are skipped; a row with another number of columns is refused.
    """
    path = require_file(path)
    text = _read_text(path, "utf-8-sig")
    reader = csv.reader(io.StringIO(text, newline=""))
    rows = []
    try:
        found = next(reader, None)
        if found is None or [c.strip() for c in found] != header:
            shown = ",".join(found or [])
            raise FacelabError(f"header is {shown[:80]!r}; expected {','.join(header)!r}",
                               path=path, field="line 1")
        for row in reader:
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise FacelabError(f"has {len(row)} columns; expected {len(header)} ({','.join(header)})",
                                   path=path, field=f"line {reader.line_num}")
            rows.append((reader.line_num, row))
    except csv.Error as exc:                            # a NUL byte, a field over csv's limit
        raise FacelabError(f"is not CSV facelab can read: {exc}", path=path,
                           field=f"line {reader.line_num}") from None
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
    return _read_text(Path(path), "utf-8")


def _read_text(path: Path, encoding: str) -> str:
    """Read a text file of at most :data:`MAX_TEXT_BYTES`; every failure is a FacelabError."""
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_TEXT_BYTES + 1)
    except OSError as exc:
        raise FacelabError(f"cannot be read ({exc.strerror or exc})", path=path) from None
    if len(data) > MAX_TEXT_BYTES:
        raise FacelabError(f"is larger than {MAX_TEXT_BYTES >> 20} MB; not a facelab text file", path=path)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise FacelabError(f"is not UTF-8 text ({exc.reason} at byte {exc.start})", path=path) from None


def is_valid_id(value: object) -> bool:
    """True when ``value`` follows :data:`ID_RULE` (utterance ids, speaker names)."""
    return isinstance(value, str) and _ID_RE.fullmatch(value) is not None


def check_id(value: object, *, what: str, path: str | PathLike | None, field: str | None = None) -> str:
    """Return ``value`` when it is a valid id (:data:`ID_RULE`); else raise naming it.

    Parameters
    ----------
    what
        What the id names, for the message: ``"utterance id"``, ``"speaker"``.
    """
    if not is_valid_id(value):
        shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
        raise FacelabError(f"{what} {shown} is not a valid name: use {ID_RULE}", path=path, field=field)
    assert isinstance(value, str)                      # is_valid_id accepts strings only
    return value


def resolve_manifest_path(folder: str | PathLike, value: str, *, path: str | PathLike | None,
                          field: str, suffixes: tuple[str, ...] = (),
                          inside: str | PathLike | None = None) -> Path:
    """Resolve a path written in a manifest, relative to ``folder``.

    Parameters
    ----------
    folder
        The folder the manifest's paths are relative to.
    value
        The path as written: relative, ``/``-separated, no NUL, not empty.
    path, field
        The manifest and its key, named in messages.
    suffixes
        Allowed endings (lower case, e.g. ``(".yaml", ".yml")``); empty: any.
    inside
        When given, the resolved path must lie inside this folder (symbolic links followed).

    Raises
    ------
    FacelabError
        An empty or absolute path, a backslash or NUL in it, another suffix, or (with
        ``inside``) a path that leads outside that folder.
    """
    if not value or "\0" in value or "\\" in value:
        raise FacelabError(f"is {value[:80]!r}; expected a relative path with / separators", path=path,
                           field=field)
    if len(value) > 1024 or any(len(part.encode("utf-8")) > 255 for part in value.split("/")):
        raise FacelabError(f"is {value[:40]!r}…, a path too long for a file system", path=path, field=field)
    if PurePosixPath(value).is_absolute() or PureWindowsPath(value).drive or value.startswith("~"):
        raise FacelabError(f"is {value!r}, an absolute path; paths in a manifest are relative to "
                           f"its folder", path=path, field=field)
    if suffixes and PurePosixPath(value).suffix.lower() not in suffixes:
        raise FacelabError(f"is {value!r}; expected a {' or '.join(suffixes)} file", path=path, field=field)
    try:
        resolved = (Path(folder) / value).resolve()
        root = None if inside is None else Path(inside).resolve()
    except (OSError, RuntimeError) as exc:             # a loop of symbolic links
        raise FacelabError(f"is {value!r}, which cannot be resolved: {exc}", path=path, field=field) from None
    if root is not None and not resolved.is_relative_to(root):
        raise FacelabError(f"is {value!r}, which leads outside {root}", path=path, field=field)
    return resolved
