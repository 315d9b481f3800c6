"""Things that pass between the face and the cameras in a demo take: a pen, a hand, a microphone.

Consumes a take's head pose (``R`` (N, 3, 3), ``t`` (N, 3): ``X_rig = R X_head + t``), the marker
layout and when the occlusion happens; produces, per frame, the occluding capsules the renderer
draws (:class:`Capsule`: two end points and a radius in the rig frame, mm, and a BGR colour).
The renderer hides every sticker behind a capsule in that camera, so the truth's visibility
follows the occluder exactly.

- ``pen``: a dark pen, 5 mm thick, swept across the mouth in front of the face.
- ``hand``: a hand raised to one cheek (palm and four fingers, skin-coloured), held there and
  taken away again; it covers the cheek and mouth-corner markers of that side.
- ``microphone``: a hand-held microphone in front of the chin (a ball 50 mm across on a handle
  from below), brought up, held with a slight wobble, and lowered.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.core.errors import FacelabError

#: The kinds of occluder :func:`occluder_frames` draws.
OCCLUDER_KINDS = ("pen", "hand", "microphone")
PEN_BGR = (46.0, 52.0, 64.0)
SKIN_BGR = (120.0, 150.0, 200.0)
MIC_BGR = (40.0, 40.0, 40.0)


class Capsule(NamedTuple):
    """A segment swept by a ball: ends ``p0_mm``, ``p1_mm`` (3,) in the rig frame, ``radius_mm``,
    and the ``bgr`` colour it is drawn in."""
    p0_mm: np.ndarray
    p1_mm: np.ndarray
    radius_mm: float
    bgr: tuple[float, float, float] = PEN_BGR


def _mean_of(layout, fdps: tuple[str, ...], names: tuple[str, ...] = ()) -> np.ndarray:
    """Mean neutral position of the markers with these FDPs (or names); (3,) head frame, mm."""
    idx = [k for k, m in enumerate(layout.markers) if m.fdp in fdps or m.name in names]
    if not idx:
        raise FacelabError(f"the layout has none of the markers {', '.join(fdps + names)} that "
                           "an occluder is placed by", field="markers")
    return layout.neutral_mm[idx].mean(axis=0)


def _envelope(n: int, ramp: int) -> np.ndarray:
    """(n,) 0 → 1 over ``ramp`` frames, 1, then 1 → 0: how far the occluder has come in."""
    k = np.arange(n, dtype=float)
    up = np.clip((k + 1) / max(ramp, 1), 0, 1)
    down = np.clip((n - k) / max(ramp, 1), 0, 1)
    return 0.5 * (1 - np.cos(np.pi * np.minimum(up, down)))


def occluder_frames(kind: str, R: np.ndarray, t: np.ndarray, layout, *, first: int, length: int,
                    rng: np.random.Generator) -> list[tuple[Capsule, ...]]:
    """The capsules of one occluder over the whole take (empty outside ``first … first+length``).

    Parameters
    ----------
    kind : one of :data:`OCCLUDER_KINDS`
    R, t : (N, 3, 3), (N, 3) the head pose of every frame
    layout : MarkerLayout (the occluder is placed by its lip, chin and cheek feature points)
    first, length : the frames it is in front of the face
    rng : the hand's side and the microphone's wobble

    Returns
    -------
    list of N tuples of :class:`Capsule`
    """
    if kind not in OCCLUDER_KINDS:
        raise FacelabError(f"is {kind!r}; expected one of {', '.join(OCCLUDER_KINDS)}", field="kind")
    n = len(R)
    if length < 2 or first < 0 or first + length > n:
        raise FacelabError(f"frames {first}–{first + length} do not fit in a take of {n} frames",
                           field="occluder")
    out: list[tuple[Capsule, ...]] = [() for _ in range(n)]
    mouth = _mean_of(layout, ("8.1", "8.2"))
    if kind == "pen":
        for j in range(length):
            k = first + j
            s = j / (length - 1)
            centre = R[k] @ mouth + t[k] + np.array([-70.0 + 140.0 * s, 0.0, -45.0])
            out[k] = (Capsule(centre + np.array([0.0, -45.0, 0.0]),
                              centre + np.array([8.0, 45.0, 0.0]), 5.0, PEN_BGR),)
        return out
    come_in = _envelope(length, ramp=min(10, length // 3))
    if kind == "hand":
        side = 1.0 if rng.random() < 0.5 else -1.0          # the face's own left (+x) or right
        cheek = _mean_of(layout, (), ("cheek_left",) if side > 0 else ("cheek_right",)) \
            if any(m.name.startswith("cheek_") for m in layout.markers) \
            else mouth + np.array([side * 40.0, 10.0, 0.0])
        for j in range(length):
            k = first + j
            # The palm, 20 mm in front of the cheek, slides in from beside the face.
            off = np.array([side * (1.0 - come_in[j]) * 120.0, 0.0, 22.0])
            palm = cheek + off
            capsules = []
            for dx in (-14.0, 0.0, 14.0):                  # the palm: three thick strips
                a = palm + np.array([dx, -25.0, 0.0])
                b = palm + np.array([dx, 20.0, 0.0])
                capsules.append((a, b, 11.0))
            for dx in (-18.0, -6.0, 6.0, 18.0):            # fingers, pointing up and inward
                a = palm + np.array([dx, 20.0, 0.0])
                b = palm + np.array([dx - side * 6.0, 70.0, -4.0])
                capsules.append((a, b, 7.0))
            out[k] = tuple(Capsule(R[k] @ a + t[k], R[k] @ b + t[k], r, SKIN_BGR)
                           for a, b, r in capsules)
        return out
    chin = _mean_of(layout, ("2.10", "2.1", "8.2"))
    wobble = rng.normal(0.0, 1.0, (length, 3)).cumsum(axis=0)
    wobble = 2.0 * (wobble - wobble.mean(axis=0)) / max(float(np.abs(wobble).max()), 1e-9)
    for j in range(length):
        k = first + j
        head = chin + np.array([0.0, 10.0 - (1.0 - come_in[j]) * 150.0, 55.0]) + wobble[j]
        handle_end = head + np.array([0.0, -160.0, 30.0])
        out[k] = (Capsule(R[k] @ head + t[k], R[k] @ head + t[k], 25.0, MIC_BGR),
                  Capsule(R[k] @ head + t[k], R[k] @ handle_end + t[k], 12.0, MIC_BGR))
    return out


def merge(*per_frame: list[tuple[Capsule, ...]]) -> tuple[tuple[Capsule, ...], ...]:
    """Frame-wise union of several occluders' capsules."""
    if not per_frame:
        return ()
    return tuple(tuple(c for frames in per_frame for c in frames[k])
                 for k in range(len(per_frame[0])))
