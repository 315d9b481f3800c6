"""The demo lab's stereo video renderer: the speaker with stickers as the two cameras see it.

Consumes the true rig (:class:`~pipeline.formats.calibration.StereoCalibration`), the marker
layout (:class:`~pipeline.formats.markers.MarkerLayout`), the head surface
(:mod:`pipeline.demo.head_surface`) and, per frame, the head pose and the displaced marker
positions; produces :class:`RenderedPair`: two BGR images and the exact image positions and
visibility of every sticker.

What is exact and what only looks right:

- exact: sticker geometry (discs of ``sticker_radius_mm`` in the skin's tangent plane at the
  marker, outlines projected with ``cv2.projectPoints`` through the true intrinsics and lens
  distortion), ``points_px`` (``cv2.projectPoints`` of the centres) and the head silhouette
  (each pixel's distorted ray is intersected with the ellipsoids of ``head_surface``);
- plausible: Lambert + specular shading, a procedural skin texture fixed to the head frame
  (mottling, hair, eyebrows, eyes), lips and a dark mouth opening drawn from the outer-lip
  markers (FDP 8.1–8.8), a cluttered wall, sensor noise (Gaussian + shot) and ±2 % flicker;
- lab variation (issue #15), all optional: stickers of different sizes and colours
  (:class:`StickerVariation`), a brightness change per frame (``gain`` of :meth:`render`: a lamp
  switched on, a cloud) and motion blur along the head's image motion during the exposure
  (``blur_px``), applied before the sensor noise as a camera would.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.demo import head_surface
from pipeline.demo.rig import camera_poses, pixel_rays, rig_body_frame

_LIGHT_RIG = np.array([-0.45, -0.55, -0.70])          # toward the key light, rig frame
_LIGHT_RIG = _LIGHT_RIG / np.linalg.norm(_LIGHT_RIG)
_AMBIENT, _DIFFUSE, _SPECULAR, _SHININESS = 0.38, 0.72, 0.10, 24.0
_DEPTH_TOLERANCE_MM = 5.0                               # sticker vs ray-cast skin depth
_OUTLINE_POINTS = 24
_FACING_COS = 0.25                                      # a sticker seen beyond 75° is not visible
_SUPER = 4                                              # sticker coverage supersampling
_LIP_COLOUR_BGR = np.array([92.0, 84.0, 168.0])          # reddish, hue ≈ 356°
_MOUTH_COLOUR_BGR = np.array([32.0, 26.0, 62.0])         # dark opening, hue ≈ 353°
_OUTER_LIP_FDPS = ("8.1", "8.2", "8.3", "8.4", "8.5", "8.6", "8.7", "8.8")


# ----------------------------------------------------------------------------- textures
#: Head-frame (x0, x1, y0, y1) in mm covered by the skin texture (front projection).
SKIN_EXTENT_MM = (-95.0, 95.0, -175.0, 75.0)
#: Face features, head frame, mm; in step with head_surface (eye line y = -41, nostrils -88).
_EYE_XY, _BROW_Y, _NOSTRIL_XY, _CHEEK_XY = (31.0, -41.0), -31.0, (8.0, -86.0), (40.0, -86.0)
_HAIRLINE_Y = 33.0
_SKIN_BGR = np.array([0.55, 0.64, 0.80], np.float32)     # hue ≈ 22°, saturation ≈ 0.31
_HAIR_BGR = np.array([0.13, 0.17, 0.24], np.float32)     # dark brown


def _smooth_noise(rng, shape, sigma_px) -> np.ndarray:
    """Zero-mean, unit-std Gaussian-filtered white noise of ``shape`` (H, W)."""
    field = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma_px)
    return field / max(float(field.std()), 1e-6)


def make_skin_texture(rng, *, px_per_mm: float = 2.0) -> tuple[np.ndarray, float]:
    """Procedural skin albedo in head-frame (x, y), fixed to the head.

    Low-contrast mottling at three scales, redder cheeks, hair above a hairline and at the
    temples, eyebrows, eyes (darker sockets, iris, pupil) and nostrils. Column ``j``, row ``i``
    is at x = x0 + (j + 0.5)/p, y = y1 − (i + 0.5)/p (:data:`SKIN_EXTENT_MM`).

    Returns
    -------
    texture : (H, W, 3) float32 BGR albedo in 0–1
    px_per_mm : float
    """
    x0, x1, y0, y1 = SKIN_EXTENT_MM
    w, h = int(round((x1 - x0) * px_per_mm)), int(round((y1 - y0) * px_per_mm))
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x = x0 + (jj + 0.5) / px_per_mm
    y = y1 - (ii + 0.5) / px_per_mm
    lum = (0.025 * _smooth_noise(rng, (h, w), 0.8 * px_per_mm)
           + 0.025 * _smooth_noise(rng, (h, w), 3.0 * px_per_mm)
           + 0.03 * _smooth_noise(rng, (h, w), 10.0 * px_per_mm))
    red = 0.012 * _smooth_noise(rng, (h, w), 6.0 * px_per_mm)
    cheeks = sum(np.exp(-((x - sx * _CHEEK_XY[0]) ** 2 + (y - _CHEEK_XY[1]) ** 2) / (2 * 14.0 ** 2))
                 for sx in (-1, 1))
    tint = np.stack([-0.04 * cheeks - red, -0.02 * cheeks, 0.03 * cheeks + red], axis=-1)
    tex = _SKIN_BGR * (1 + lum[..., None]) + tint
    hairline = _HAIRLINE_Y + 0.004 * x ** 2 - 1.2 * _smooth_noise(rng, (h, w), 4 * px_per_mm)
    hair = np.clip((y - hairline) / 2.0, 0, 1)
    hair_tex = _HAIR_BGR * (1 + 0.25 * _smooth_noise(rng, (h, w), 0.7 * px_per_mm))[..., None]
    tex = tex * (1 - hair[..., None]) + hair_tex * hair[..., None]

    def px(xy):
        return (int(round((xy[0] - x0) * px_per_mm * 16)), int(round((y1 - xy[1]) * px_per_mm * 16)))

    def ax(a, b):
        return (int(round(a * px_per_mm * 16)), int(round(b * px_per_mm * 16)))

    ex, ey = _EYE_XY
    nx, ny = _NOSTRIL_XY
    overlay = np.zeros((h, w), np.float32)
    for side in (-1, 1):
        cv2.ellipse(overlay, px((side * ex, ey)), ax(17, 9), 0, 0, 360, 1.0, -1, cv2.LINE_AA, 4)
    tex *= (1 - 0.2 * cv2.GaussianBlur(overlay, (0, 0), 3 * px_per_mm))[..., None]
    brow = int(round(3.5 * px_per_mm))
    layers = [((0.60, 0.64, 0.70), lambda im, sx: cv2.ellipse(
                  im, px((sx * ex, ey)), ax(12, 5), 0, 0, 360, 1.0, -1, cv2.LINE_AA, 4)),
              ((0.16, 0.22, 0.30), lambda im, sx: cv2.circle(
                  im, px((sx * (ex - 1), ey)), int(round(5.0 * px_per_mm * 16)), 1.0, -1,
                  cv2.LINE_AA, 4)),
              ((0.05, 0.05, 0.07), lambda im, sx: cv2.circle(
                  im, px((sx * (ex - 1), ey)), int(round(2.0 * px_per_mm * 16)), 1.0, -1,
                  cv2.LINE_AA, 4)),
              (tuple(_HAIR_BGR * 1.2), lambda im, sx: cv2.ellipse(
                  im, px((sx * ex, _BROW_Y - 8)), ax(17, 10), 0, 205, 335, 1.0, brow,
                  cv2.LINE_AA, 4)),
              ((0.22, 0.24, 0.34), lambda im, sx: cv2.ellipse(
                  im, px((sx * nx, ny)), ax(3.5, 2.0), 0, 0, 360, 1.0, -1, cv2.LINE_AA, 4))]
    for colour, draw in layers:
        mask = np.zeros((h, w), np.float32)
        for side in (-1, 1):
            draw(mask, side)
        mask = mask[..., None]
        tex = tex * (1 - mask) + np.array(colour, np.float32) * mask
    return np.clip(tex, 0, 1).astype(np.float32), float(px_per_mm)


def make_backdrop(rng, *, kind: str = "clutter"):
    """A room wall behind the speaker: the plane z_body = ``wall_z`` mm (rig body frame,
    :func:`pipeline.demo.rig.rig_body_frame`).

    "clutter": a lit wall with shelves, frames, boxes and lines in warm or greyish colours,
    plus a few saturated blue and green objects placed where they image near the frame borders,
    far from the face (so that a face mask is needed). "plain": the lit wall only.

    Returns
    -------
    image : (H, W, 3) uint8 BGR
    origin_mm : (2,) body (X, Y) of the image's top-left corner (pixel edge), mm
    px_per_mm : float
    wall_z : float, mm
    """
    px_per_mm, wall_z = 0.5, 1800.0
    origin = np.array([-1300.0, -950.0])
    w, h = int(2600 * px_per_mm), int(1900 * px_per_mm)
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    light = 0.75 + 0.25 * np.exp(-(((jj - w * 0.55) / (0.6 * w)) ** 2 + ((ii - h * 0.3) / (0.7 * h)) ** 2))
    wall = np.array([150.0, 165.0, 178.0], np.float32)
    image = wall * light[..., None] * (1 + 0.02 * _smooth_noise(rng, (h, w), 6))[..., None]
    image = image.astype(np.float32)

    def colour(kind_hue=None):
        if kind_hue is None:                 # warm or greyish: never a sticker hue
            hue = rng.choice([rng.uniform(0, 40), rng.uniform(280, 360), rng.uniform(0, 360)])
            sat = rng.uniform(0.25, 0.6) if hue < 40 or hue > 280 else rng.uniform(0.0, 0.2)
        else:
            hue, sat = kind_hue, rng.uniform(0.6, 0.9)
        hsv = np.array([[[hue / 2, sat * 255, rng.uniform(60, 220)]]], np.float32).astype(np.uint8)
        return tuple(float(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])

    def to_px(X, Y):
        return int((X - origin[0]) * px_per_mm), int((Y - origin[1]) * px_per_mm)

    if kind == "clutter":
        for _ in range(45):
            X, Y = rng.uniform(-1300, 1300), rng.uniform(-950, 950)
            sw, sh = rng.uniform(40, 400, size=2)
            p0, p1 = to_px(X, Y), to_px(X + sw, Y + sh)
            shape = rng.integers(0, 4)
            c = colour()
            if shape == 0:
                cv2.rectangle(image, p0, p1, c, -1, cv2.LINE_AA)
            elif shape == 1:
                cv2.rectangle(image, p0, p1, c, int(rng.integers(2, 8)), cv2.LINE_AA)
            elif shape == 2:
                cv2.circle(image, p0, int(sw * px_per_mm / 2), c, -1, cv2.LINE_AA)
            else:
                cv2.line(image, p0, p1, c, int(rng.integers(1, 5)), cv2.LINE_AA)
        for hue in (215.0, 125.0, 200.0, 140.0):   # blue and green things, far from the face
            # Inner edge 760–920 mm left or right of the centre line: near the outer border of
            # one camera's picture (the left camera sees the wall from −470 to +970 mm), out of
            # the other's.
            side = rng.choice([-1.0, 1.0])
            inner = side * rng.uniform(760, 920)
            Y = rng.uniform(-650, 450)
            size = rng.uniform(40, 160)
            X = inner if side > 0 else inner - size
            if rng.uniform() < 0.5:
                cv2.rectangle(image, to_px(X, Y), to_px(X + size, Y + size * 1.5), colour(hue), -1,
                              cv2.LINE_AA)
            else:
                cv2.circle(image, to_px(X + size / 2, Y), int(size * px_per_mm / 2), colour(hue),
                           -1, cv2.LINE_AA)
        image *= (0.85 + 0.15 * light)[..., None]
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    return np.clip(image, 0, 255).astype(np.uint8), origin, px_per_mm, wall_z


@dataclass(frozen=True)
class RenderedPair:
    """One stereo frame pair and its ground truth.

    Attributes
    ----------
    left, right : (480, 640, 3) uint8
        BGR images of the left (camera 0) and right camera.
    points_px : (2, M, 2) float64
        True distorted image positions of the sticker centres (OpenCV pixel convention).
    visible : (2, M) bool
        The sticker faces the camera (within 75°), is not hidden by the head or an occluder and its
        centre lies inside the image.
    """
    left: np.ndarray
    right: np.ndarray
    points_px: np.ndarray
    visible: np.ndarray


@dataclass(frozen=True)
class StickerVariation:
    """How much the stickers differ from each other (one draw per sticker, fixed for the take).

    Attributes
    ----------
    radius_mm : (low, high) sticker radius
    hue : (low, high) where in its colour class's hue range a sticker's hue lies (0 = the
        range's start, 1 = its end; the default keeps to the middle fifth)
    value : (low, high) the sticker's brightness (HSV value) in full light
    saturation_scale : (low, high) factor on the class's saturation (below 1: faded stickers)
    """
    radius_mm: tuple[float, float] = (3.0, 3.0)
    hue: tuple[float, float] = (0.4, 0.6)
    value: tuple[float, float] = (0.78, 0.9)
    saturation_scale: tuple[float, float] = (0.95, 1.0)


@dataclass(frozen=True)
class _Camera:
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray                 # rig -> camera
    t: np.ndarray
    ray_x: np.ndarray             # (H, W) float32, x/z of each pixel's ray (camera frame)
    ray_y: np.ndarray
    background: np.ndarray        # (H, W, 3) uint8


def _depth_tolerance_mm(markers_head_mm: np.ndarray) -> np.ndarray:
    """(M,) depth tolerance of each sticker against the ray-cast skin, mm.

    The ray-cast skin is the neutral surface, but a sticker moves with its skin (the chin and
    lower lip go down and back as the jaw opens): a sticker that sank below the neutral surface
    by ``d`` mm is on skin that sank with it, so it is hidden only by something more than
    ``_DEPTH_TOLERANCE_MM + d`` in front of it (the nose, the muzzle, the other cheek).
    """
    z, _ = head_surface.front_surface(markers_head_mm[:, 0], markers_head_mm[:, 1])
    sink = np.nan_to_num(z - markers_head_mm[:, 2], nan=0.0)
    return _DEPTH_TOLERANCE_MM + np.clip(sink, 0.0, None)


def _catmull_rom_closed(points: np.ndarray, *, per_segment: int = 5) -> np.ndarray:
    """Closed Catmull–Rom curve through ``points`` (N, 2) → (N·per_segment, 2)."""
    p0, p1 = np.roll(points, 1, axis=0), points
    p2, p3 = np.roll(points, -1, axis=0), np.roll(points, -2, axis=0)
    t = (np.arange(per_segment) / per_segment)[:, None, None]
    curve = 0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2
                   + (-p0 + 3 * p1 - 3 * p2 + p3) * t ** 3)
    return curve.transpose(1, 0, 2).reshape(-1, 2)


class StereoRenderer:
    """Renders the demo speaker's face with stickers through both cameras of a rig.

    Parameters
    ----------
    calibration : StereoCalibration
        The true rig (image size, intrinsics, distortion, R, T_mm).
    layout : MarkerLayout
        The markers; their colour classes set the sticker hues, their ``neutral_mm`` the
        sticker orientation (the skin normal of ``head_surface.front_surface`` there) and the
        outer-lip markers (FDP 8.1–8.8) the lips.
    rng : numpy.random.Generator
        Fixes the background, the skin texture and the stickers' slight colour differences.
    sticker_radius_mm : float
        The radius of every sticker (without ``stickers``).
    background : {"clutter", "plain"}
    stickers : StickerVariation, optional
        Stickers of varied size and colour; replaces ``sticker_radius_mm``.
    """

    def __init__(self, calibration, layout, *, rng: np.random.Generator,
                 sticker_radius_mm: float = 3.0, background: str = "clutter",
                 stickers: StickerVariation | None = None) -> None:
        if not sticker_radius_mm > 0:
            raise FacelabError(f"must be > 0, got {sticker_radius_mm}", field="sticker_radius_mm")
        if stickers is not None and not stickers.radius_mm[0] > 0:
            raise FacelabError(f"must be > 0, got {stickers.radius_mm}", field="stickers.radius_mm")
        if background not in ("clutter", "plain"):
            raise FacelabError(f"must be 'clutter' or 'plain', got {background!r}",
                               field="background")
        for m in layout.markers:
            if m.color not in layout.colors:
                raise FacelabError(f"marker {m.name!r} uses colour {m.color!r}, which is not "
                                   f"defined under [colors]", field="markers")
        self.image_size = tuple(int(v) for v in calibration.image_size)
        self.sticker_radius_mm = float(sticker_radius_mm)
        self.stickers = stickers or StickerVariation(radius_mm=(self.sticker_radius_mm,) * 2)
        self.layout = layout
        w, h = self.image_size
        backdrop, backdrop_origin_mm, backdrop_px_per_mm, wall_z = make_backdrop(
            rng, kind=background)
        R_body, body_origin = rig_body_frame(calibration)
        cams = []
        for (K, D), (R, t) in zip(((calibration.K1, calibration.D1),
                                   (calibration.K2, calibration.D2)), camera_poses(calibration)):
            K = np.asarray(K, float)
            D = np.asarray(D, float).ravel()
            rays = pixel_rays(K, D, (w, h)).astype(np.float32)
            ray_x, ray_y = np.ascontiguousarray(rays[..., 0]), np.ascontiguousarray(rays[..., 1])
            # Background: the wall z_body = wall_z (facing the rig, behind the head) seen along
            # each pixel's ray, in body coordinates.
            d_body = (np.stack([ray_x, ray_y, np.ones_like(ray_x)], axis=-1)
                      @ (R @ R_body).astype(np.float32))
            centre = R_body.T @ (-R.T @ t - body_origin)
            s = (wall_z - centre[2]) / d_body[..., 2]
            X = centre[0] + s * d_body[..., 0]
            Y = centre[1] + s * d_body[..., 1]
            map_x = ((X - backdrop_origin_mm[0]) * backdrop_px_per_mm - 0.5).astype(np.float32)
            map_y = ((Y - backdrop_origin_mm[1]) * backdrop_px_per_mm - 0.5).astype(np.float32)
            bg = cv2.remap(backdrop, map_x, map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT)
            cams.append(_Camera(K=K, D=D, R=np.asarray(R, float), t=np.asarray(t, float),
                                ray_x=ray_x, ray_y=ray_y, background=bg))
        self._cams = cams
        self._skin, self._skin_px_per_mm = make_skin_texture(rng)
        self._skin_work = self._skin.copy()
        self._init_stickers(rng)
        self._init_lips()
        self._init_noise(rng)
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        self._ellipsoid_boxes_mm = [np.array(e.centre_mm) + signs * np.array(e.semi_axes_mm)
                                    for e in head_surface.ELLIPSOIDS]
        self._head_box_mm = np.concatenate(self._ellipsoid_boxes_mm)

    # ------------------------------------------------------------------ precomputation
    def _init_stickers(self, rng) -> None:
        neutral = self.layout.neutral_mm
        _, normals = head_surface.front_surface(neutral[:, 0], neutral[:, 1])
        normals = np.where(np.isfinite(normals).all(axis=1, keepdims=True), normals,
                           np.array([0.0, 0.0, 1.0]))
        helper = np.where(np.abs(normals[:, 1:2]) < 0.9, np.array([0.0, 1.0, 0.0]),
                          np.array([1.0, 0.0, 0.0]))
        u = np.cross(helper, normals)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(normals, u)
        angle = np.linspace(0, 2 * np.pi, _OUTLINE_POINTS, endpoint=False)
        var = self.stickers
        hsv = []
        for m in self.layout.markers:
            cc = self.layout.colors[m.color]
            lo, hi = cc.hue_deg
            span = (hi - lo) % 360.0
            hue = (lo + span * rng.uniform(*var.hue)) % 360.0
            sat = max(0.75, min(0.95, cc.saturation_min + 0.45)) * rng.uniform(*var.saturation_scale)
            hsv.append((hue, min(sat, 1.0), rng.uniform(*var.value)))
        self._sticker_hsv = np.array(hsv, dtype=float).reshape(-1, 3)
        lo_r, hi_r = var.radius_mm
        # one radius per sticker, drawn only when they differ (the draws above stay as they were)
        radius = (np.full(len(neutral), lo_r) if lo_r == hi_r
                  else rng.uniform(lo_r, hi_r, len(neutral)))
        self.sticker_radii_mm = radius
        # (M, P, 3) outline offsets in the head frame, mm
        self._outline_mm = radius[:, None, None] * (
            np.cos(angle)[None, :, None] * u[:, None, :] + np.sin(angle)[None, :, None] * v[:, None, :])
        self._normals_head = normals

    def _init_lips(self) -> None:
        idx = [i for i, m in enumerate(self.layout.markers) if m.fdp in _OUTER_LIP_FDPS]
        self._lip_idx = None
        if len(idx) < 4:
            return
        neutral = self.layout.neutral_mm[idx, :2]
        centre = neutral.mean(axis=0)
        order = np.argsort(np.arctan2(neutral[:, 1] - centre[1], neutral[:, 0] - centre[0]))
        self._lip_idx = np.array(idx)[order]
        # Inner lip line = outer contour pulled back by each point's neutral offset from the
        # mouth line (so the neutral mouth is closed) and 25 % toward the centre in x.
        self._lip_pull_mm = np.stack([0.25 * (neutral[order, 0] - centre[0]),
                                      neutral[order, 1] - centre[1]], axis=1)
        lo = self.layout.neutral_mm[idx, :2].min(axis=0) - 25.0
        hi = self.layout.neutral_mm[idx, :2].max(axis=0) + 25.0
        x0, x1, y0, y1 = SKIN_EXTENT_MM
        p = self._skin_px_per_mm
        c0 = int(np.clip((lo[0] - x0) * p, 0, self._skin.shape[1]))
        c1 = int(np.clip((hi[0] - x0) * p, 0, self._skin.shape[1]))
        r0 = int(np.clip((y1 - hi[1]) * p, 0, self._skin.shape[0]))
        r1 = int(np.clip((y1 - lo[1]) * p, 0, self._skin.shape[0]))
        self._mouth_roi = (r0, r1, c0, c1)

    def _init_noise(self, rng) -> None:
        w, h = self.image_size
        self._noise_pad = 48
        # Demosaiced sensor noise is mostly common to the three channels (luma), a little chroma.
        shape = (h + self._noise_pad, w + self._noise_pad)
        table = (rng.standard_normal(shape)[..., None] * 0.95
                 + rng.standard_normal(shape + (3,)) * 0.31) * 64.0
        self._noise = np.clip(np.rint(table), -300, 300).astype(np.int16)
        level = np.arange(256, dtype=float)
        sigma = np.sqrt(0.7 ** 2 + 0.01 * level)         # read noise + shot noise, grey levels
        self._noise_gain = np.clip(np.rint(sigma * 32.0), 0, 255).astype(np.uint8)

    # ------------------------------------------------------------------ per frame
    def _update_mouth(self, markers_head_mm: np.ndarray) -> None:
        if self._lip_idx is None:
            return
        r0, r1, c0, c1 = self._mouth_roi
        base = self._skin[r0:r1, c0:c1]
        x0, _, _, y1 = SKIN_EXTENT_MM
        p = self._skin_px_per_mm
        outer = markers_head_mm[self._lip_idx, :2]
        inner = outer - self._lip_pull_mm
        line = inner[:, 1].mean()
        up = self._lip_pull_mm[:, 1] > 0.5
        down = self._lip_pull_mm[:, 1] < -0.5
        inner[up, 1] = np.maximum(inner[up, 1], line)
        inner[down, 1] = np.minimum(inner[down, 1], line)

        def to_px(points):
            px = np.stack([(points[:, 0] - x0) * p - c0, (y1 - points[:, 1]) * p - r0], axis=1)
            return np.rint(_catmull_rom_closed(px) * 16).astype(np.int32)

        lips = np.zeros(base.shape[:2], np.uint8)
        cv2.fillPoly(lips, [to_px(outer)], 255, cv2.LINE_AA, shift=4)
        opening = np.zeros_like(lips)
        gap = inner[up, 1].max(initial=line) - inner[down, 1].min(initial=line)
        if gap > 0.3:
            cv2.fillPoly(opening, [to_px(inner)], 255, cv2.LINE_AA, shift=4)
        a = (lips.astype(np.float32) / 255.0)[..., None]
        o = (opening.astype(np.float32) / 255.0)[..., None]
        tint = (_LIP_COLOUR_BGR / 255.0 / np.array([0.55, 0.64, 0.80])).astype(np.float32)
        lipped = base * (1 - a) + base * tint * a
        self._skin_work[r0:r1, c0:c1] = lipped * (1 - o) + (_MOUTH_COLOUR_BGR / 255.0) * o

    def _bbox(self, cam: _Camera, box_mm, R_hc, t_hc):
        """Pixel box (x0, x1, y0, y1) that holds the projection of a head-frame box's corners."""
        w, h = self.image_size
        pts = box_mm @ R_hc.T + t_hc
        if np.any(pts[:, 2] < 10.0):
            return 0, w, 0, h
        px = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)[0].reshape(-1, 2)
        x0, y0 = np.floor(px.min(axis=0)).astype(int) - 6
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 7
        return max(x0, 0), min(x1, w), max(y0, 0), min(y1, h)

    def _shade_head(self, cam: _Camera, R_head, R_hc, t_hc, image, zbuf) -> None:
        """Ray-cast the head ellipsoids inside their bounding boxes; write colour and depth."""
        X0, X1, Y0, Y1 = self._bbox(cam, self._head_box_mm, R_hc, t_hc)
        if X1 <= X0 or Y1 <= Y0:
            return
        M = R_hc.T.astype(np.float32)                    # camera -> head rotation
        o_h = -R_hc.T @ t_hc                             # camera centre, head frame
        rx, ry = cam.ray_x[Y0:Y1, X0:X1], cam.ray_y[Y0:Y1, X0:X1]
        d = [M[i, 0] * rx + M[i, 1] * ry + M[i, 2] for i in range(3)]
        best = np.full(rx.shape, np.inf, np.float32)
        n = [np.zeros(rx.shape, np.float32) for _ in range(3)]
        for e, box in zip(head_surface.ELLIPSOIDS, self._ellipsoid_boxes_mm):
            x0, x1, y0, y1 = self._bbox(cam, box, R_hc, t_hc)
            x0, x1, y0, y1 = max(x0, X0) - X0, min(x1, X1) - X0, max(y0, Y0) - Y0, min(y1, Y1) - Y0
            if x1 <= x0 or y1 <= y0:
                continue
            sub = (slice(y0, y1), slice(x0, x1))
            inv_a = (1.0 / np.asarray(e.semi_axes_mm)).astype(np.float32)
            oc = ((o_h - np.asarray(e.centre_mm)) * inv_a).astype(np.float32)
            ds = [d[i][sub] * inv_a[i] for i in range(3)]
            A = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
            B = ds[0] * oc[0] + ds[1] * oc[1] + ds[2] * oc[2]
            disc = B * B - A * np.float32(oc @ oc - 1.0)
            inside = disc > 0
            np.maximum(disc, 0, out=disc)
            s = (-B - np.sqrt(disc)) / A
            closer = inside & (s > 0) & (s < best[sub])
            best[sub][closer] = s[closer]
            for i in range(3):                           # unnormalised gradient (p - c)/a²
                g = (oc[i] + s * ds[i]) * inv_a[i]
                n[i][sub][closer] = g[closer]
        hit = np.isfinite(best)
        if not hit.any():
            return
        zbuf[Y0:Y1, X0:X1] = best
        sel = np.flatnonzero(hit)                        # shade only the pixels on the head
        s = best.ravel()[sel]                            # = camera z depth (ray has z = 1)
        d = [c.ravel()[sel] for c in d]
        n = [c.ravel()[sel] for c in n]
        px_, py_, pz_ = (np.float32(o_h[i]) + s * d[i] for i in range(3))
        inv = 1.0 / np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] + np.float32(1e-12))
        light = (R_head.T @ _LIGHT_RIG).astype(np.float32)       # head frame
        ndotl = np.maximum((n[0] * light[0] + n[1] * light[1] + n[2] * light[2]) * inv, 0)
        dlen = 1.0 / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        hx, hy, hz = (light[0] - d[0] * dlen, light[1] - d[1] * dlen, light[2] - d[2] * dlen)
        hinv = inv / np.sqrt(hx * hx + hy * hy + hz * hz + np.float32(1e-12))
        ndoth = np.maximum((n[0] * hx + n[1] * hy + n[2] * hz) * hinv, 0)
        ndoth *= ndoth                                   # ** 24 by repeated squaring and a cube
        ndoth *= ndoth
        ndoth *= ndoth
        spec = np.float32(_SPECULAR * 255.0) * ndoth * ndoth * ndoth
        sx0, _, _, sy1 = SKIN_EXTENT_MM
        pp = np.float32(self._skin_px_per_mm)
        count = sel.size
        rows = -(-count // 256)                          # remap wants < 32767 columns
        maps = np.zeros((2, rows * 256), np.float32)
        maps[0, :count] = (px_ - np.float32(sx0)) * pp - np.float32(0.5)
        maps[1, :count] = (np.float32(sy1) - py_) * pp - np.float32(0.5)
        albedo = cv2.remap(self._skin_work, maps[0].reshape(rows, 256), maps[1].reshape(rows, 256),
                           cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)[:count]
        hair = (np.clip((-pz_ - np.float32(32.0)) * np.float32(0.15), 0, 1)   # temples, back
                * np.clip((py_ - np.float32(_EYE_XY[1] + 8)) * np.float32(0.15), 0, 1))
        shade = (np.float32(_AMBIENT) + np.float32(_DIFFUSE) * ndotl) * np.float32(255.0)
        shade *= 1 - np.float32(0.65) * hair
        spec *= 1 - np.float32(0.8) * hair
        colour = albedo * shade[:, None] + spec[:, None]
        pixel_rows, pixel_cols = np.divmod(sel, X1 - X0)
        image[Y0 + pixel_rows, X0 + pixel_cols] = np.clip(colour, 0, 255).astype(np.uint8)

    def _draw_stickers(self, cam, R_hc, t_hc, markers_head_mm, image, zbuf, R_head):
        """Draw the visible stickers; return (points_px (M, 2), visible (M,), depth_mm (M,))."""
        w, h = self.image_size
        m_cam = markers_head_mm @ R_hc.T + t_hc
        rvec = cv2.Rodrigues(R_hc)[0]
        centres = cv2.projectPoints(markers_head_mm.astype(np.float64), rvec, t_hc,
                                    cam.K, cam.D)[0].reshape(-1, 2)
        normals_cam = self._normals_head @ R_hc.T
        facing = (np.einsum("ij,ij->i", normals_cam, -m_cam)          # within 75° of the view
                  > _FACING_COS * np.linalg.norm(m_cam, axis=1))
        inside = ((m_cam[:, 2] > 1.0) & (centres[:, 0] >= 0) & (centres[:, 0] <= w - 1)
                  & (centres[:, 1] >= 0) & (centres[:, 1] <= h - 1))
        visible = facing & inside
        ci = np.clip(np.rint(centres).astype(int), [0, 0], [w - 1, h - 1])
        tolerance = _depth_tolerance_mm(markers_head_mm)
        visible &= zbuf[ci[:, 1], ci[:, 0]] >= m_cam[:, 2] - tolerance
        todo = np.flatnonzero(visible)
        if todo.size == 0:
            return centres, visible, m_cam[:, 2]
        outline = (markers_head_mm[todo, None, :] + self._outline_mm[todo]).reshape(-1, 3)
        ring = cv2.projectPoints(outline, rvec, t_hc, cam.K, cam.D)[0].reshape(
            len(todo), _OUTLINE_POINTS, 2)
        light = R_head.T @ _LIGHT_RIG
        lambert = _AMBIENT + _DIFFUSE * np.maximum(self._normals_head[todo] @ light, 0)
        hsv = self._sticker_hsv[todo].copy()
        hsv[:, 2] = np.clip(hsv[:, 2] * lambert, 0, 1)
        bgr = cv2.cvtColor(np.array([[[hh / 2.0, ss * 255, vv * 255] for hh, ss, vv in hsv]],
                                    np.float32).astype(np.uint8), cv2.COLOR_HSV2BGR)[0]
        for j, m in enumerate(todo):
            lo = np.floor(ring[j].min(axis=0)).astype(int) - 2
            hi = np.ceil(ring[j].max(axis=0)).astype(int) + 3
            lo = np.maximum(lo, 0)
            hi = np.minimum(hi, [w, h])
            if np.any(hi <= lo):
                continue
            # Coverage by 4×4 supersampling: pixel i spans sub-pixels 4i … 4i+3, its centre
            # is at 4i + 1.5; the polygon goes in at 1/16 sub-pixel precision (shift=4).
            size = (hi[0] - lo[0], hi[1] - lo[1])
            fine = np.zeros((size[1] * _SUPER, size[0] * _SUPER), np.uint8)
            pts = np.rint(((ring[j] - lo) * _SUPER + (_SUPER - 1) / 2) * 16).astype(np.int32)
            cv2.fillPoly(fine, [pts], 255, cv2.LINE_AA, shift=4)
            cover = cv2.resize(fine, size, interpolation=cv2.INTER_AREA)
            depth_ok = zbuf[lo[1]:hi[1], lo[0]:hi[0]] >= m_cam[m, 2] - tolerance[m]
            a = (cover.astype(np.float32) * (depth_ok / 255.0))[..., None]
            roi = image[lo[1]:hi[1], lo[0]:hi[0]]
            roi[:] = np.rint(roi * (1 - a) + bgr[j].astype(np.float32) * a).astype(np.uint8)
        return centres, visible, m_cam[:, 2]

    def _draw_occluders(self, cam, occluders, image, zbuf, centres, visible, depth):
        """Draw capsules (p0, p1, radius_mm[, bgr]) given in the rig frame; hide stickers behind
        them."""
        w, h = self.image_size
        for capsule in occluders:
            p0, p1, radius = capsule[:3]
            colour = np.asarray(capsule[3] if len(capsule) > 3 else (46.0, 52.0, 64.0), float)
            p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
            length = np.linalg.norm(p1 - p0)
            n_samples = int(np.clip(np.ceil(length / max(radius * 0.5, 1e-3)), 2, 200)) + 1
            samples = p0 + np.linspace(0, 1, n_samples)[:, None] * (p1 - p0)
            cam_pts = samples @ cam.R.T + cam.t
            front = cam_pts[:, 2] > radius + 1.0
            if not front.any():
                continue
            cam_pts = cam_pts[front]
            px = cv2.projectPoints(cam_pts, np.zeros(3), np.zeros(3), cam.K, cam.D)[0].reshape(-1, 2)
            r_px = cam.K[0, 0] * radius / cam_pts[:, 2]
            occ_depth = np.full((h, w), np.inf, np.float32)
            for k in np.argsort(-cam_pts[:, 2]):       # far to near: nearest wins
                cv2.circle(occ_depth, tuple(np.rint(px[k] * 16).astype(int)),
                           int(np.rint(r_px[k] * 16)), float(cam_pts[k, 2] - radius), -1,
                           cv2.LINE_8, shift=4)
            front_mask = occ_depth < zbuf
            shade = np.clip(1.0 - 0.002 * (occ_depth - occ_depth[front_mask].min(initial=0)),
                            0.6, 1.0)[front_mask]
            image[front_mask] = (colour * shade[:, None]).astype(np.uint8)
            zbuf[front_mask] = occ_depth[front_mask]
            ci = np.clip(np.rint(centres).astype(int), [0, 0], [w - 1, h - 1])
            visible &= ~(occ_depth[ci[:, 1], ci[:, 0]] < depth)

    def _finish(self, image, *, flicker, rng, blur_px=None) -> np.ndarray:
        """Motion blur, optical blur, brightness flicker and sensor noise (Gaussian read + shot
        noise)."""
        if blur_px is not None:
            image = motion_blur(image, blur_px)
        image = cv2.GaussianBlur(image, (3, 3), 0.6)
        lut = np.clip(np.rint(np.arange(256) * flicker), 0, 255).astype(np.uint8)
        image = cv2.LUT(image, lut)
        h, w = image.shape[:2]
        dy, dx = rng.integers(0, self._noise_pad, size=2)
        table = self._noise[dy:dy + h, dx:dx + w]
        gain = cv2.LUT(image, self._noise_gain).astype(np.int16)
        noise = cv2.multiply(table, gain, scale=1.0 / (64 * 32), dtype=cv2.CV_16S)
        return cv2.add(image.astype(np.int16), noise, dtype=cv2.CV_8U)

    def render(self, R_head: np.ndarray, t_head: np.ndarray, markers_head_mm: np.ndarray, *,
               occluders=(), rng: np.random.Generator, gain: float = 1.0,
               blur_px: np.ndarray | None = None) -> RenderedPair:
        """Render one frame pair.

        Parameters
        ----------
        R_head : (3, 3) rotation, t_head : (3,) mm
            Head pose: ``X_rig = R_head X_head + t_head``.
        markers_head_mm : (M, 3)
            Current (displaced) marker positions in the head frame, mm, in layout order.
        occluders : sequence of (p0 (3,), p1 (3,), radius_mm[, bgr])
            Capsules (a pen, a hand, a microphone: :mod:`pipeline.demo.occluders`) in the rig
            frame, drawn over what they cover (dark grey without a colour).
        rng : numpy.random.Generator
            Sensor noise and flicker of this frame.
        gain : float
            The scene's brightness this frame (1 = the lab's usual light).
        blur_px : (2, 2) array, optional
            Per camera, the image motion (px) of the face during the exposure: the image is
            blurred along it, centred on the frame's time, so ``points_px`` stay the centres.

        Returns
        -------
        RenderedPair
        """
        R_head = np.asarray(R_head, float)
        t_head = np.asarray(t_head, float).reshape(3)
        markers = np.asarray(markers_head_mm, float)
        n_markers = len(self.layout.markers)
        if markers.shape != (n_markers, 3):
            raise FacelabError(f"must have shape ({n_markers}, 3), got {markers.shape}",
                               field="markers_head_mm")
        if R_head.shape != (3, 3) or not np.allclose(R_head @ R_head.T, np.eye(3), atol=1e-6):
            raise FacelabError("must be a 3×3 rotation matrix", field="R_head")
        self._update_mouth(markers)
        flicker = (1.0 + rng.uniform(-0.02, 0.02)) * gain
        images: list[np.ndarray] = []
        points, visible = [], []
        w, h = self.image_size
        for cam in self._cams:
            R_hc = cam.R @ R_head
            t_hc = cam.R @ t_head + cam.t
            image = cam.background.copy()
            zbuf = np.full((h, w), np.inf, np.float32)
            self._shade_head(cam, R_head, R_hc, t_hc, image, zbuf)
            centres, vis, depth = self._draw_stickers(cam, R_hc, t_hc, markers, image, zbuf,
                                                      R_head)
            if occluders:
                self._draw_occluders(cam, occluders, image, zbuf, centres, vis, depth)
            images.append(self._finish(image, flicker=flicker * (1 + rng.normal(0, 0.002)),
                                       rng=rng, blur_px=None if blur_px is None
                                       else blur_px[len(images)]))
            points.append(centres)
            visible.append(vis)
        return RenderedPair(left=images[0], right=images[1], points_px=np.stack(points),
                            visible=np.stack(visible))


def motion_blur(image: np.ndarray, motion_px) -> np.ndarray:
    """``image`` blurred along the straight motion ``motion_px`` (dx, dy) of the exposure,
    centred: a line kernel as long as the motion (nothing below 0.5 px)."""
    dx, dy = (float(v) for v in motion_px)
    length = float(np.hypot(dx, dy))
    if not np.isfinite(length) or length < 0.5:
        return image
    half = int(np.ceil(length / 2)) + 1
    size = 2 * half + 1
    fine = np.zeros((size * _SUPER, size * _SUPER), np.float32)
    c = (size * _SUPER - 1) / 2
    p0 = np.rint(((c - dx * _SUPER / 2), (c - dy * _SUPER / 2))).astype(int)
    p1 = np.rint(((c + dx * _SUPER / 2), (c + dy * _SUPER / 2))).astype(int)
    cv2.line(fine, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), 1.0, max(1, _SUPER // 2))
    kernel = cv2.resize(fine, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    kernel = kernel / float(kernel.sum())
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)
