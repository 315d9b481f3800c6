"""MPEG-4 face animation units (FAPU) of a neutral face.

Consumes the neutral face — feature-point positions in the head frame (FORMATS.md: +x toward
the face's own left, +y up, +z toward the viewer, mm) — and produces :class:`FAPU`, the five
key distances (ES0, ENS0, MNS0, MW0, IRISD0) whose 1/1024 is the unit of the translational
FAPs (MPEG4.md §2). The table of the 68 FAPs and the FAP sequence type are
:mod:`pipeline.formats.faps`.

Where the neutral face lacks the feature points a distance is defined on (the paper's markers
have no eyes and no 9.15), the distance comes from documented proxies
(:func:`fapu_from_feature_points`), or from a value the user measured by hand, as the paper did.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.faps import AU_RAD, FAPS

#: FAPU = FAPU0 / 1024.
FAPU_DIVISOR = 1024.0
FAPU_NAMES = ("ES", "ENS", "MNS", "MW", "IRISD")

@dataclass(frozen=True)
class FAPU:
    """The five FAPU0 distances of a neutral face, mm; the FAPU is each / 1024.

    Attributes
    ----------
    es0_mm : eye separation, 3.5–3.6 (pupils), x.
    ens0_mm : eye–nose separation, eye line (3.5/3.6) to 9.15, y.
    mns0_mm : mouth–nose separation, 9.15 to 2.2, y.
    mw0_mm : mouth width, 8.3–8.4, x.
    irisd0_mm : iris diameter = neutral lid gap, 3.1–3.3, y.
    estimated : names of the distances that came from a proxy, not from their own feature
        points (``("ES", "ENS", "IRISD")``); see :func:`fapu_from_feature_points`.
    """
    es0_mm: float
    ens0_mm: float
    mns0_mm: float
    mw0_mm: float
    irisd0_mm: float
    estimated: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in FAPU_NAMES:
            value = getattr(self, f"{name.lower()}0_mm")
            if not (np.isfinite(value) and value > 0):
                raise FacelabError(f"{name}0 is {value!r} mm; a FAPU distance must be positive",
                                   field="FAPU")

    def unit_mm(self, unit: str) -> float:
        """FAPU in mm for ``"ES" "ENS" "MNS" "MW" "IRISD"`` (FAPU0 / 1024)."""
        if unit not in FAPU_NAMES:
            raise KeyError(unit)
        return float(getattr(self, f"{unit.lower()}0_mm")) / FAPU_DIVISOR

    def scale_per_fap(self) -> np.ndarray:
        """(68,) size of one FAP unit: mm for translations, radians for rotations (1e-5),
        NaN for FAPs 1 and 2."""
        return np.array([AU_RAD if f.unit == "AU" else np.nan if not f.unit
                         else self.unit_mm(f.unit) for f in FAPS])


# --- FAPU from a neutral face ------------------------------------------------------------

#: Adult anthropometric ratios to the mouth width used when a face has no points for a
#: distance (Farkas-style means: mouth width ≈ 52 mm, pupils ≈ 63 mm apart, pupil line to
#: subnasale ≈ 47 mm, subnasale to stomion ≈ 21 mm, iris ≈ 11.5 mm).
RATIO_TO_MW0 = {"ES": 1.21, "ENS": 0.90, "MNS": 0.40, "IRISD": 0.22}


def _first(points: dict, ids: tuple[str, ...]) -> np.ndarray | None:
    """Mean of the listed points if all are present and finite, else None."""
    if not all(i in points and np.all(np.isfinite(points[i])) for i in ids):
        return None
    return np.mean([np.asarray(points[i], dtype=float) for i in ids], axis=0)


def _find(points: dict, options: tuple[tuple[str, ...], ...]) -> tuple[np.ndarray | None, bool]:
    """The first option whose points exist; and whether it was not the first choice."""
    for k, ids in enumerate(options):
        p = _first(points, ids)
        if p is not None:
            return p, k > 0
    return None, True


def fapu_from_feature_points(points: dict[str, np.ndarray], *, es0_mm: float | None = None,
                             ens0_mm: float | None = None, mns0_mm: float | None = None,
                             mw0_mm: float | None = None, irisd0_mm: float | None = None) -> FAPU:
    """FAPU of a neutral face from its feature points (MPEG4.md §2, axis-aligned definitions).

    Parameters
    ----------
    points : feature point id (``"8.3"``) → (3,) neutral position, head frame, mm.
    es0_mm, ens0_mm, mns0_mm, mw0_mm, irisd0_mm : distances measured by hand, mm; each one
        given replaces the computed value.

    Returns
    -------
    FAPU
        ``estimated`` lists the distances not computed from their standard points. Proxies:
        mouth corners 2.4/2.5 for 8.3/8.4; the nose wings 9.1/9.2 for 9.15; outer upper lip
        8.1 for 2.2; the eye corners 3.7/3.11 and 3.8/3.12 for the pupils; and, failing
        points, :data:`RATIO_TO_MW0` times the mouth width.
    """
    given = {"ES": es0_mm, "ENS": ens0_mm, "MNS": mns0_mm, "MW": mw0_mm, "IRISD": irisd0_mm}
    estimated: set[str] = set()
    left, e1 = _find(points, (("8.3",), ("2.4",)))
    right, e2 = _find(points, (("8.4",), ("2.5",)))
    eye_l, e3 = _find(points, (("3.5",), ("3.7", "3.11")))
    eye_r, e4 = _find(points, (("3.6",), ("3.8", "3.12")))
    nose, e5 = _find(points, (("9.15",), ("9.1", "9.2")))
    lip, e6 = _find(points, (("2.2",), ("8.1",)))
    lid_t, e7 = _find(points, (("3.1",), ("3.2",)))
    lid_b, e8 = _find(points, (("3.3",), ("3.4",)))
    mw = given["MW"]
    if mw is None:
        if left is None or right is None:
            raise FacelabError("the neutral face has no lip corners (8.3/8.4 or 2.4/2.5) to "
                               "measure the mouth width MW0; give it by hand", field="FAPU")
        mw = abs(left[0] - right[0])
        if e1 or e2:
            estimated.add("MW")
    value: dict[str, float] = {"MW": mw}
    computed = {
        "ES": None if eye_l is None or eye_r is None else (abs(eye_l[0] - eye_r[0]), e3 or e4),
        "ENS": None if eye_l is None or eye_r is None or nose is None else
        (abs((eye_l[1] + eye_r[1]) / 2 - nose[1]), e3 or e4 or e5),
        "MNS": None if nose is None or lip is None else (abs(nose[1] - lip[1]), e5 or e6),
        "IRISD": None if lid_t is None or lid_b is None else (abs(lid_t[1] - lid_b[1]), e7 or e8),
    }
    for name, found in computed.items():
        measured = given[name]
        if measured is not None:
            value[name] = measured
            continue
        if found is None or not found[0] > 0:
            value[name] = RATIO_TO_MW0[name] * mw
            estimated.add(name)
        else:
            value[name] = found[0]
            if found[1]:
                estimated.add(name)
    return FAPU(es0_mm=float(value["ES"]), ens0_mm=float(value["ENS"]),
                mns0_mm=float(value["MNS"]), mw0_mm=float(value["MW"]),
                irisd0_mm=float(value["IRISD"]),
                estimated=tuple(n for n in FAPU_NAMES if n in estimated))


def compute_fapu(neutral_positions_mm: np.ndarray | None, layout, *,
                 labels: tuple[str, ...] | None = None, **measured_mm: float) -> FAPU:
    """FAPU of the neutral face: measured markers first, the layout's neutral positions where a
    marker is not measured.

    Parameters
    ----------
    neutral_positions_mm : (M, 3) or (T, M, 3) neutral-face positions, head frame, mm (the
        per-marker median over frames is used; NaN = not measured), or None for the layout
        alone.
    layout : :class:`pipeline.formats.markers.MarkerLayout` — which marker sits on which
        feature point.
    labels : (M,) marker names of the columns of ``neutral_positions_mm``; default the layout's.
    **measured_mm : ``es0_mm`` … ``irisd0_mm`` measured by hand (see
        :func:`fapu_from_feature_points`).
    """
    points = feature_points(neutral_positions_mm, layout, labels=labels)
    return fapu_from_feature_points(points, **measured_mm)


def neutral_frame(positions_mm: np.ndarray) -> np.ndarray:
    """(M, 3) per-marker median of (T, M, 3) or (M, 3) neutral positions, NaN where never seen."""
    pos = np.asarray(positions_mm, dtype=float)
    if pos.ndim == 2:
        return pos
    if pos.ndim != 3 or pos.shape[-1] != 3 or pos.shape[0] == 0:
        raise FacelabError(f"neutral positions have shape {pos.shape}; expected (T, M, 3)",
                           field="neutral")
    out = np.full(pos.shape[1:], np.nan)
    seen = np.isfinite(pos).all(axis=2).any(axis=0)
    if seen.any():
        out[seen] = np.nanmedian(pos[:, seen], axis=0)
    return out


def feature_points(neutral_positions_mm: np.ndarray | None, layout, *,
                   labels: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """Feature point id → (3,) neutral position, mm: measured where finite, else the layout's."""
    names = tuple(layout.names if labels is None else labels)
    measured = None
    if neutral_positions_mm is not None:
        measured = neutral_frame(neutral_positions_mm)
        if measured.shape != (len(names), 3):
            raise FacelabError(f"neutral positions have {measured.shape[0]} markers; the labels "
                               f"name {len(names)}", field="neutral")
    points = {}
    for marker in layout.markers:
        if not marker.fdp:
            continue
        p = np.asarray(marker.neutral_mm, dtype=float)
        if measured is not None and marker.name in names:
            q = measured[names.index(marker.name)]
            if np.all(np.isfinite(q)):
                p = q
        points[marker.fdp] = p
    return points
