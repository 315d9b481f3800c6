"""MPEG-4 face animation units (FAPU), the 68 FAP definitions and the FAP sequence type.

Consumes the neutral face — feature-point positions in the head frame (FORMATS.md: +x toward
the face's own left, +y up, +z toward the viewer, mm) — and produces :class:`FAPU`, the five
key distances (ES0, ENS0, MNS0, MW0, IRISD0) whose 1/1024 is the unit of the translational
FAPs (MPEG4.md §2). Also defines the table of the 68 FAPs (:data:`FAPS`: name, unit,
direction, uni/bidirectionality, feature point, range; MPEG4.md §3) and :class:`FapSequence`,
the product of the encoder (:mod:`pipeline.mpeg4.fap_encoder`) and of the ``.fap`` reader
(:mod:`pipeline.formats.fap`), which the decoder consumes.

Where the neutral face lacks the feature points a distance is defined on (the paper's markers
have no eyes and no 9.15), the distance comes from documented proxies
(:func:`fapu_from_feature_points`), or from a value the user measured by hand, as the paper did.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError

#: The FAP count of MPEG-4 (FAP 1 = viseme, FAP 2 = expression, 3–68 low-level).
N_FAPS = 68
#: Angle unit of rotational FAPs, radians.
AU_RAD = 1e-5
#: FAPU = FAPU0 / 1024.
FAPU_DIVISOR = 1024.0
FAPU_NAMES = ("ES", "ENS", "MNS", "MW", "IRISD")

_DIRS = {"left": (1.0, 0.0, 0.0), "right": (-1.0, 0.0, 0.0), "up": (0.0, 1.0, 0.0),
         "down": (0.0, -1.0, 0.0), "forward": (0.0, 0.0, 1.0), "none": (0.0, 0.0, 0.0)}


@dataclass(frozen=True)
class FapDefinition:
    """One row of MPEG-4's FAP table (MPEG4.md §3).

    Attributes
    ----------
    number : 1–68.
    name : the standard name (``open_jaw``).
    unit : ``"ES" "ENS" "MNS" "MW" "IRISD"`` (translation, FAPU), ``"AU"`` (rotation, 1e-5 rad),
        or ``""`` (FAPs 1 and 2, high level).
    unidirectional : True where only values >= 0 are allowed (FAPs 3, 14, 41, 42, 47).
    direction : (3,) unit vector of the positive motion of the feature point in the head frame
        (translations; for rotations and pupil scaling the zero vector).
    fdp : the feature point it moves (``"2.1"``), ``""`` for none.
    max_value : the largest magnitude a facelab file holds, FAP units: I-frame max of the
        standard for translations; I max × quantiser step for rotations (MPEG4.md §3).
    """
    number: int
    name: str
    unit: str
    unidirectional: bool
    direction: tuple[float, float, float]
    fdp: str
    max_value: int


def _row(number, name, unit, u, direction, fdp, i_max, qs=1):
    return FapDefinition(number, name, unit, u == "U", _DIRS[direction], fdp,
                         int(i_max * (qs if unit == "AU" else 1)))


#: The 68 FAPs, index k holds FAP k + 1.
FAPS: tuple[FapDefinition, ...] = (
    FapDefinition(1, "viseme", "", False, _DIRS["none"], "", 63),
    FapDefinition(2, "expression", "", False, _DIRS["none"], "", 63),
    _row(3, "open_jaw", "MNS", "U", "down", "2.1", 1080),
    _row(4, "lower_t_midlip", "MNS", "B", "down", "2.2", 600),
    _row(5, "raise_b_midlip", "MNS", "B", "up", "2.3", 1860),
    _row(6, "stretch_l_cornerlip", "MW", "B", "left", "2.4", 600),
    _row(7, "stretch_r_cornerlip", "MW", "B", "right", "2.5", 600),
    _row(8, "lower_t_lip_lm", "MNS", "B", "down", "2.6", 600),
    _row(9, "lower_t_lip_rm", "MNS", "B", "down", "2.7", 600),
    _row(10, "raise_b_lip_lm", "MNS", "B", "up", "2.8", 1860),
    _row(11, "raise_b_lip_rm", "MNS", "B", "up", "2.9", 1860),
    _row(12, "raise_l_cornerlip", "MNS", "B", "up", "2.4", 600),
    _row(13, "raise_r_cornerlip", "MNS", "B", "up", "2.5", 600),
    _row(14, "thrust_jaw", "MNS", "U", "forward", "2.1", 600),
    _row(15, "shift_jaw", "MW", "B", "right", "2.1", 1080),
    _row(16, "push_b_lip", "MNS", "B", "forward", "2.3", 1080),
    _row(17, "push_t_lip", "MNS", "B", "forward", "2.2", 1080),
    _row(18, "depress_chin", "MNS", "B", "up", "2.10", 420),
    _row(19, "close_t_l_eyelid", "IRISD", "B", "down", "3.1", 1080),
    _row(20, "close_t_r_eyelid", "IRISD", "B", "down", "3.2", 1080),
    _row(21, "close_b_l_eyelid", "IRISD", "B", "up", "3.3", 600),
    _row(22, "close_b_r_eyelid", "IRISD", "B", "up", "3.4", 600),
    _row(23, "yaw_l_eyeball", "AU", "B", "none", "3.5", 1200, 128),
    _row(24, "yaw_r_eyeball", "AU", "B", "none", "3.6", 1200, 128),
    _row(25, "pitch_l_eyeball", "AU", "B", "none", "3.5", 900, 128),
    _row(26, "pitch_r_eyeball", "AU", "B", "none", "3.6", 900, 128),
    _row(27, "thrust_l_eyeball", "ES", "B", "forward", "3.5", 600),
    _row(28, "thrust_r_eyeball", "ES", "B", "forward", "3.6", 600),
    _row(29, "dilate_l_pupil", "IRISD", "B", "none", "3.5", 420),
    _row(30, "dilate_r_pupil", "IRISD", "B", "none", "3.6", 420),
    _row(31, "raise_l_i_eyebrow", "ENS", "B", "up", "4.1", 900),
    _row(32, "raise_r_i_eyebrow", "ENS", "B", "up", "4.2", 900),
    _row(33, "raise_l_m_eyebrow", "ENS", "B", "up", "4.3", 900),
    _row(34, "raise_r_m_eyebrow", "ENS", "B", "up", "4.4", 900),
    _row(35, "raise_l_o_eyebrow", "ENS", "B", "up", "4.5", 900),
    _row(36, "raise_r_o_eyebrow", "ENS", "B", "up", "4.6", 900),
    _row(37, "squeeze_l_eyebrow", "ES", "B", "right", "4.1", 900),
    _row(38, "squeeze_r_eyebrow", "ES", "B", "left", "4.2", 900),
    _row(39, "puff_l_cheek", "ES", "B", "left", "5.1", 900),
    _row(40, "puff_r_cheek", "ES", "B", "right", "5.2", 900),
    _row(41, "lift_l_cheek", "ENS", "U", "up", "5.3", 600),
    _row(42, "lift_r_cheek", "ENS", "U", "up", "5.4", 600),
    _row(43, "shift_tongue_tip", "MW", "B", "right", "6.1", 1080),
    _row(44, "raise_tongue_tip", "MNS", "B", "up", "6.1", 1080),
    _row(45, "thrust_tongue_tip", "MW", "B", "forward", "6.1", 1080),
    _row(46, "raise_tongue", "MNS", "B", "up", "6.2", 1080),
    _row(47, "tongue_roll", "AU", "U", "none", "6.3", 300, 512),
    _row(48, "head_pitch", "AU", "B", "none", "7.1", 1860, 170),
    _row(49, "head_yaw", "AU", "B", "none", "7.1", 1860, 170),
    _row(50, "head_roll", "AU", "B", "none", "7.1", 1860, 170),
    _row(51, "lower_t_midlip_o", "MNS", "B", "down", "8.1", 600),
    _row(52, "raise_b_midlip_o", "MNS", "B", "up", "8.2", 1860),
    _row(53, "stretch_l_cornerlip_o", "MW", "B", "left", "8.3", 600),
    _row(54, "stretch_r_cornerlip_o", "MW", "B", "right", "8.4", 600),
    _row(55, "lower_t_lip_lm_o", "MNS", "B", "down", "8.5", 600),
    _row(56, "lower_t_lip_rm_o", "MNS", "B", "down", "8.6", 600),
    _row(57, "raise_b_lip_lm_o", "MNS", "B", "up", "8.7", 1860),
    _row(58, "raise_b_lip_rm_o", "MNS", "B", "up", "8.8", 1860),
    _row(59, "raise_l_cornerlip_o", "MNS", "B", "up", "8.3", 600),
    _row(60, "raise_r_cornerlip_o", "MNS", "B", "up", "8.4", 600),
    _row(61, "stretch_l_nose", "ENS", "B", "left", "9.1", 540),
    _row(62, "stretch_r_nose", "ENS", "B", "right", "9.2", 540),
    _row(63, "raise_nose", "ENS", "B", "up", "9.3", 680),
    _row(64, "bend_nose", "ENS", "B", "right", "9.3", 900),
    _row(65, "raise_l_ear", "ENS", "B", "up", "10.1", 900),
    _row(66, "raise_r_ear", "ENS", "B", "up", "10.2", 900),
    _row(67, "pull_l_ear", "ENS", "B", "left", "10.3", 900),
    _row(68, "pull_r_ear", "ENS", "B", "right", "10.4", 900),
)

#: (68,) largest magnitude per FAP; (68,) lower bound (0 for unidirectional FAPs).
FAP_MAX = np.array([f.max_value for f in FAPS], dtype=float)
FAP_MIN = np.array([0.0 if f.unidirectional else -f.max_value for f in FAPS])


def fap_by_name(name: str) -> FapDefinition:
    """The definition of the FAP called ``name`` (``"open_jaw"``)."""
    for fap in FAPS:
        if fap.name == name:
            return fap
    raise KeyError(name)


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


@dataclass(frozen=True)
class FapSequence:
    """FAP values over time.

    Attributes
    ----------
    fps : frame rate, Hz; frame k is at k / fps seconds.
    values : (T, 68) float, column j = FAP j + 1, in FAP units (FAPU for translations,
        1e-5 rad for rotations). 0 in columns whose mask is False; NaN = a missing sample of
        a present FAP. Columns 0 and 1 (viseme, expression) are always 0: see ``viseme`` /
        ``expression``.
    mask : (68,) bool, True for the FAPs the sequence carries.
    viseme : (T, 4) int (select1, select2, blend, def) where FAP 1 is present, else None.
    expression : (T, 6) int (select1, intensity1, select2, intensity2, init_face, def)
        where FAP 2 is present, else None.
    """
    fps: float
    values: np.ndarray
    mask: np.ndarray
    viseme: np.ndarray | None = None
    expression: np.ndarray | None = None

    def __post_init__(self) -> None:
        values, mask = np.asarray(self.values), np.asarray(self.mask)
        if values.ndim != 2 or values.shape[1] != N_FAPS:
            raise FacelabError(f"values have shape {values.shape}; expected (T, {N_FAPS})",
                               field="FAP sequence")
        if mask.shape != (N_FAPS,) or mask.dtype != bool:
            raise FacelabError(f"mask has shape {mask.shape} and dtype {mask.dtype}; expected "
                               f"({N_FAPS},) bool", field="FAP sequence")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise FacelabError(f"fps is {self.fps!r}; expected a positive rate",
                               field="FAP sequence")

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def times_s(self) -> np.ndarray:
        """(T,) time of each frame, s."""
        return np.arange(self.n_frames) / self.fps

    @property
    def fap_numbers(self) -> tuple[int, ...]:
        """The present FAPs, 1-based, ascending."""
        return tuple(int(i) + 1 for i in np.flatnonzero(self.mask))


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
    estimated = set()
    left, e1 = _find(points, (("8.3",), ("2.4",)))
    right, e2 = _find(points, (("8.4",), ("2.5",)))
    eye_l, e3 = _find(points, (("3.5",), ("3.7", "3.11")))
    eye_r, e4 = _find(points, (("3.6",), ("3.8", "3.12")))
    nose, e5 = _find(points, (("9.15",), ("9.1", "9.2")))
    lip, e6 = _find(points, (("2.2",), ("8.1",)))
    lid_t, e7 = _find(points, (("3.1",), ("3.2",)))
    lid_b, e8 = _find(points, (("3.3",), ("3.4",)))
    value = dict(given)
    if value["MW"] is None:
        if left is None or right is None:
            raise FacelabError("the neutral face has no lip corners (8.3/8.4 or 2.4/2.5) to "
                               "measure the mouth width MW0; give it by hand", field="FAPU")
        value["MW"] = abs(left[0] - right[0])
        if e1 or e2:
            estimated.add("MW")
    computed = {
        "ES": None if eye_l is None or eye_r is None else (abs(eye_l[0] - eye_r[0]), e3 or e4),
        "ENS": None if eye_l is None or eye_r is None or nose is None else
        (abs((eye_l[1] + eye_r[1]) / 2 - nose[1]), e3 or e4 or e5),
        "MNS": None if nose is None or lip is None else (abs(nose[1] - lip[1]), e5 or e6),
        "IRISD": None if lid_t is None or lid_b is None else (abs(lid_t[1] - lid_b[1]), e7 or e8),
    }
    for name, found in computed.items():
        if value[name] is not None:
            continue
        if found is None or not found[0] > 0:
            value[name] = RATIO_TO_MW0[name] * value["MW"]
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
