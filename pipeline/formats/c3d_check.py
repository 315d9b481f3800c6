"""A pure-Python check of a C3D file's header and parameter section before ezc3d reads it.

ezc3d trusts every count and offset in a C3D file: a bad one makes it read out of bounds
(a segfault), allocate gigabytes, or loop for billions of frames (issue #16). This module walks
the same structures ezc3d walks — the 512-byte header, the parameter blocks (each group and
parameter with its name, offset to the next, type, dimensions, data and description) — and
computes the data section's size as ezc3d will (``POINT:USED``, ``POINT:FRAMES``, ``POINT:SCALE``,
``ANALOG:USED``, ``ANALOG:RATE`` / ``POINT:RATE``), refusing anything that points outside the
file, anything ezc3d handles unsafely, and a data section that the file is too short to hold.

Consumes the bytes of a file; produces :class:`C3DLayout` or raises
:class:`~pipeline.core.errors.FacelabError` naming the file and the field.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from os import PathLike

from pipeline.core.errors import FacelabError

BLOCK = 512
_INTEL, _DEC, _MIPS = 84, 85, 86
#: Most frames a facelab C3D may hold (over 9 hours at 30 Hz).
MAX_FRAMES = 1_000_000
_CHAR, _BYTE, _INT, _FLOAT = -1, 1, 2, 4


@dataclass(frozen=True)
class C3DParameter:
    """One parameter: C3D type (−1 char, 1 byte, 2 int16, 4 float), dimensions and values
    (numbers, or for char parameters the strings of the first dimension)."""
    type: int
    dims: tuple[int, ...]
    values: tuple


@dataclass(frozen=True)
class C3DLayout:
    """What the header and the parameters say, as ezc3d will read it.

    Attributes
    ----------
    n_points, n_frames : points per frame and frames of the data section ezc3d reads.
    point_rate_hz : ``POINT:RATE`` (the header's rate when the parameter is absent or 0).
    data_bytes : length of the data section, bytes (it fits in the file).
    parameters : ``{group: {name: C3DParameter}}``, names upper-case.
    """
    n_points: int
    n_frames: int
    point_rate_hz: float
    data_bytes: int
    parameters: dict[str, dict[str, C3DParameter]]


def check_c3d_bytes(data: bytes, *, path: str | PathLike | None = None) -> C3DLayout:
    """Check that ezc3d can read ``data`` safely and that the file holds all its frames.

    Raises
    ------
    FacelabError
        A header or parameter entry that is malformed or points outside the file, a parameter
        ezc3d needs that is missing values or of the wrong type, a rotation section, or a data
        section larger than what the file holds (a truncated file).
    """
    def fail(message: str, field: str = "header") -> FacelabError:
        return FacelabError(message, path=path, field=field)

    if len(data) < 2 * BLOCK:
        raise fail(f"is {len(data)} bytes; a C3D file has a 512-byte header and a parameter block")
    first_block, key = data[0], data[1]
    if key != 0x50:
        raise fail(f"byte 2 is 0x{key:02X}, not the C3D key 0x50: not a C3D file")
    if first_block < 2:
        raise fail(f"says the parameters start in block {first_block}; expected block 2 or later")
    start = (first_block - 1) * BLOCK
    if start + 4 > len(data):
        raise fail(f"says the parameters start at byte {start}, past the end of the file ({len(data)} bytes)")
    processor = data[start + 3]
    if processor == _MIPS:
        raise fail("is a MIPS (big-endian) C3D file; ezc3d reads Intel and DEC files only",
                   "parameters: processor type")
    if processor not in (_INTEL, _DEC):
        raise fail(f"has processor type {processor}; expected 84 (Intel) or 85 (DEC)",
                   "parameters: processor type")
    reader = _Reader(data, dec=processor == _DEC, path=path)
    parameters = _parameters(reader, start + 4)
    return _layout(reader, parameters)


class _Reader:
    """Little-endian (Intel, DEC) numbers at byte offsets, each checked against the length."""

    def __init__(self, data: bytes, *, dec: bool, path) -> None:
        self.data, self.dec, self.path = data, dec, path

    def bytes(self, at: int, n: int, field: str) -> bytes:
        if at < 0 or n < 0 or at + n > len(self.data):
            raise FacelabError(f"runs past the end of the file (bytes {at}–{at + n} of {len(self.data)})",
                               path=self.path, field=field)
        return self.data[at:at + n]

    def int8(self, at: int, field: str) -> int:
        return struct.unpack("<b", self.bytes(at, 1, field))[0]

    def uint8(self, at: int, field: str) -> int:
        return self.bytes(at, 1, field)[0]

    def int16(self, at: int, field: str) -> int:
        return struct.unpack("<h", self.bytes(at, 2, field))[0]

    def uint16(self, at: int, field: str) -> int:
        return struct.unpack("<H", self.bytes(at, 2, field))[0]

    def float32(self, at: int, field: str) -> float:
        raw = self.bytes(at, 4, field)
        if self.dec:                                   # as ezc3d converts DEC floats
            raw = bytes((raw[2], raw[3], raw[0], raw[1] - 1 if raw[1] else 0))
        return struct.unpack("<f", raw)[0]


def _parameters(reader: _Reader, at: int) -> dict[str, dict[str, C3DParameter]]:
    """Walk the groups and parameters as ezc3d does; every entry must end where the previous
    one's offset says the next begins."""
    groups: dict[int, str] = {}
    pending: list[tuple[int, str, C3DParameter]] = []
    while True:
        field = f"parameters: entry at byte {at}"
        n_name = reader.int8(at, field)
        if n_name == 0:
            break
        group_id = reader.int8(at + 1, field)
        if group_id == 0:
            raise FacelabError("has group id 0", path=reader.path, field=field)
        name = reader.bytes(at + 2, abs(n_name), field).split(b"\0", 1)[0].decode("latin-1")
        offset_at = at + 2 + abs(n_name)
        offset = reader.uint16(offset_at, field)
        end = offset_at + offset if offset else 0
        pos = offset_at + 2
        if group_id < 0:
            groups[-group_id] = name
        else:
            parameter, pos = _parameter(reader, pos, f"{groups.get(group_id, '')}:{name}")
            pending.append((group_id, name, parameter))
        n_desc = reader.int8(pos, field)
        if n_desc < 0:
            raise FacelabError(f"has a description length of {n_desc}", path=reader.path, field=field)
        pos += 1 + n_desc
        reader.bytes(0, pos, field)                     # the description is inside the file
        if not end:
            break
        if end != pos:
            raise FacelabError(f"entry {name!r} ends at byte {pos} but its offset points to byte {end}",
                               path=reader.path, field=field)
        at = end
    names = [groups.get(k, "") for k in range(1, max([*groups, *(g for g, _, _ in pending), 0]) + 1)]
    named = [n for n in names if n]
    if len(set(named)) != len(named):           # ezc3d would take the first of two
        twice = sorted({n for n in named if named.count(n) > 1})
        raise FacelabError(f"defines the group(s) {', '.join(map(repr, twice))} more than once",
                           path=reader.path, field="parameters")
    result: dict[str, dict[str, C3DParameter]] = {name: {} for name in names}
    for group_id, name, parameter in pending:
        group = result[groups.get(group_id, "")]
        if name in group:
            raise FacelabError("is defined twice", path=reader.path,
                               field=f"{groups.get(group_id, '')}:{name}")
        group[name] = parameter
    return result


def _parameter(reader: _Reader, at: int, field: str) -> tuple[C3DParameter, int]:
    kind = reader.int8(at, field)
    if kind not in (_CHAR, _BYTE, _INT, _FLOAT):
        raise FacelabError(f"has type {kind}; expected -1, 1, 2 or 4", path=reader.path, field=field)
    n_dims = reader.int8(at + 1, field)
    if not 0 <= n_dims <= 7 or (n_dims == 0 and kind == _CHAR):
        raise FacelabError(f"has {n_dims} dimensions; expected 0–7 (1–7 for text)",
                           path=reader.path, field=field)
    dims = tuple(reader.uint8(at + 2 + k, field) for k in range(n_dims)) or (1,)
    pos = at + 2 + n_dims
    count = math.prod(dims)
    size = abs(kind)
    raw = reader.bytes(pos, count * size, field)
    values: tuple
    if kind == _CHAR:
        width = dims[0]
        values = tuple(raw[k:k + width].decode("latin-1").rstrip(" \0")
                       for k in range(0, len(raw), width)) if width else ()
    elif kind == _FLOAT:
        values = tuple(reader.float32(pos + 4 * k, field) for k in range(count))
    elif kind == _INT:
        values = struct.unpack(f"<{count}h", raw)
    else:
        values = struct.unpack(f"<{count}b", raw)
    return C3DParameter(kind, dims, values), pos + count * size


def _number(parameters: dict, group: str, name: str, default: float | None, path,
            *, minimum: float = 0.0) -> float:
    """The first value of a numeric parameter ezc3d reads as ``values…()[0]``."""
    parameter = parameters.get(group, {}).get(name)
    field = f"{group}:{name}"
    if parameter is None:
        if default is None:
            raise FacelabError("is missing", path=path, field=field)
        return default
    if parameter.type == _CHAR or not parameter.values:
        raise FacelabError("must hold at least one number", path=path, field=field)
    value = float(parameter.values[0])
    if not math.isfinite(value) or value < minimum:
        raise FacelabError(f"is {value!r}; expected a finite number ≥ {minimum:g}", path=path, field=field)
    return value


def _count(parameters: dict, group: str, stem: str) -> int:
    """Values of ``STEM``, ``STEM2``, ``STEM3`` … together (as ezc3d concatenates them)."""
    total, k = 0, 2
    names = parameters.get(group, {})
    parameter = names.get(stem)
    while parameter is not None:
        total += len(parameter.values)
        parameter, k = names.get(f"{stem}{k}"), k + 1
    return total


def _check_rotations(reader: _Reader, parameters: dict, frames: int, frame_rate: float) -> None:
    """The ROTATION section (ezc3d writes one, often empty) must fit in the file too."""
    path = reader.path
    start = int(_number(parameters, "ROTATION", "DATA_START", None, path))
    used = int(_number(parameters, "ROTATION", "USED", None, path))
    if "RATIO" in parameters["ROTATION"]:
        ratio = int(_number(parameters, "ROTATION", "RATIO", None, path))
    else:
        rotation_rate = _number(parameters, "ROTATION", "RATE", None, path)
        if frame_rate <= 0:
            raise FacelabError("needs a frame rate > 0 to set the rotations' RATE against", path=path,
                               field="ROTATION:RATE")
        ratio = int(rotation_rate / frame_rate)
    size = frames * ratio * used * 68                  # 17 floats per rotation
    if size and (start < 2 or (start - 1) * BLOCK + size > len(reader.data)):
        raise FacelabError(f"{frames} frames of {used} rotations × {ratio} need {size} bytes from block "
                           f"{start}, which the file does not hold", path=path, field="ROTATION")


def _layout(reader: _Reader, parameters: dict[str, dict[str, C3DParameter]]) -> C3DLayout:
    path = reader.path
    if "POINT" not in parameters:
        raise FacelabError("is missing (no POINT group)", path=path, field="POINT")
    first, last = reader.uint16(8, "header"), reader.uint16(10, "header")
    header_scale = reader.float32(12, "header")
    data_start = reader.uint16(16, "header")
    header_rate = reader.float32(20, "header")
    n_points = int(_number(parameters, "POINT", "USED", None, path))
    point_scale = _number(parameters, "POINT", "SCALE", None if n_points else -1.0, path,
                          minimum=-math.inf)
    rate = _number(parameters, "POINT", "RATE", 0.0, path)
    frames = int(_number(parameters, "POINT", "FRAMES", 0.0, path))
    n_analogs = int(_number(parameters, "ANALOG", "USED", 0.0, path))
    analog_rate = _number(parameters, "ANALOG", "RATE", 0.0, path)
    _number(parameters, "ANALOG", "GEN_SCALE", 1.0, path, minimum=-math.inf)
    if frames == 0:                                   # ezc3d takes the header's first/last frame
        first0 = first - 1 if first else 0
        last0 = last - 1 if last and first else last
        frames = last0 - first0 + 1
    per_frame = 1 if int(rate) == 0 else int(analog_rate / rate)
    if n_analogs and per_frame:
        for stem in ("SCALE", "OFFSET"):           # ezc3d indexes them by channel
            count = _count(parameters, "ANALOG", stem)
            if count < n_analogs and not (count == 0 and "SHADOW" in parameters):  # SHADOW: defaults
                raise FacelabError(f"has {count} values for {n_analogs} channels", path=path,
                                   field=f"ANALOG:{stem}")
    analog_values = per_frame * n_analogs if per_frame else 0
    if not n_points and not analog_values and "ROTATION" not in parameters:
        frames = 0
    if not 0 <= frames <= MAX_FRAMES:
        raise FacelabError(f"says {frames} frames; expected 0–{MAX_FRAMES}", path=path, field="POINT:FRAMES")
    frame_bytes = n_points * (16 if point_scale < 0 else 8) + analog_values * (4 if header_scale < 0 else 2)
    if frames and data_start < 2:
        raise FacelabError(f"says the data start in block {data_start}; expected block 2 or later",
                           path=path, field="header: data start")
    data_bytes = frames * frame_bytes
    available = len(reader.data) - (data_start - 1) * BLOCK
    if data_bytes > available:
        raise FacelabError(f"is cut short: {frames} frames of {n_points} points need {data_bytes} bytes "
                           f"of data from block {data_start}, but the file holds {max(available, 0)}",
                           path=path, field="POINT:DATA")
    if not math.isfinite(header_rate):
        raise FacelabError(f"frame rate is {header_rate!r}", path=path, field="header")
    if "ROTATION" in parameters:
        frame_rate = header_rate if rate == 0 and n_points else rate
        _check_rotations(reader, parameters, frames, frame_rate)
    return C3DLayout(n_points=n_points, n_frames=frames, point_rate_hz=rate or float(header_rate),
                     data_bytes=data_bytes, parameters=parameters)
