"""The one rule for facelab's own versioned files: JSON documents and JSON headers with npz arrays.

Every model, report and store facelab writes for itself (the speech-to-face model, the aligner,
the phone bigram, the sweep, 2-D tracks, labels, corrections) carries a ``format`` field
``"facelab-<kind>/<major>[.<minor>]"`` (:func:`pipeline.formats.common.format_string`). A reader
accepts its own kind at the major version it knows (any minor), and refuses anything else with a
message naming the file and the field.

Consumes a path and the kind expected; produces the checked JSON document (:func:`read_json_document`)
or the header with its arrays (:func:`read_json_with_arrays`: arrays loaded with
``allow_pickle=False``, their names and shapes checked against the header's ``array_shapes``).
Writers (:func:`write_json_document`, :func:`write_json_with_arrays`) write atomically, the
arrays before the header, so a reader never finds a header without its arrays.
"""
from __future__ import annotations

import ast
import json
import math
import zipfile
import zlib
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import atomic_write, write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.common import check_format, format_string


def pair_paths(path: str | PathLike) -> tuple[Path, Path]:
    """``(NAME.json, NAME.npz)`` for ``NAME``, ``NAME.json`` or ``NAME.npz``."""
    path = Path(path)
    if path.suffix in (".json", ".npz"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".json"), path.with_name(path.name + ".npz")


def read_json_document(path: str | PathLike, kind: str, *, what: str = "file") -> dict[str, Any]:
    """Read a JSON object whose ``format`` is ``facelab-<kind>/1`` (any minor version).

    Raises
    ------
    FacelabError
        The file is missing or unreadable, not UTF-8 JSON, not an object, or of another kind or
        a newer major version.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FacelabError(f"{what} does not exist", path=path) from None
    except OSError as exc:
        raise FacelabError(f"cannot be read: {exc.strerror or exc}", path=path) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FacelabError(f"is not a facelab {what} (not UTF-8 JSON: {exc})", path=path) from None
    except (ValueError, RecursionError) as exc:        # an integer of > 4300 digits, deep nesting
        raise FacelabError(f"is not a facelab {what} (JSON facelab cannot read: {str(exc)[:200]})",
                           path=path) from None
    if not isinstance(doc, dict):
        raise FacelabError(f"holds a JSON {type(doc).__name__}; expected an object with "
                           f"format = {format_string(kind)!r}", path=path, field="format")
    check_format(doc.get("format"), kind, path=path)
    return doc


def write_json_document(path: str | PathLike, kind: str, content: dict[str, Any]) -> Path:
    """Write ``content`` as JSON with ``format`` first, atomically; return the path."""
    path = Path(path)
    doc = {"format": format_string(kind), **{k: v for k, v in content.items() if k != "format"}}
    write_text_atomic(path, json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n")
    return path


def write_json_with_arrays(path: str | PathLike, kind: str, header: dict[str, Any],
                           arrays: dict[str, np.ndarray], *, compressed: bool = False) -> Path:
    """Write ``NAME.npz`` (the arrays) then ``NAME.json`` (``format``, ``arrays``,
    ``array_shapes`` and ``header``'s keys), each atomically; return the json path."""
    header_path, arrays_path = pair_paths(path)
    arrays = {name: np.asarray(value) for name, value in arrays.items()}
    bad = [name for name, value in arrays.items() if value.dtype == object]
    if bad:
        raise FacelabError(f"array {bad[0]!r} holds Python objects; only numeric arrays are saved",
                           path=arrays_path, field=bad[0])
    with atomic_write(arrays_path, "wb") as handle:
        # mypy also matches the **arrays unpacking against savez's own `allow_pickle: bool` keyword
        (np.savez_compressed if compressed else np.savez)(handle, **arrays)  # type: ignore[arg-type]
    content = {"arrays": arrays_path.name,
               "array_shapes": {name: list(value.shape) for name, value in arrays.items()}}
    content |= {k: v for k, v in header.items() if k not in ("format", "arrays", "array_shapes")}
    return write_json_document(header_path, kind, content)


def _check_array_sizes(path: Path) -> None:
    """Refuse an npz whose members' headers declare more data than the members hold, before
    numpy allocates it (a corrupt header could ask for gigabytes)."""
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            with archive.open(info) as member:
                head = member.read(10)
                if len(head) < 10 or head[:6] != b"\x93NUMPY":
                    raise ValueError(f"member {info.filename!r} is not a .npy array")
                size = int.from_bytes(head[8:10], "little") if head[6] == 1 else \
                    int.from_bytes(head[8:10] + member.read(2), "little")
                if size > 65536:
                    raise ValueError(f"member {info.filename!r} has a header of {size} bytes")
                header = ast.literal_eval(member.read(size).decode("latin-1"))
            if not isinstance(header, dict) or not isinstance(header.get("shape"), tuple) \
                    or not all(isinstance(n, int) and n >= 0 for n in header["shape"]):
                raise ValueError(f"member {info.filename!r} has a bad .npy header")
            itemsize = np.dtype(header["descr"]).itemsize
            needed = math.prod(header["shape"]) * itemsize
            if needed > info.file_size:
                raise ValueError(f"member {info.filename!r} declares shape {header['shape']} "
                                 f"({needed} bytes) but holds {info.file_size} bytes")


def read_json_with_arrays(path: str | PathLike, kind: str, *, what: str = "file"
                          ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read what :func:`write_json_with_arrays` wrote (give ``NAME``, ``NAME.json`` or ``NAME.npz``).

    Returns the header (without ``arrays`` and ``array_shapes``) and the arrays by name. A header
    without ``array_shapes`` (written before they were listed) is read without the shape check.

    Raises
    ------
    FacelabError
        As :func:`read_json_document`; the arrays file is missing, unreadable, holds pickled
        objects, or its arrays' names or shapes differ from the header's ``array_shapes``.
    """
    header_path, arrays_path = pair_paths(path)
    header = read_json_document(header_path, kind, what=what)
    name = header.pop("arrays", arrays_path.name)
    if not isinstance(name, str) or Path(name).name != name or not name.endswith(".npz"):
        raise FacelabError(f"is {name!r}; expected the name of an .npz file beside it",
                           path=header_path, field="arrays")
    arrays_path = header_path.with_name(name)
    try:
        _check_array_sizes(arrays_path)
        with np.load(arrays_path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise FacelabError(f"the {what}'s arrays file does not exist", path=arrays_path) from None
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, zlib.error, KeyError, TypeError,
            SyntaxError, NotImplementedError, RecursionError, MemoryError) as exc:
        raise FacelabError(f"cannot be read as the {what}'s arrays: {exc}", path=arrays_path) from None
    if "array_shapes" not in header:      # written before headers listed their arrays' shapes:
        return header, arrays             # the caller's own checks of the arrays are all there is
    expected = header.pop("array_shapes")
    if not isinstance(expected, dict):
        raise FacelabError(f"is {expected!r}; expected an object of array shapes", path=header_path,
                           field="array_shapes")
    shapes = {key: list(value.shape) for key, value in arrays.items()}
    if shapes != {key: list(value) if isinstance(value, list) else value for key, value in expected.items()}:
        missing = sorted(set(expected) - set(shapes))
        extra = sorted(set(shapes) - set(expected))
        wrong = sorted(k for k in set(shapes) & set(expected) if shapes[k] != expected[k])
        detail = "; ".join(part for part in (
            f"missing {', '.join(missing)}" if missing else "",
            f"unexpected {', '.join(extra)}" if extra else "",
            ", ".join(f"{k} is {tuple(shapes[k])}, header says {tuple(expected[k])}" for k in wrong)) if part)
        raise FacelabError(f"arrays do not match the header {header_path.name} ({detail}; the .json and "
                           f".npz come from different saves?)", path=arrays_path)
    return header, arrays
