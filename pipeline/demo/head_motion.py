"""The demo lab's head motion: a realistic rigid head pose over a take, in front of the rig.

People move their heads while they speak (paper, section 2): slow postural drift, sway, small
nods and turns on emphasised words and a faint tremor. This module simulates that pose as a
smooth function of time; the renderer applies it to the head-frame marker positions, and the
pipeline's head-motion removal must undo it.

Consumes sample times (and optionally word times and emphasis); produces :class:`HeadPose`.
Rig frame = left camera (x right, y down, z forward, mm); head frame per FORMATS.md.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.core.errors import FacelabError
from pipeline.demo.rig import rig_body_frame

#: Soft limits of the simulated motion over a take: rotation (rad) and translation (mm) per axis.
MAX_ROTATION_RAD = np.deg2rad(6.0)
MAX_TRANSLATION_MM = 15.0
#: The neck pivot the head turns about, in the head frame (mm): below and behind the face.
NECK_PIVOT_MM = np.array([0.0, -130.0, -90.0])


@dataclass(frozen=True)
class HeadPose:
    """Head pose over time.

    Attributes
    ----------
    times_s : (T,) sample times, s
    rotvec : (T, 3) rotation vectors, rad, in the rig frame: the head-frame -> rig-frame
        rotation is ``R(rotvec) @ R_base`` with ``R_base`` from :func:`base_pose`
    translation_mm : (T, 3) rig-frame position of the head-frame origin, mm
    base_rotation : (3, 3) ``R_base``, or None for :func:`base_pose`'s default (a parallel rig)
    """
    times_s: np.ndarray
    rotvec: np.ndarray
    translation_mm: np.ndarray
    base_rotation: np.ndarray | None = None

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Rotation ``R`` (T, 3, 3) and translation ``t`` (T, 3): ``X_rig = R @ X_head + t``."""
        r_base = base_pose()[0] if self.base_rotation is None else self.base_rotation
        return Rotation.from_rotvec(self.rotvec).as_matrix() @ r_base, self.translation_mm.copy()


def base_pose(*, distance_mm: float = 600.0, baseline_mm: float = 200.0,
              calibration=None) -> tuple[np.ndarray, np.ndarray]:
    """The neutral pose facing the rig: ``R_base`` (3, 3) and ``t_base`` (3,), mm.

    The head-frame origin sits ``distance_mm`` in front of the middle of the baseline, on the
    line where the cameras look, and the face looks back along that line: head +x -> the
    baseline's direction (left -> right camera), head +z -> backward toward the rig, head +y
    -> up (:func:`pipeline.demo.rig.rig_body_frame`). Each camera thus sees the face turned
    by half the vergence, the left one from the face's right, the right one from its left.

    Parameters
    ----------
    distance_mm : float
        From the middle of the baseline to the head-frame origin, mm.
    baseline_mm : float
        Used without ``calibration``: an ideal parallel rig, right camera at +``baseline_mm``
        on x; then ``R_base`` maps head +x, +y, +z to rig +x, −y, −z and ``t_base`` is
        ``(baseline_mm / 2, 0, distance_mm)``.
    calibration : StereoCalibration, optional
        The (true) rig; its own geometry replaces ``baseline_mm``.
    """
    if not (np.isfinite(distance_mm) and distance_mm > 0 and np.isfinite(baseline_mm)):
        raise FacelabError(f"distance_mm must be > 0 and baseline_mm finite, got "
                           f"{distance_mm!r}, {baseline_mm!r}", field="distance_mm")
    if calibration is None:
        r_body, origin = np.eye(3), np.array([0.5 * baseline_mm, 0.0, 0.0])
    else:
        r_body, origin = rig_body_frame(calibration)
    return r_body @ np.diag([1.0, -1.0, -1.0]), origin + float(distance_mm) * r_body[:, 2]


def _sinusoids(rng: np.random.Generator, t: np.ndarray, *, n: int, f_lo: float, f_hi: float,
               rms: float) -> np.ndarray:
    """(T, 3) sum of ``n`` random sinusoids per axis with total rms ``rms``."""
    f = rng.uniform(f_lo, f_hi, (n, 3))
    phase = rng.uniform(0.0, 2 * np.pi, (n, 3))
    amp = rng.rayleigh(1.0, (n, 3))
    amp *= rms * np.sqrt(2.0) / np.sqrt((amp**2).sum(axis=0, keepdims=True))
    return np.einsum("nk,tnk->tk", amp, np.sin(2 * np.pi * f[None] * t[:, None, None] + phase))


def _word_gestures(rng, t, word_times, word_emphasis) -> np.ndarray:
    """(T, 3) nods (about x) and small turns/tilts on emphasised words, rad."""
    out = np.zeros((t.size, 3))
    if word_times is None:
        return out
    wt = np.asarray(word_times, dtype=float)
    centres = wt.mean(axis=1) if wt.ndim == 2 else wt
    emph = np.ones(centres.size) if word_emphasis is None else np.asarray(word_emphasis, float)
    if emph.shape != centres.shape:
        raise FacelabError(f"word_emphasis has {emph.size} values for {centres.size} words",
                           field="word_emphasis")
    strength = np.clip(emph - 1.0, 0.0, None) + 0.05 * rng.random(centres.size)
    for c, s in zip(centres, strength):
        width = rng.uniform(0.25, 0.45)
        shape = np.exp(-0.5 * ((t - c - 0.05) / width) ** 2)
        gesture = np.deg2rad(np.array([4.0, 1.5 * rng.normal(), 1.0 * rng.normal()])) * s
        out += shape[:, None] * gesture
    return out


def _soft_limit(x: np.ndarray, limit: float) -> np.ndarray:
    return limit * np.tanh(x / limit)


#: The largest deliberate turns :func:`simulate_head_pose` takes (yaw, pitch, roll), degrees.
MAX_TURN_DEG = (25.0, 15.0, 10.0)


def _deliberate_turns(rng: np.random.Generator, t: np.ndarray, turn_deg, n_turns: int,
                      r_body: np.ndarray) -> np.ndarray:
    """(T, 3) rig-frame rotation vectors of ``n_turns`` deliberate turns (looking aside, up,
    tilting) spread over the take: each eases out over 0.6–1.2 s, holds for 0.3–1.5 s and comes
    back, its peak 85–100 % of ``turn_deg`` (yaw about the rig's vertical, pitch about the
    baseline, roll about the viewing axis) with a random sign per axis."""
    out = np.zeros((t.size, 3))
    if n_turns <= 0 or t.size < 2 or not any(turn_deg):
        return out
    span = t[-1] - t[0]
    limits = np.deg2rad(np.asarray(turn_deg, float))
    for k in range(n_turns):
        ease, hold = rng.uniform(0.6, 1.2), rng.uniform(0.3, 1.5)
        centre = t[0] + span * (k + rng.uniform(0.3, 0.7)) / n_turns
        peak = limits * rng.uniform(0.85, 1.0, 3) * rng.choice([-1.0, 1.0], 3)
        # raised-cosine ramps either side of a hold: 0 → 1 → 0
        d = np.abs(t - centre) - hold / 2
        shape = np.where(d <= 0, 1.0, np.where(d < ease, 0.5 * (1 + np.cos(np.pi * d / ease)), 0.0))
        yaw_pitch_roll = np.array([peak[1], peak[0], peak[2]])     # about body x, y, z
        out += shape[:, None] * (r_body @ yaw_pitch_roll)[None, :]
    return out


def simulate_head_pose(times_s: np.ndarray, *, rng: np.random.Generator,
                       word_times: np.ndarray | Sequence | None = None,
                       word_emphasis: np.ndarray | Sequence[float] | None = None, amplitude: float = 1.0,
                       distance_mm: float = 600.0, baseline_mm: float = 200.0,
                       calibration=None, turn_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
                       n_turns: int = 0) -> HeadPose:
    """Simulate a smooth, realistic head pose at ``times_s``.

    Parameters
    ----------
    times_s : (T,) sample times, s
    rng : randomness
    word_times : (W, 2) start and end of each word, s, or (W,) word centres; None = no gestures
    word_emphasis : (W,) emphasis per word (1.0 neutral); words above 1 get a nod
    amplitude : scales all motion (0 = a still head at the base pose)
    distance_mm, baseline_mm, calibration : the base pose (:func:`base_pose`); pass the rig's
        calibration to centre the head between its cameras
    turn_deg : (yaw, pitch, roll) peak of the deliberate turns, degrees, at most
        :data:`MAX_TURN_DEG`
    n_turns : how many deliberate turns the take has (0 = none, the motion of a speaker
        reading to the camera)

    Returns
    -------
    HeadPose
        Drift (0.02–0.1 Hz, about 2° and 4 mm rms), sway (0.2–0.6 Hz), tremor (3–8 Hz, a few
        hundredths of a degree) and word gestures, rotating about a neck pivot; rotations are
        softly limited to ±6° and translations to ±15 mm from the base pose per axis. The
        deliberate turns come on top of that, the head swinging about the neck with them.
    """
    t = np.asarray(times_s, dtype=float)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise FacelabError(f"times_s must be a 1-D finite array, got shape {t.shape}",
                           field="times_s")
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise FacelabError(f"amplitude must be >= 0, got {amplitude!r}", field="amplitude")
    for name, value, limit in zip(("yaw", "pitch", "roll"), turn_deg, MAX_TURN_DEG):
        if not (np.isfinite(value) and 0 <= value <= limit):
            raise FacelabError(f"{name} must be within 0–{limit:g}°, got {value!r}", field="turn_deg")
    r_base, t_base = base_pose(distance_mm=distance_mm, baseline_mm=baseline_mm,
                               calibration=calibration)
    deg = np.deg2rad(1.0)
    rot = (_sinusoids(rng, t, n=4, f_lo=0.02, f_hi=0.1, rms=1.5 * deg)
           + _sinusoids(rng, t, n=4, f_lo=0.2, f_hi=0.6, rms=0.4 * deg)
           + _sinusoids(rng, t, n=6, f_lo=3.0, f_hi=8.0, rms=0.02 * deg)
           + _word_gestures(rng, t, word_times, word_emphasis))
    shift = (_sinusoids(rng, t, n=4, f_lo=0.02, f_hi=0.1, rms=3.5)
             + _sinusoids(rng, t, n=4, f_lo=0.2, f_hi=0.6, rms=0.6)
             + _sinusoids(rng, t, n=6, f_lo=3.0, f_hi=8.0, rms=0.03))
    rotvec = _soft_limit(amplitude * rot, MAX_ROTATION_RAD)
    # Rotate about the neck: the head origin swings with the rotation.
    pivot_rig = r_base @ NECK_PIVOT_MM
    swing = pivot_rig - Rotation.from_rotvec(rotvec).apply(pivot_rig)
    offset = _soft_limit(amplitude * shift + swing, MAX_TRANSLATION_MM)
    if n_turns > 0:
        r_body = r_base @ np.diag([1.0, -1.0, -1.0])
        turned = (Rotation.from_rotvec(_deliberate_turns(rng, t, turn_deg, n_turns, r_body))
                  * Rotation.from_rotvec(rotvec))
        offset = offset + Rotation.from_rotvec(rotvec).apply(pivot_rig) - turned.apply(pivot_rig)
        rotvec = turned.as_rotvec()
    return HeadPose(times_s=t, rotvec=rotvec, translation_mm=t_base + offset,
                    base_rotation=r_base)
