"""The FAP decoder: deform an MPEG-4 face mesh from FAP values, absolutely, frame by frame.

Consumes a :class:`pipeline.mpeg4.face_model.FaceModel` and FAP values — (68,) or (T, 68) in FAP units
(FAPU/1024 for translations, 1e-5 rad for rotations; :mod:`pipeline.mpeg4.fapu`), NaN or a False mask
entry meaning "not given" — and produces deformed vertices (V, 3) or (T, V, 3), head frame, mm.

How (MPEG4.md §7):

* Translational FAPs move their feature point by ``value × FAPU`` along the FAP's direction and
  the skin around it through a raised-cosine area of influence, ``(1 + cos(π d / r)) / 2`` of
  the distance ``d`` along the mesh's edges, each edge counted once (so the parted lips and
  the eyelids do not drag each other, and the eyeballs, separate pieces, never move with the
  skin). The weights of the FAPs
  acting along one axis are made interpolating (``W = K · K_cc⁻¹``), so every feature point
  moves by exactly its own FAP even when neighbouring FAPs act at the same time; the chin 2.1
  is held there, as the jaw moves it.
* Inner-lip FAPs 4–13 move only the inner lip contour (region ``inner_lip``) and the other FAPs
  never move it, except push_b_lip / push_t_lip (16, 17), which MPEG-4 attaches to the inner
  lip points 2.3 / 2.2: they spread over the whole mesh and push the whole lip. A missing
  inner-lip FAP takes its outer twin's value and vice versa (as Xface's ``adjustFAPs``); where
  top and bottom would cross (``lower_t + raise_b > 0``, the closure rule of MPEG4.md §1) both
  meet half way: the lips close, they never pass.
* open_jaw (3) is a rotation about a horizontal jaw axis, the angle chosen so that 2.1 drops by
  exactly ``value × MNS``; thrust_jaw (14) and shift_jaw (15) translate the jaw. The jaw's weight
  rises smoothly from 0 at the outer lower lip 8.2 to 1 at the chin boss 2.10.
* Eyeballs (regions ``left_eyeball`` / ``right_eyeball``) rotate about their centres by FAPs
  23–26 and move forward by 27/28; the head (48–50) rotates about 7.1 (or a point at the chin's
  height in the middle of the head).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from pipeline.core.errors import FacelabError
from pipeline.formats.faps import AU_RAD, FAPS, N_FAPS
from pipeline.mpeg4.face_model import FaceModel
from pipeline.mpeg4.fapu import FAPU

#: Feature points the decoder needs: those of the paper's 20 FAPs (MPEG4.md §3).
REQUIRED_FEATURE_POINTS = ("2.1", "8.1", "8.2", "8.3", "8.4", "8.5", "8.6", "8.7", "8.8",
                           "5.1", "5.2", "5.3", "5.4", "9.1", "9.2")
#: Radius of the area of influence per feature-point group, mm, for a 52 mm wide mouth.
AOI_RADIUS_MM = {"2": 18.0, "3": 9.0, "4": 18.0, "5": 26.0, "6": 10.0, "8": 18.0, "9": 12.0,
                 "10": 15.0, "11": 20.0}
#: Inner-lip FAP → its outer-lip twin (MPEG4.md §5.2, Xface adjustFAPs).
INNER_OUTER = {4: 51, 5: 52, 6: 53, 7: 54, 8: 55, 9: 56, 10: 57, 11: 58, 12: 59, 13: 60}
#: (top, bottom) inner-lip FAP pairs whose sum is 0 when the lips touch.
CLOSING_PAIRS = ((4, 5), (8, 10), (9, 11))
JAW_FAPS = (3, 14, 15)
EYE_FAPS = {"left": (23, 25, 27), "right": (24, 26, 28)}


def _rotation_x(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    o, z = np.ones_like(theta), np.zeros_like(theta)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def _rotation_y(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    o, z = np.ones_like(theta), np.zeros_like(theta)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def _rotation_z(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    o, z = np.ones_like(theta), np.zeros_like(theta)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


class FapDecoder:
    """Deforms one face from FAPs; the weights are computed once, here.

    Parameters
    ----------
    face : the neutral face.
    fapu : its FAPU; default from its own feature points (:meth:`FaceModel.fapu`).
    aoi_scale : multiplies every area-of-influence radius.
    jaw_pivot_mm : (3,) a point on the jaw axis (parallel to x); default behind and level with
        the bottom of the nose (9.15, or the nose wings).
    """

    def __init__(self, face: FaceModel, *, fapu: FAPU | None = None, aoi_scale: float = 1.0,
                 jaw_pivot_mm=None) -> None:
        face.require(REQUIRED_FEATURE_POINTS)
        if not (np.isfinite(aoi_scale) and aoi_scale > 0):
            raise FacelabError(f"aoi_scale is {aoi_scale!r}; expected a positive number",
                               field="FAP decoder")
        self.face = face
        self.fapu = face.fapu() if fapu is None else fapu
        self.neutral_mm = np.asarray(face.vertices_mm, dtype=float)
        self._unit = self.fapu.scale_per_fap()                     # (68,) mm or rad per unit
        self._size = self.fapu.mw0_mm / 52.0 * aoi_scale
        pos = face.positions()
        self._jaw_pivot = self._default_pivot(pos) if jaw_pivot_mm is None else \
            np.asarray(jaw_pivot_mm, dtype=float).reshape(3)
        self._jaw_weight = self._jaw_weights(pos)
        self._build_translations()
        self._eyes = {side: np.asarray(face.regions[f"{side}_eyeball"]) for side in EYE_FAPS
                      if f"{side}_eyeball" in face.regions}
        self._head_pivot = pos["7.1"] if "7.1" in pos else np.array(
            [self.neutral_mm[:, 0].mean(), pos["2.1"][1], self.neutral_mm[:, 2].mean()])
        self.supported = self._supported_mask()

    # --- set-up ----------------------------------------------------------------------------
    def _default_pivot(self, pos) -> np.ndarray:
        nose = pos["9.15"] if "9.15" in pos else (pos["9.1"] + pos["9.2"]) / 2
        chin = pos["2.1"]
        height = nose[1] - chin[1]
        return np.array([chin[0], nose[1], chin[2] - 1.3 * height])

    def _jaw_weights(self, pos) -> np.ndarray:
        top = pos["8.2"][1]
        bottom = pos["2.10"][1] if "2.10" in pos else (top + pos["2.1"][1]) / 2
        t = np.clip((top - self.neutral_mm[:, 1]) / max(top - bottom, 1e-6), 0.0, 1.0)
        w = (1 - np.cos(np.pi * t)) / 2
        for name in ("left_eyeball", "right_eyeball", "inner_lip"):
            if name in self.face.regions:
                w[np.asarray(self.face.regions[name])] = 0.0
        return w

    def _graph(self, keep: np.ndarray):
        f = np.asarray(self.face.triangles)
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        edges = edges[keep[edges[:, 0]] & keep[edges[:, 1]]]
        # an edge shared by two triangles once: the sparse matrix sums repeated entries, which
        # doubled every interior edge's length (and halved the areas of influence there)
        edges = np.unique(np.sort(edges, axis=1), axis=0)
        length = np.linalg.norm(self.neutral_mm[edges[:, 0]] - self.neutral_mm[edges[:, 1]], axis=1)
        n = self.face.n_vertices
        return coo_matrix((np.r_[length, length], (np.r_[edges[:, 0], edges[:, 1]],
                                                   np.r_[edges[:, 1], edges[:, 0]])),
                          shape=(n, n)).tocsr()

    def _build_translations(self) -> None:
        """Per axis: FAP numbers, signs and interpolating weights (V, n) of the translations."""
        n = self.face.n_vertices
        inner = np.zeros(n, bool)
        if "inner_lip" in self.face.regions:
            inner[np.asarray(self.face.regions["inner_lip"])] = True
        graphs = {"inner": self._graph(inner), "outer": self._graph(~inner),
                  "all": self._graph(np.ones(n, bool))}
        fp = self.face.feature_points
        self._axes = []
        for axis in range(3):
            controls = []                       # (fap number or 0 for a held point, vertex, r)
            for fap in FAPS:
                if fap.unit in ("", "AU") or fap.number in JAW_FAPS or fap.fdp not in fp:
                    continue
                if fap.number in (27, 28, 29, 30) or abs(fap.direction[axis]) < 0.5:
                    continue
                group = fap.fdp.split(".")[0]
                controls.append((fap.number, fp[fap.fdp], AOI_RADIUS_MM.get(group, 15.0)))
            controls.append((0, fp["2.1"], AOI_RADIUS_MM["2"]))
            weights = np.zeros((n, len(controls)))
            for k, (number, vertex, radius) in enumerate(controls):
                d = dijkstra(graphs[self._graph_of(number, vertex, inner)], indices=vertex,
                             limit=radius * self._size)
                weights[:, k] = np.where(np.isfinite(d), (1 + np.cos(np.pi * np.minimum(
                    d / (radius * self._size), 1.0))) / 2, 0.0)
            at_controls = weights[[v for _, v, _ in controls]]
            weights = weights @ np.linalg.inv(at_controls)
            numbers = np.array([c[0] for c in controls])
            sign = np.array([FAPS[m - 1].direction[axis] if m else 0.0 for m in numbers])
            self._axes.append((numbers, sign, weights))

    @staticmethod
    def _graph_of(number: int, vertex: int, inner: np.ndarray) -> str:
        """Which edges a control's area of influence spreads along.

        Inner-lip FAPs 4-13: the inner contour only. Other FAPs whose feature point is on the
        inner lip (push_b_lip 16 at 2.3, push_t_lip 17 at 2.2): the whole mesh, so they push the
        whole lip, inner rim and outer contour together (spreading over the outer skin only
        would move the one rim vertex alone: a spike). The rest: the skin without the inner lip.
        """
        if not inner.any():
            return "all"
        if 4 <= number <= 13:
            return "inner"
        return "all" if inner[vertex] else "outer"

    def _supported_mask(self) -> np.ndarray:
        mask = np.zeros(N_FAPS, bool)
        for numbers, _, _ in self._axes:
            mask[numbers[numbers > 0] - 1] = True
        mask[[m - 1 for m in JAW_FAPS]] = True
        for side in self._eyes:
            mask[[m - 1 for m in EYE_FAPS[side]]] = True
        mask[[47, 48, 49]] = True
        return mask

    # --- decoding --------------------------------------------------------------------------
    def effective_values(self, fap_values, *, mask=None) -> np.ndarray:
        """(T, 68) values the decoder applies: twins filled, crossing lips closed, NaN → 0."""
        values = np.array(fap_values, dtype=float, ndmin=2)
        if values.ndim != 2 or values.shape[1] != N_FAPS:
            raise FacelabError(f"FAP values have shape {np.shape(fap_values)}; expected (68,) "
                               f"or (T, 68)", field="FAP decoder")
        given = np.isfinite(values)
        if mask is not None:
            given &= np.asarray(mask, dtype=bool).reshape(1, N_FAPS)
        values = np.where(given, values, 0.0)
        for a, b in INNER_OUTER.items():
            for src, dst in ((b, a), (a, b)):
                take = given[:, src - 1] & ~given[:, dst - 1]
                values[take, dst - 1] = values[take, src - 1]
        for top, bottom in CLOSING_PAIRS:
            overlap = np.maximum(values[:, top - 1] + values[:, bottom - 1], 0.0)
            values[:, top - 1] -= overlap / 2
            values[:, bottom - 1] -= overlap / 2
        return values

    def deform(self, fap_values, *, mask=None, exaggeration: float = 1.0) -> np.ndarray:
        """Deformed vertices for FAP values.

        Parameters
        ----------
        fap_values : (68,) or (T, 68), FAP units; NaN = not given.
        mask : (68,) bool, the FAPs given (a :class:`pipeline.formats.faps.FapSequence` mask); default
            every finite value.
        exaggeration : scales every FAP value (the Face tab's slider).

        Returns
        -------
        (V, 3) for one frame or (T, V, 3), head frame, mm.
        """
        single = np.ndim(fap_values) == 1
        values = self.effective_values(fap_values, mask=mask) * float(exaggeration)
        unit = np.nan_to_num(self._unit)
        out = np.broadcast_to(self.neutral_mm, (len(values),) + self.neutral_mm.shape).copy()
        for axis, (numbers, sign, weights) in enumerate(self._axes):
            amount = np.where(numbers > 0, values[:, np.maximum(numbers, 1) - 1]
                              * unit[np.maximum(numbers, 1) - 1], 0.0) * sign
            out[:, :, axis] += amount @ weights.T
        self._apply_jaw(out, values)
        self._apply_eyes(out, values)
        self._apply_head(out, values)
        return out[0] if single else out

    def jaw_angle_rad(self, open_jaw) -> np.ndarray:
        """Rotation about the jaw axis that drops 2.1 by ``open_jaw × MNS`` (rad, + opens)."""
        p = self.neutral_mm[self.face.feature_points["2.1"]] - self._jaw_pivot
        a, b = p[1], -p[2]                       # y(θ) = a cos θ + b sin θ
        target = p[1] - np.asarray(open_jaw, dtype=float) * self.fapu.unit_mm("MNS")
        r, phi = np.hypot(a, b), np.arctan2(b, a)
        return phi - np.sign(phi) * np.arccos(np.clip(target / r, -1.0, 1.0))

    def _apply_jaw(self, out: np.ndarray, values: np.ndarray) -> None:
        theta = self.jaw_angle_rad(values[:, 2])
        w = self._jaw_weight[None, :, None]
        rel = self.neutral_mm - self._jaw_pivot
        rotated = np.einsum("tij,vj->tvi", _rotation_x(theta), rel) + self._jaw_pivot
        shift = np.zeros((len(values), 1, 3))
        shift[:, 0, 0] = -values[:, 14] * self.fapu.unit_mm("MW")
        shift[:, 0, 2] = values[:, 13] * self.fapu.unit_mm("MNS")
        out += w * (rotated - self.neutral_mm + shift)

    def _apply_eyes(self, out: np.ndarray, values: np.ndarray) -> None:
        for side, (yaw, pitch, thrust) in EYE_FAPS.items():
            if side not in self._eyes:
                continue
            idx = self._eyes[side]
            centre = self.neutral_mm[idx].mean(axis=0)
            rot = _rotation_y(values[:, yaw - 1] * AU_RAD) @ _rotation_x(values[:, pitch - 1] * AU_RAD)
            moved = np.einsum("tij,vj->tvi", rot, self.neutral_mm[idx] - centre) + centre
            moved[:, :, 2] += values[:, thrust - 1, None] * self.fapu.unit_mm("ES")
            out[:, idx] += moved - self.neutral_mm[idx]

    def _apply_head(self, out: np.ndarray, values: np.ndarray) -> None:
        angles = values[:, 47:50] * AU_RAD
        if not np.any(angles):
            return
        rot = _rotation_y(angles[:, 1]) @ _rotation_x(angles[:, 0]) @ _rotation_z(angles[:, 2])
        out[:] = np.einsum("tij,tvj->tvi", rot, out - self._head_pivot) + self._head_pivot
