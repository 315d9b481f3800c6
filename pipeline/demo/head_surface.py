"""The demo head's neutral skin surface, shared by the face model and the renderer.

The head is the union of a few ellipsoids in the head frame (FORMATS.md conventions: +x toward
the face's own left, +y up, +z toward the viewer, mm, origin at the centroid of the rigid
markers in the neutral face). Markers of ``resources/markers.toml`` lie on this surface.

Consumes nothing; produces the surface description and point/normal queries on its front.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Ellipsoid:
    centre_mm: tuple[float, float, float]
    semi_axes_mm: tuple[float, float, float]


#: The skull/face ellipsoid and the nose; values are tuned with markers.toml (keep them in step).
#: The face is 150 mm wide and 220 mm tall; the origin is the centroid of the seven rigid markers
#: (three on the forehead and two on the temples, all on HEAD; one on the nose bridge, on HEAD,
#: and one on the nasal bone, on NOSE), so the ellipsoids' common z offset is the exact value
#: that puts their mean z at 0. The eye line is at y = -41 mm, the mouth line at y = -105 mm.
HEAD = Ellipsoid(centre_mm=(0.0, -51.0, -75.49777824042292), semi_axes_mm=(75.0, 110.0, 95.0))
#: Nose: tip about 20 mm proud of the face, from below the bridge (y = -38) to the nostrils (-88).
NOSE = Ellipsoid(centre_mm=(0.0, -63.0, 12.464843376936184), semi_axes_mm=(15.0, 25.0, 27.0))
#: The muzzle over the teeth: the lips stand a few millimetres in front of the face.
MOUTH = Ellipsoid(centre_mm=(0.0, -103.0, -17.535156623063813), semi_axes_mm=(38.0, 26.0, 32.0))
#: The chin and the front of the mandible, in front of the receding lower face of HEAD: broad
#: and flat enough (front at z = 2.46 mm, as the old 48 × 34 mm chin boss) that the chin, the
#: jaw and the jaw line under the mouth face both cameras within 65° (the renderer's limit is 75°).
CHIN = Ellipsoid(centre_mm=(0.0, -135.0, -29.535156623063813), semi_axes_mm=(40.0, 28.0, 32.0))
ELLIPSOIDS: tuple[Ellipsoid, ...] = (HEAD, NOSE, MOUTH, CHIN)


def front_surface(x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Front-most surface point and outward unit normal above (x, y).

    Parameters
    ----------
    x_mm, y_mm : array_like, same shape S
        Head-frame coordinates.

    Returns
    -------
    z_mm : (S,) ndarray, NaN where no ellipsoid covers (x, y)
    normal : (S, 3) ndarray, unit outward normals (NaN where z is NaN)
    """
    x = np.asarray(x_mm, dtype=float)
    y = np.asarray(y_mm, dtype=float)
    best_z = np.full(x.shape, -np.inf)
    normal = np.full(x.shape + (3,), np.nan)
    for e in ELLIPSOIDS:
        cx, cy, cz = e.centre_mm
        a, b, c = e.semi_axes_mm
        q = 1.0 - ((x - cx) / a) ** 2 - ((y - cy) / b) ** 2
        inside = q >= 0
        z = np.where(inside, cz + c * np.sqrt(np.clip(q, 0, None)), -np.inf)
        take = z > best_z
        best_z = np.where(take, z, best_z)
        n = np.stack([(x - cx) / a**2, (y - cy) / b**2, (z - cz) / c**2], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        normal = np.where(take[..., None], n, normal)
    z_out = np.where(np.isfinite(best_z), best_z, np.nan)
    return z_out, normal
