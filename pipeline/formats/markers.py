"""Marker layout ``markers.toml`` (FORMATS.md §2): colour classes and markers.

Consumes a TOML file; produces :class:`MarkerLayout`, and writes one back
(:func:`read_markers`, :func:`write_markers`). Marker names are unique ``[a-z0-9_]+``, every
marker's colour is a key of ``[colors]``, and at least three markers are rigid.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from os import PathLike

import numpy as np
import tomli_w

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.common import format_string, get_field, load_toml

KIND = "markers"
MIN_RIGID = 3
_NAME_RE = re.compile(r"^[a-z0-9_]+$")
_FDP_RE = re.compile(r"^(\d+\.\d+)?$")


@dataclass(frozen=True)
class ColorClass:
    """A sticker colour: hue range in degrees (0–360, may wrap: lo > hi) and minimum saturation 0–1."""
    name: str
    hue_deg: tuple[float, float]
    saturation_min: float

    def contains_hue(self, hue_deg: np.ndarray | float) -> np.ndarray | bool:
        """True where ``hue_deg`` (degrees, any shape) lies in the range, wrapping when lo > hi."""
        lo, hi = self.hue_deg
        h = np.mod(hue_deg, 360.0)
        inside = (h >= lo) & (h <= hi) if lo <= hi else (h >= lo) | (h <= hi)
        return bool(inside) if np.ndim(inside) == 0 else inside


@dataclass(frozen=True)
class Marker:
    name: str
    color: str
    rigid: bool
    fdp: str
    neutral_mm: np.ndarray      # (3,) approximate neutral position, head frame, mm


@dataclass(frozen=True)
class MarkerLayout:
    colors: dict[str, ColorClass]
    markers: tuple[Marker, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    @property
    def rigid_indices(self) -> np.ndarray:
        return np.array([i for i, m in enumerate(self.markers) if m.rigid], dtype=int)

    @property
    def speech_indices(self) -> np.ndarray:
        return np.array([i for i, m in enumerate(self.markers) if not m.rigid], dtype=int)

    @property
    def neutral_mm(self) -> np.ndarray:
        """(M, 3) neutral positions, head frame, mm."""
        return np.array([m.neutral_mm for m in self.markers], dtype=float).reshape(-1, 3)

    def index(self, name: str) -> int:
        for i, m in enumerate(self.markers):
            if m.name == name:
                return i
        raise KeyError(name)

    def by_fdp(self, fdp: str) -> Marker | None:
        for m in self.markers:
            if m.fdp == fdp:
                return m
        return None


def _where(i: int, table: dict) -> str:
    name = table.get("name")
    return f"marker {name!r}" if isinstance(name, str) else f"marker #{i + 1}"


def _read_color(name: str, table: object, path) -> ColorClass:
    where = f"colors.{name}"
    if not isinstance(table, dict):
        raise FacelabError("must be a table with hue and saturation_min", path=path, field=where)
    hue = get_field(table, "hue", list, path=path, where=where)
    if len(hue) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                and math.isfinite(v) for v in hue):
        raise FacelabError(f"hue is {hue!r}; expected [lo, hi] in degrees", path=path, field=where)
    if not all(0.0 <= v <= 360.0 for v in hue):
        raise FacelabError(f"hue {hue!r} is outside 0–360 degrees", path=path, field=where)
    sat = get_field(table, "saturation_min", float, path=path, where=where)
    if not 0.0 <= sat <= 1.0:
        raise FacelabError(f"saturation_min is {sat!r}; expected 0–1", path=path, field=where)
    return ColorClass(name=name, hue_deg=(float(hue[0]), float(hue[1])), saturation_min=sat)


def _read_marker(i: int, table: object, colors: dict, path) -> Marker:
    if not isinstance(table, dict):
        raise FacelabError("must be a table", path=path, field=f"marker #{i + 1}")
    where = _where(i, table)
    name = get_field(table, "name", str, path=path, where=where)
    if not _NAME_RE.match(name):
        raise FacelabError(f"name {name!r} must match [a-z0-9_]+", path=path, field=where)
    color = get_field(table, "color", str, path=path, where=where)
    if color not in colors:
        raise FacelabError(f"uses colour {color!r}, which is not defined under [colors]",
                           path=path, field=where)
    rigid = get_field(table, "rigid", bool, path=path, where=where)
    fdp = get_field(table, "fdp", str, path=path, where=where, default="")
    if not _FDP_RE.match(fdp):
        raise FacelabError(f"fdp {fdp!r} must be an MPEG-4 feature point like \"8.1\" or \"\"",
                           path=path, field=where)
    neutral = get_field(table, "neutral", list, path=path, where=where)
    if len(neutral) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                    and math.isfinite(v) for v in neutral):
        raise FacelabError(f"neutral is {neutral!r}; expected [x, y, z] in mm", path=path, field=where)
    return Marker(name=name, color=color, rigid=rigid, fdp=fdp,
                  neutral_mm=np.array(neutral, dtype=float))


def check_layout(layout: MarkerLayout, *, path: str | PathLike | None = None) -> None:
    """Refuse duplicate names, undefined colours and fewer than three rigid markers."""
    seen: set[str] = set()
    for m in layout.markers:
        if m.name in seen:
            raise FacelabError("is defined twice (marker names must be unique)", path=path,
                               field=f"marker {m.name!r}")
        seen.add(m.name)
        if m.color not in layout.colors:
            raise FacelabError(f"uses colour {m.color!r}, which is not defined under [colors]",
                               path=path, field=f"marker {m.name!r}")
    n_rigid = sum(m.rigid for m in layout.markers)
    if n_rigid < MIN_RIGID:
        raise FacelabError(f"has {n_rigid} rigid marker(s); at least {MIN_RIGID} are needed to "
                           f"remove head motion", path=path, field="marker")


def read_markers(path: str | PathLike) -> MarkerLayout:
    """Read ``markers.toml`` (FORMATS.md §2).

    Raises
    ------
    FacelabError
        Missing file, bad TOML, wrong format string, a bad colour or marker entry, an unknown
        colour, a duplicate name, or fewer than three rigid markers.
    """
    data = load_toml(path, kind=KIND)
    colors_table = get_field(data, "colors", dict, path=path)
    colors = {name: _read_color(name, table, path) for name, table in colors_table.items()}
    entries = get_field(data, "marker", list, path=path)
    markers = tuple(_read_marker(i, t, colors, path) for i, t in enumerate(entries))
    layout = MarkerLayout(colors=colors, markers=markers)
    check_layout(layout, path=path)
    return layout


def write_markers(layout: MarkerLayout, path: str | PathLike) -> None:
    """Write ``layout`` as ``markers.toml`` (atomically; checked first)."""
    check_layout(layout, path=path)
    data = {
        "format": format_string(KIND),
        "colors": {c.name: {"hue": [float(c.hue_deg[0]), float(c.hue_deg[1])],
                            "saturation_min": float(c.saturation_min)}
                   for c in layout.colors.values()},
        "marker": [{"name": m.name, "color": m.color, "rigid": bool(m.rigid), "fdp": m.fdp,
                    "neutral": [float(v) for v in np.asarray(m.neutral_mm, dtype=float).reshape(3)]}
                   for m in layout.markers],
    }
    write_text_atomic(path, tomli_w.dumps(data))
