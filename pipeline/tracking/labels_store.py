"""Marker labels that a person set (or confirmed) on one frame of a take, saved as they change.

Tracking starts from the labeled frame (any frame of the take; forward to the end and back
to frame 0), so the file records which frame it is.

Consumes an automatic :class:`pipeline.tracking.auto_labeling.Labeling` (or nothing) and small edits a person
makes; produces :class:`FrameLabels`, saved as ``OUT/NAME.labels.json`` (format
``facelab-labels/1``) beside the take's tracking results, and turned back into a
:class:`~pipeline.tracking.auto_labeling.Labeling` for ``pipeline.tracking.take_tracking.track_take(labeling=...)``.

Edits are small invertible values (:class:`LabelEdit`, a tuple of :class:`PointChange`):
:func:`apply_edit` applies one and returns the inverse, so an undo stack only keeps edits.
Builders: :func:`assign_edit` (give a clicked candidate a marker name; a marker that held the
same candidate loses it), :func:`swap_edit` (exchange two markers' positions) and
:func:`absent_edit` (mark a marker absent). :class:`ReplaceLabels` replaces the labels as a
whole — e.g. by the automatic labels of another frame, which then becomes the labeled frame;
its inverse gives the old labels back.

JSON layout::

    {"format": "facelab-labels/1", "recording": "...", "frame": 0,
     "markers": [{"name": "lip_upper_mid", "left": [x, y] | null, "right": [x, y] | null,
                  "confidence": 0.93, "manual": [false, true]}, ...]}

Pixel positions are distorted image pixels (OpenCV convention); ``null`` means absent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.versioned import read_json_document, write_json_document
from pipeline.tracking.auto_labeling import Labeling

#: The kind of the labels file: ``format = "facelab-labels/1"``.
KIND = "labels"
CAMERAS = ("left", "right")


@dataclass(frozen=True)
class FrameLabels:
    """Marker labels of one stereo frame pair.

    Attributes
    ----------
    names : (M,) marker names, layout order.
    px : (2, M, 2) float64 distorted pixel positions (camera 0 = left, 1 = right); NaN = absent.
    confidence : (M,) float64 0–1; automatic labeling confidence, 1 once a person set it.
    manual : (2, M) bool, True where a person set (or cleared) the position.
    frame : frame index (0-based) the labels belong to; tracking starts from it.
    recording : the recording folder ("" when unknown).
    """
    names: tuple[str, ...]
    px: np.ndarray
    confidence: np.ndarray
    manual: np.ndarray
    frame: int = 0
    recording: str = ""

    @property
    def labeled(self) -> np.ndarray:
        """(2, M) bool: labeled in the left (row 0) and right (row 1) camera."""
        return np.isfinite(self.px).all(axis=2)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise FacelabError(f"{name!r} is not a marker of the layout", field="marker") from None


@dataclass(frozen=True)
class PointChange:
    """Set marker ``marker`` in camera ``camera`` to ``xy_px`` (None = absent)."""
    camera: int
    marker: int
    xy_px: tuple[float, float] | None
    manual: bool = True
    confidence: float = 1.0


@dataclass(frozen=True)
class LabelEdit:
    """One undo step: several point changes applied together, with a description."""
    changes: tuple[PointChange, ...]
    text: str = ""


def empty_labels(names, *, frame: int = 0, recording: str = "") -> FrameLabels:
    """Labels with every marker absent."""
    m = len(names)
    return FrameLabels(tuple(names), np.full((2, m, 2), np.nan), np.zeros(m),
                       np.zeros((2, m), bool), int(frame), str(recording))


def from_labeling(labeling, names, *, frame: int = 0, recording: str = "") -> FrameLabels:
    """FrameLabels of an automatic :class:`~pipeline.tracking.auto_labeling.Labeling` (nothing manual)."""
    px = np.stack([np.asarray(labeling.left_px, float), np.asarray(labeling.right_px, float)])
    if px.shape != (2, len(names), 2):
        raise FacelabError(f"labels {px.shape[1]} markers; the layout has {len(names)}",
                           field="labeling")
    return FrameLabels(tuple(names), px, np.asarray(labeling.confidence, float).copy(),
                       np.zeros((2, len(names)), bool), int(frame), str(recording))


def to_labeling(labels: FrameLabels):
    """A :class:`~pipeline.tracking.auto_labeling.Labeling` for ``track_take(labeling=...)``.

    The head pose is unknown (NaN) and candidate indices are -1: tracking needs only the
    positions and confidences. The labels' frame is ``labels.frame``: pass it on as
    ``track_take(..., start_frame=labels.frame)``.
    """

    m = len(labels.names)
    labeled = labels.labeled
    seen_by_both = np.all(labeled, axis=0)
    unlabeled = tuple(n for n, ok in zip(labels.names, seen_by_both) if not ok)
    conf = np.where(labeled.any(axis=0), labels.confidence, 0.0)
    return Labeling(left_px=labels.px[0].copy(), right_px=labels.px[1].copy(), confidence=conf,
                    unlabeled=unlabeled, R_head=np.full((3, 3), np.nan), t_head_mm=np.full(3, np.nan),
                    scale=float("nan"), residual_mm=float("nan"), distance_mm=np.full(m, np.nan),
                    left_index=np.full(m, -1), right_index=np.full(m, -1))


# ----------------------------------------------------------------------------- edits
def _check_change(labels: FrameLabels, change: PointChange) -> None:
    if change.camera not in (0, 1):
        raise FacelabError(f"is {change.camera!r}; expected 0 (left) or 1 (right)", field="camera")
    if not 0 <= change.marker < len(labels.names):
        raise FacelabError(f"is {change.marker!r}; the layout has {len(labels.names)} markers",
                           field="marker")


@dataclass(frozen=True, eq=False)
class ReplaceLabels:
    """One undo step that replaces the labels as a whole (their frame included)."""
    labels: FrameLabels
    text: str = ""


def apply_edit(labels: FrameLabels, edit: LabelEdit | ReplaceLabels
               ) -> tuple[FrameLabels, LabelEdit | ReplaceLabels]:
    """Apply ``edit``; return the new labels and the edit that undoes it.

    ``apply_edit(*apply_edit(labels, edit))`` gives back ``labels``, values, flags and frame.
    """
    if isinstance(edit, ReplaceLabels):
        if edit.labels.names != labels.names:
            raise FacelabError(f"label markers {', '.join(edit.labels.names)}; these labels have "
                               f"{', '.join(labels.names)}", field="markers")
        return edit.labels, ReplaceLabels(labels, edit.text)
    px, conf, manual = labels.px.copy(), labels.confidence.copy(), labels.manual.copy()
    inverse = []
    for change in edit.changes:
        _check_change(labels, change)
        c, m = change.camera, change.marker
        old = px[c, m]
        inverse.append(PointChange(c, m, (float(old[0]), float(old[1])) if np.isfinite(old).all()
                                   else None, bool(manual[c, m]), float(conf[m])))
        px[c, m] = change.xy_px if change.xy_px is not None else (np.nan, np.nan)
        manual[c, m] = change.manual
        conf[m] = change.confidence
    new = replace(labels, px=px, confidence=conf, manual=manual)
    return new, LabelEdit(tuple(reversed(inverse)), edit.text)


def _near(labels: FrameLabels, camera: int, xy, tolerance_px: float) -> list[int]:
    d = np.linalg.norm(labels.px[camera] - np.asarray(xy, float), axis=1)
    return [int(i) for i in np.flatnonzero(np.nan_to_num(d, nan=np.inf) <= tolerance_px)]


def assign_edit(labels: FrameLabels, camera: int, marker: int | str, xy_px, *,
                tolerance_px: float = 1.0) -> LabelEdit:
    """Give the candidate at ``xy_px`` in ``camera`` the marker ``marker``.

    A marker that sat on the same candidate (within ``tolerance_px``) becomes absent there,
    since a candidate is one sticker.
    """
    m = labels.index(marker) if isinstance(marker, str) else int(marker)
    x, y = (float(v) for v in xy_px)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise FacelabError(f"is ({x}, {y}); expected finite pixels", field="xy_px")
    changes = [PointChange(camera, other, None) for other in _near(labels, camera, (x, y),
                                                                   tolerance_px) if other != m]
    changes.append(PointChange(camera, m, (x, y)))
    return LabelEdit(tuple(changes), f"label {CAMERAS[camera]} candidate as {labels.names[m]}")


def point_xy(labels: FrameLabels, camera: int, marker: int):
    p = labels.px[camera, marker]
    return (float(p[0]), float(p[1])) if np.isfinite(p).all() else None


def swap_edit(labels: FrameLabels, a: int | str, b: int | str, *,
              cameras: tuple[int, ...] = (0, 1)) -> LabelEdit:
    """Exchange the positions of markers ``a`` and ``b`` in ``cameras`` (a label swap)."""
    a = labels.index(a) if isinstance(a, str) else int(a)
    b = labels.index(b) if isinstance(b, str) else int(b)
    if a == b:
        raise FacelabError(f"swapping {labels.names[a]!r} with itself", field="marker")
    changes = []
    for c in cameras:
        changes += [PointChange(c, a, point_xy(labels, c, b)), PointChange(c, b, point_xy(labels, c, a))]
    return LabelEdit(tuple(changes), f"swap {labels.names[a]} and {labels.names[b]}")


def absent_edit(labels: FrameLabels, marker: int | str, *,
                cameras: tuple[int, ...] = (0, 1)) -> LabelEdit:
    """Mark ``marker`` absent in ``cameras`` (it is not seen, or not to be tracked)."""
    m = labels.index(marker) if isinstance(marker, str) else int(marker)
    return LabelEdit(tuple(PointChange(c, m, None) for c in cameras),
                     f"mark {labels.names[m]} absent")


# ----------------------------------------------------------------------------- files
def labels_path(out_dir: str | Path, name: str) -> Path:
    """``OUT/NAME.labels.json``."""
    return Path(out_dir) / f"{name}.labels.json"


def _point(p: np.ndarray):
    return [float(p[0]), float(p[1])] if np.isfinite(p).all() else None


def write_labels(labels: FrameLabels, path: str | Path) -> None:
    """Write ``labels`` to ``path`` (JSON, atomically)."""
    markers = [{"name": n, "left": _point(labels.px[0, m]), "right": _point(labels.px[1, m]),
                "confidence": float(labels.confidence[m]),
                "manual": [bool(labels.manual[0, m]), bool(labels.manual[1, m])]}
               for m, n in enumerate(labels.names)]
    write_json_document(path, KIND, {"recording": labels.recording, "frame": int(labels.frame),
                                     "markers": markers})


def _read_point(value, path: Path, field: str) -> tuple[float, float]:
    if value is None:
        return (math.nan, math.nan)
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)):
        raise FacelabError(f"is {value!r}; expected [x, y] in pixels or null", path=path, field=field)
    return float(value[0]), float(value[1])


def read_labels(path: str | Path, *, names=None) -> FrameLabels:
    """Read what :func:`write_labels` wrote; ``names`` (the layout's) must match when given."""
    path = Path(path)
    info = read_json_document(path, KIND, what="labels file")
    entries = info.get("markers")
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        raise FacelabError("has no marker list (a list of objects)", path=path, field="markers")
    found = tuple(str(e.get("name", "")) for e in entries)
    if names is not None and tuple(names) != found:
        raise FacelabError(f"labels markers {', '.join(found)}; the layout has "
                           f"{', '.join(names)}", path=path, field="markers")
    px = np.array([[_read_point(e.get(side), path, f"marker {e.get('name')!r}: {side}")
                    for e in entries] for side in CAMERAS])
    manual = np.array([[bool(e.get("manual", [False, False])[c]) for e in entries] for c in (0, 1)])
    conf = np.array([float(e.get("confidence", 0.0)) for e in entries])
    return FrameLabels(found, px, conf, manual, int(info.get("frame", 0)),
                       str(info.get("recording", "")))
