"""The demo lab's configuration: which rig, layout, head motion, occluders, light and stickers.

A lab is not facelab's demo: issue #15 asks the demo to be any of many labs, so that facelab is
measured where it was not tuned. :class:`LabConfig` says which one, as frozen dataclasses with
the defaults of ``facelab demo``; :func:`read_lab_config` reads it from a TOML file
(docs/demo-lab.md, "Lab configurations"), refusing unknown keys and values out of range with one
line naming the file, the key and the allowed range. :func:`lab_config_toml` writes it back
(the study keeps the lab it was built with in ``truth/lab.toml``).

Consumes a TOML file or keyword values; produces :class:`LabConfig`.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from os import PathLike
from pathlib import Path
from typing import Any

import tomli_w

from pipeline.core.errors import FacelabError
from pipeline.demo.head_motion import MAX_TURN_DEG
from pipeline.demo.occluders import OCCLUDER_KINDS
from pipeline.demo.render import StickerVariation
from pipeline.demo.rig import RESOLUTIONS, RIG_PRESETS, RigRanges
from pipeline.formats.common import format_string, load_toml

LAB_KIND = "lab"
#: The marker layouts shipped with facelab (``resources/``): name -> file.
LAYOUTS = {"shipped": "markers.toml", "paper-minimal": "markers_paper15.toml"}
VOICE_RANGES = ("default", "wide")


@dataclass(frozen=True)
class HeadConfig:
    """How much the head moves: ``amplitude`` scales the speaker's unconscious motion (drift,
    sway, nods; 1 = the demo's), ``turn_deg`` (yaw, pitch, roll) is the peak of the deliberate
    turns, of which every take has ``turns_per_take``."""
    amplitude: float = 1.0
    turn_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turns_per_take: int = 0


@dataclass(frozen=True)
class OccluderEvent:
    """Something in front of the face: ``kind`` (pen, hand, microphone) in take ``take``
    (1-based), from ``at_s`` seconds into the take (None = centred in the take) for
    ``duration_s``."""
    kind: str = "pen"
    take: int = 2
    at_s: float | None = None
    duration_s: float = 1.2


@dataclass(frozen=True)
class ImagingConfig:
    """Light and exposure: ``changes_per_take`` brightness changes per take (a lamp, a cloud),
    each to a level within ±``depth`` of the usual light; ``exposure_ms`` of motion blur (0 =
    none: a short shutter)."""
    changes_per_take: int = 0
    depth: float = 0.25
    exposure_ms: float = 0.0


#: The demo's own occluder: a pen passing the mouth in the middle of the second take.
DEFAULT_OCCLUDERS = (OccluderEvent(),)


@dataclass(frozen=True)
class LabConfig:
    """One demo lab (every field has the default of ``facelab demo``).

    Attributes
    ----------
    rig : one of :data:`pipeline.demo.rig.RIG_PRESETS` (default ``"bumblebee"``)
    rig_ranges : the ranges a ``"random"`` rig is drawn from
    markers : ``"shipped"``, ``"paper-minimal"`` or the path of a layout file (FORMATS.md §2)
    head : HeadConfig
    occluders : the occlusion events (default: a pen in take 2); an event in a take the study
        does not have is an error, except for the default pen, which a one-take demo skips
    imaging : ImagingConfig
    stickers : :class:`pipeline.demo.render.StickerVariation`
    voices : ``"default"`` or ``"wide"`` (wider pitch, rate and vocal-tract ranges of the
        audio-only voices)
    """
    rig: str = "bumblebee"
    rig_ranges: RigRanges = field(default_factory=RigRanges)
    markers: str = "shipped"
    head: HeadConfig = field(default_factory=HeadConfig)
    occluders: tuple[OccluderEvent, ...] = DEFAULT_OCCLUDERS
    imaging: ImagingConfig = field(default_factory=ImagingConfig)
    stickers: StickerVariation = field(default_factory=StickerVariation)
    voices: str = "default"

    def __post_init__(self) -> None:
        check_lab_config(self)


# ------------------------------------------------------------------------------ checking

def _range_check(where: str, value: float, lo: float, hi: float, path) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and lo <= value <= hi):
        raise FacelabError(f"must be within {lo:g}–{hi:g}, got {value!r}", path=path, field=where)


def _pair_check(where: str, pair, lo: float, hi: float, path) -> None:
    if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
        raise FacelabError(f"must be [low, high] within {lo:g}–{hi:g}, got {pair!r}",
                           path=path, field=where)
    for v in pair:
        _range_check(where, v, lo, hi, path)
    if pair[0] > pair[1]:
        raise FacelabError(f"must be [low, high] with low <= high, got {list(pair)}",
                           path=path, field=where)


def check_lab_config(lab: LabConfig, *, path=None) -> None:
    """Raise :class:`FacelabError` naming the field and its allowed range for a value out of range."""
    if lab.rig not in RIG_PRESETS:
        raise FacelabError(f"is {lab.rig!r}; expected one of {', '.join(RIG_PRESETS)}",
                           path=path, field="rig.preset")
    r = lab.rig_ranges
    _pair_check("rig.baseline_mm", r.baseline_mm, 60.0, 400.0, path)
    _pair_check("rig.focal_px", r.focal_px, 400.0, 3000.0, path)
    _pair_check("rig.toe_in", r.toe_in, 0.0, 1.0, path)
    _pair_check("rig.k1", r.k1, -0.5, 0.1, path)
    if not r.resolutions or any(tuple(s) not in RESOLUTIONS for s in r.resolutions):
        raise FacelabError(f"must be a non-empty list of {', '.join(f'[{w}, {h}]' for w, h in RESOLUTIONS)}, "
                           f"got {[list(s) for s in r.resolutions]}", path=path, field="rig.resolutions")
    if not isinstance(lab.markers, str) or not lab.markers:
        raise FacelabError(f"must be {', '.join(LAYOUTS)} or a layout file, got {lab.markers!r}",
                           path=path, field="markers.layout")
    _range_check("head.amplitude", lab.head.amplitude, 0.0, 3.0, path)
    if len(lab.head.turn_deg) != 3:
        raise FacelabError(f"must be [yaw, pitch, roll], got {list(lab.head.turn_deg)}",
                           path=path, field="head.turn_deg")
    for name, value, limit in zip(("yaw", "pitch", "roll"), lab.head.turn_deg, MAX_TURN_DEG):
        _range_check(f"head.turn_deg ({name})", value, 0.0, limit, path)
    _int_check("head.turns_per_take", lab.head.turns_per_take, 0, 10, path)
    for k, event in enumerate(lab.occluders):
        where = f"occluder[{k}]"
        if event.kind not in OCCLUDER_KINDS:
            raise FacelabError(f"is {event.kind!r}; expected one of {', '.join(OCCLUDER_KINDS)}",
                               path=path, field=f"{where}.kind")
        _int_check(f"{where}.take", event.take, 1, 200, path)
        if event.at_s is not None:
            _range_check(f"{where}.at_s", event.at_s, 0.0, 600.0, path)
        _range_check(f"{where}.duration_s", event.duration_s, 0.1, 10.0, path)
    _int_check("lighting.changes_per_take", lab.imaging.changes_per_take, 0, 20, path)
    _range_check("lighting.depth", lab.imaging.depth, 0.0, 0.6, path)
    _range_check("lighting.exposure_ms", lab.imaging.exposure_ms, 0.0, 33.0, path)
    s = lab.stickers
    _pair_check("stickers.radius_mm", s.radius_mm, 1.5, 6.0, path)
    _pair_check("stickers.hue", s.hue, 0.0, 1.0, path)
    _pair_check("stickers.value", s.value, 0.3, 1.0, path)
    _pair_check("stickers.saturation_scale", s.saturation_scale, 0.4, 1.0, path)
    if lab.voices not in VOICE_RANGES:
        raise FacelabError(f"is {lab.voices!r}; expected one of {', '.join(VOICE_RANGES)}",
                           path=path, field="voices.ranges")


def _int_check(where: str, value, lo: int, hi: int, path) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi):
        raise FacelabError(f"must be an integer within {lo}–{hi}, got {value!r}", path=path,
                           field=where)


# ------------------------------------------------------------------------------ TOML

#: The keys of every table of a lab file.
_TABLES: dict[str, tuple[str, ...]] = {
    "rig": ("preset", "baseline_mm", "focal_px", "toe_in", "resolutions", "k1"),
    "markers": ("layout",),
    "head": ("amplitude", "turn_deg", "turns_per_take"),
    "lighting": ("changes_per_take", "depth", "exposure_ms"),
    "stickers": ("radius_mm", "hue", "value", "saturation_scale"),
    "voices": ("ranges",),
}
_OCCLUDER_KEYS = ("kind", "take", "at_s", "duration_s")


def _known(table: Any, name: str, keys: tuple[str, ...], path) -> dict:
    if not isinstance(table, dict):
        raise FacelabError(f"must be a table, got {table!r}", path=path, field=name)
    for key in table:
        if key not in keys:
            raise FacelabError(f"is not a key of [{name}]; expected one of {', '.join(keys)}",
                               path=path, field=f"{name}.{key}")
    return table


def _pair(value: Any, where: str, path) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise FacelabError(f"must be [low, high] (two numbers), got {value!r}", path=path, field=where)
    return float(value[0]), float(value[1])


def read_lab_config(path: str | PathLike) -> LabConfig:
    """Read a lab configuration file (``format = "facelab-lab/1"``; every table optional).

    A relative ``markers.layout`` path is taken relative to the lab file.

    Raises
    ------
    FacelabError
        Naming the file and the key: unknown tables or keys, wrong types, values out of range.
    """
    path = Path(path)
    data = load_toml(path, kind=LAB_KIND)
    for key in data:
        if key not in (*_TABLES, "occluder", "format"):
            raise FacelabError(f"is not a table of a lab file; expected format, "
                               f"{', '.join(_TABLES)} or [[occluder]]", path=path, field=key)
    lab = LabConfig()
    rig = _known(data.get("rig", {}), "rig", _TABLES["rig"], path)
    ranges = lab.rig_ranges
    pairs = {key: _pair(rig[key], f"rig.{key}", path)
             for key in ("baseline_mm", "focal_px", "toe_in", "k1") if key in rig}
    ranges = replace(ranges, **pairs)  # type: ignore[arg-type]  # all four fields are pairs
    if "resolutions" in rig:
        value = rig["resolutions"]
        if not (isinstance(value, list) and all(isinstance(s, list) and len(s) == 2 for s in value)):
            raise FacelabError(f"must be a list of [width, height], got {value!r}", path=path,
                               field="rig.resolutions")
        ranges = replace(ranges, resolutions=tuple((s[0], s[1]) for s in value))
    markers = _known(data.get("markers", {}), "markers", _TABLES["markers"], path)
    layout = markers.get("layout", lab.markers)
    if isinstance(layout, str) and layout not in LAYOUTS:
        layout = str((path.parent / layout).resolve())
    head = _known(data.get("head", {}), "head", _TABLES["head"], path)
    turn = head.get("turn_deg", list(lab.head.turn_deg))
    if not (isinstance(turn, list) and len(turn) == 3):
        raise FacelabError(f"must be [yaw, pitch, roll] in degrees, got {turn!r}", path=path,
                           field="head.turn_deg")
    head_config = HeadConfig(amplitude=head.get("amplitude", lab.head.amplitude),
                             turn_deg=tuple(turn),
                             turns_per_take=head.get("turns_per_take", lab.head.turns_per_take))
    events = data.get("occluder", None)
    occluders = lab.occluders
    if events is not None:
        if not isinstance(events, list):
            raise FacelabError("must be an array of tables, [[occluder]]", path=path, field="occluder")
        occluders = tuple(OccluderEvent(**_known(e, f"occluder[{k}]", _OCCLUDER_KEYS, path))
                          for k, e in enumerate(events))
    light = _known(data.get("lighting", {}), "lighting", _TABLES["lighting"], path)
    imaging = ImagingConfig(**light)
    stickers_table = _known(data.get("stickers", {}), "stickers", _TABLES["stickers"], path)
    stickers = StickerVariation(**{k: _pair(v, f"stickers.{k}", path) for k, v in stickers_table.items()})
    voices = _known(data.get("voices", {}), "voices", _TABLES["voices"], path)
    candidate = dict(rig=rig.get("preset", lab.rig), rig_ranges=ranges, markers=layout,
                     head=head_config, occluders=occluders, imaging=imaging, stickers=stickers,
                     voices=voices.get("ranges", lab.voices))
    try:
        return LabConfig(**candidate)
    except FacelabError as error:                   # name the file the values came from
        raise FacelabError(error.message, path=path, field=error.field) from None


def lab_config_toml(lab: LabConfig) -> str:
    """The TOML text of ``lab`` that :func:`read_lab_config` reads back to an equal value."""
    r = lab.rig_ranges
    data: dict[str, Any] = {
        "format": format_string(LAB_KIND),
        "rig": {"preset": lab.rig, "baseline_mm": list(r.baseline_mm), "focal_px": list(r.focal_px),
                "toe_in": list(r.toe_in), "resolutions": [list(s) for s in r.resolutions],
                "k1": list(r.k1)},
        "markers": {"layout": lab.markers},
        "head": {"amplitude": lab.head.amplitude, "turn_deg": list(lab.head.turn_deg),
                 "turns_per_take": lab.head.turns_per_take},
        "occluder": [{k: v for k, v in asdict(e).items() if v is not None} for e in lab.occluders],
        "lighting": asdict(lab.imaging),
        "stickers": {f.name: list(getattr(lab.stickers, f.name)) for f in fields(lab.stickers)},
        "voices": {"ranges": lab.voices},
    }
    return tomli_w.dumps(data)
