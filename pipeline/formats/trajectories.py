"""Marker trajectories (FORMATS.md §4): C3D files via ezc3d, and the ``*.quality.csv`` companion.

Consumes and produces :class:`Trajectories` (positions in mm, NaN where missing; frame k is
at k / rate_hz seconds on the audio clock) and :class:`Quality` (per frame and marker: the
tracking score, the stereo reprojection error and where the value came from).
``NAME.raw.c3d`` holds rig-frame data, ``NAME.c3d`` head-frame data; the format is the same.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import ezc3d
import numpy as np

from pipeline.core.atomic import atomic_path, write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.c3d_check import MAX_FRAMES, C3DLayout, check_c3d_bytes
from pipeline.formats.common import csv_text, read_csv_rows, require_file

QUALITY_HEADER = ["frame", "marker", "score", "reproj_px", "source"]
SOURCES = ("tracked", "manual", "interpolated", "missing")
_UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: A quality file may leave out samples (they are missing), but declares at most this many
#: frame × marker samples per row it holds: a bound on the memory a small file can ask for.
_SAMPLES_PER_ROW = 16


@dataclass(frozen=True)
class Trajectories:
    """Marker positions over time.

    Attributes
    ----------
    labels : (M,) marker names (``markers.toml`` names).
    positions_mm : (T, M, 3) positions, mm; NaN where a sample is missing.
    rate_hz : frame rate; frame k is at k / rate_hz seconds.
    """
    labels: tuple[str, ...]
    positions_mm: np.ndarray
    rate_hz: float

    @property
    def times_s(self) -> np.ndarray:
        """(T,) time of each frame, seconds."""
        return np.arange(self.positions_mm.shape[0]) / self.rate_hz


@dataclass(frozen=True)
class Quality:
    """Per-sample tracking quality; all arrays (T, M), markers in ``labels`` order.

    ``score``: normalised cross-correlation 0–1 (NaN unknown); ``reproj_px``: stereo
    reprojection error, pixels (NaN unknown); ``source``: one of :data:`SOURCES`.
    """
    score: np.ndarray
    reproj_px: np.ndarray
    source: np.ndarray
    labels: tuple[str, ...] = ()


def check_trajectories(traj: Trajectories, *, path: str | PathLike | None = None) -> None:
    """Refuse a wrong shape, a non-positive rate, or repeated / bad labels."""
    p = np.asarray(traj.positions_mm)
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[1] != len(traj.labels):
        raise FacelabError(f"positions have shape {p.shape}; expected (T, {len(traj.labels)}, 3) "
                           f"for {len(traj.labels)} labels", path=path, field="POINT:DATA")
    if not (np.isfinite(traj.rate_hz) and traj.rate_hz > 0):
        raise FacelabError(f"is {traj.rate_hz!r}; expected a rate > 0 Hz", path=path, field="POINT:RATE")
    if len(set(traj.labels)) != len(traj.labels) or not all(isinstance(s, str) and s.strip()
                                                            for s in traj.labels):
        raise FacelabError(f"labels {list(traj.labels)!r} must be unique non-empty names",
                           path=path, field="POINT:LABELS")
    if np.any(np.isinf(p)):
        raise FacelabError("contains infinite values (use NaN for missing)", path=path, field="POINT:DATA")


def write_c3d(traj: Trajectories, path: str | PathLike) -> None:
    """Write a C3D file: POINT:LABELS, POINT:UNITS = mm, POINT:RATE; NaN samples get residual −1."""
    path = Path(path)
    check_trajectories(traj, path=path)
    p = np.asarray(traj.positions_mm, dtype=float)
    n_frames, n_markers, _ = p.shape
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(traj.rate_hz)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(traj.labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, n_markers, n_frames))
    points[:3] = p.transpose(2, 1, 0)
    missing = np.isnan(points[:3]).any(axis=0)                  # (M, T)
    points[:3, missing] = np.nan
    residuals = np.where(missing, -1.0, 0.0)[None]              # (1, M, T)
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {"residuals": residuals,
                                  "camera_masks": np.zeros((7, n_markers, n_frames), dtype=bool)}
    with atomic_path(path) as tmp:
        c3d.write(str(tmp))


def _text_values(layout: C3DLayout, name: str) -> list[str]:
    """The strings of ``POINT:<name>`` (with ``<name>2``, ``<name>3`` … for > 255 points)."""
    group = layout.parameters["POINT"]
    values: list[str] = []
    for key in (name, *(f"{name}{k}" for k in range(2, 100))):
        if key not in group:
            break
        if group[key].type != -1:
            raise FacelabError("must hold text", field=f"POINT:{key}")
        values += [str(v).strip() for v in group[key].values]
    return values


def read_c3d(path: str | PathLike) -> Trajectories:
    """Read a C3D file's points as :class:`Trajectories` in mm (m and cm are converted).

    Samples with a negative residual (the C3D mark for invalid) become NaN. The header and
    parameters are checked by :func:`pipeline.formats.c3d_check.check_c3d_bytes` before ezc3d
    sees the file (ezc3d can crash on a bad one), and the file must hold every frame it declares.

    Raises
    ------
    FacelabError
        Not a C3D file, a malformed header or parameter section, a file cut short, units other
        than mm / cm / m, labels that do not match the points, or a rate ≤ 0.
    """
    path = require_file(path, what="C3D file")
    try:
        layout = check_c3d_bytes(path.read_bytes(), path=path)
    except OSError as exc:
        raise FacelabError(f"cannot be read ({exc.strerror or exc})", path=path) from None
    try:
        units = _text_values(layout, "UNITS")
        labels = _text_values(layout, "LABELS")
    except FacelabError as exc:
        raise FacelabError(exc.message, path=path, field=exc.field) from None
    unit = units[0] if units else ""
    if unit not in _UNIT_TO_MM:
        raise FacelabError(f"is {unit!r}; expected 'mm'", path=path, field="POINT:UNITS")
    if len(labels) < layout.n_points:
        raise FacelabError(f"has {len(labels)} labels for {layout.n_points} points", path=path,
                           field="POINT:LABELS")
    labels = labels[:layout.n_points]
    try:
        c3d = ezc3d.c3d(str(path))
        points = np.asarray(c3d["data"]["points"], dtype=float)      # (4, M, T)
        residuals = c3d["data"]["meta_points"].get("residuals")
    except Exception as exc:  # noqa: BLE001 - ezc3d raises many kinds on input it refuses
        raise FacelabError(f"cannot be read as C3D: {exc}", path=path) from None
    if points.ndim != 3 or points.shape[:2] != (4, layout.n_points) or points.shape[2] != layout.n_frames:
        raise FacelabError(f"holds points of shape {points.shape}; the header and parameters declare "
                           f"{layout.n_points} points × {layout.n_frames} frames", path=path,
                           field="POINT:DATA")
    positions = points[:3].transpose(2, 1, 0) * _UNIT_TO_MM[unit]   # (T, M, 3)
    if residuals is not None and np.size(residuals):
        residuals = np.asarray(residuals, dtype=float)
        if residuals.shape != (1, layout.n_points, layout.n_frames):
            raise FacelabError(f"residuals have shape {residuals.shape}; expected (1, "
                               f"{layout.n_points}, {layout.n_frames})", path=path, field="POINT:DATA")
        positions[residuals[0].T < 0] = np.nan
    positions[~np.isfinite(positions)] = np.nan
    traj = Trajectories(labels=tuple(labels), positions_mm=positions, rate_hz=layout.point_rate_hz)
    check_trajectories(traj, path=path)
    return traj


def check_quality(quality: Quality, *, path: str | PathLike | None = None) -> None:
    """Refuse arrays of different shapes, scores outside 0–1, or unknown sources."""
    shape = np.shape(quality.score)
    if len(shape) != 2 or np.shape(quality.reproj_px) != shape or np.shape(quality.source) != shape:
        raise FacelabError(f"score, reproj_px and source have shapes {np.shape(quality.score)}, "
                           f"{np.shape(quality.reproj_px)}, {np.shape(quality.source)}; expected the "
                           f"same (T, M)", path=path)
    if quality.labels and len(quality.labels) != shape[1]:
        raise FacelabError(f"has {len(quality.labels)} labels for {shape[1]} markers", path=path)
    score = np.asarray(quality.score, dtype=float)
    if np.any((score < 0) | (score > 1)):
        raise FacelabError(f"score {score[(score < 0) | (score > 1)][0]!r} is outside 0–1",
                           path=path, field="score")
    bad = ~np.isin(np.asarray(quality.source, dtype=str), SOURCES)
    if np.any(bad):
        raise FacelabError(f"source {np.asarray(quality.source)[bad][0]!r} is not one of "
                           f"{', '.join(SOURCES)}", path=path, field="source")


def _cell(value: float) -> str:
    return "" if np.isnan(value) else repr(float(value))


def write_quality_csv(quality: Quality, path: str | PathLike, *,
                      labels: tuple[str, ...] | None = None) -> None:
    """Write ``NAME.quality.csv`` (one row per frame and marker, frame-major), atomically.

    ``labels`` (M,) defaults to ``quality.labels``. NaN scores / errors are written as empty cells.
    """
    labels = tuple(labels if labels is not None else quality.labels)
    check_quality(Quality(quality.score, quality.reproj_px, quality.source, labels), path=path)
    if not labels:
        raise FacelabError("needs the marker labels", path=path, field="marker")
    score = np.asarray(quality.score, dtype=float)
    reproj = np.asarray(quality.reproj_px, dtype=float)
    source = np.asarray(quality.source, dtype=str)
    rows = ((t, name, _cell(score[t, m]), _cell(reproj[t, m]), source[t, m])
            for t in range(score.shape[0]) for m, name in enumerate(labels))
    write_text_atomic(path, csv_text(QUALITY_HEADER, rows))


def _quality_number(cell: str, column: str, path: Path, field: str) -> float:
    if cell.strip().lower() in ("", "nan"):
        return np.nan
    try:
        return float(cell)
    except ValueError:
        raise FacelabError(f"{column} is {cell!r}; expected a number or empty", path=path,
                           field=field) from None


def read_quality_csv(path: str | PathLike, *, labels: tuple[str, ...] | None = None) -> Quality:
    """Read ``NAME.quality.csv``.

    Markers are ordered as ``labels`` when given (a row naming another marker is refused),
    else in order of first appearance. Pairs without a row are ``missing`` with NaN values;
    frame numbers are at most :data:`~pipeline.formats.c3d_check.MAX_FRAMES`, and a file leaves
    out at most 15 of every 16 samples (so a small file cannot ask for gigabytes).
    """
    path = Path(path)
    rows = read_csv_rows(path, QUALITY_HEADER)
    order = list(labels) if labels is not None else list(dict.fromkeys(r[1].strip() for _, r in rows))
    index = {name: m for m, name in enumerate(order)}
    parsed = []
    for line, row in rows:
        field = f"line {line}"
        try:
            frame = int(row[0])
        except ValueError:
            raise FacelabError(f"frame is {row[0]!r}; expected an integer", path=path, field=field) from None
        name = row[1].strip()
        if frame < 0 or name not in index:
            raise FacelabError(f"frame {row[0]!r} / marker {name!r} is not a frame ≥ 0 of a known marker",
                               path=path, field=field)
        parsed.append((frame, index[name], _quality_number(row[2], "score", path, field),
                       _quality_number(row[3], "reproj_px", path, field), row[4].strip(), field))
    n_frames = 1 + max((p[0] for p in parsed), default=-1)
    if n_frames * len(order) > _SAMPLES_PER_ROW * len(parsed) + 4096 or n_frames > MAX_FRAMES:
        frame, field = max((p[0], p[5]) for p in parsed)
        raise FacelabError(f"frame {frame} is far beyond the {len(parsed)} rows of the file (a file may leave "
                           f"out samples, but at most {_SAMPLES_PER_ROW - 1} of every {_SAMPLES_PER_ROW})",
                           path=path, field=field)
    shape = (n_frames, len(order))
    score, reproj = np.full(shape, np.nan), np.full(shape, np.nan)
    source = np.full(shape, "missing", dtype=object)
    for frame, m, s, r, src, field in parsed:
        if src not in SOURCES:
            raise FacelabError(f"source {src!r} is not one of {', '.join(SOURCES)}", path=path, field=field)
        score[frame, m], reproj[frame, m], source[frame, m] = s, r, src
    quality = Quality(score=score, reproj_px=reproj, source=source.astype(str), labels=tuple(order))
    check_quality(quality, path=path)
    return quality
