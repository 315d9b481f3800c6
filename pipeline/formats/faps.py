"""The 68 MPEG-4 FAP definitions and the FAP sequence type: the content of a ``.fap`` file.

Defines the table of the 68 FAPs (:data:`FAPS`: name, unit, direction, uni/bidirectionality,
feature point, range; MPEG4.md §3) and :class:`FapSequence`, the product of the encoder
(:mod:`pipeline.mpeg4.fap_encoder`) and of the ``.fap`` reader (:mod:`pipeline.formats.fap`),
which the decoder (:mod:`pipeline.mpeg4.fap_decoder`) consumes. The units the translational
FAPs are counted in (FAPU) are :mod:`pipeline.mpeg4.fapu`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError

#: The FAP count of MPEG-4 (FAP 1 = viseme, FAP 2 = expression, 3–68 low-level).
N_FAPS = 68
#: Angle unit of rotational FAPs, radians.
AU_RAD = 1e-5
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
