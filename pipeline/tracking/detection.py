"""Marker detection in one camera image (paper, section 2, first paragraph).

Consumes a BGR video frame (``(H, W, 3)`` uint8, as ``cv2.VideoCapture`` reads it) and the
marker layout's colour classes (:class:`~pipeline.formats.markers.MarkerLayout`); produces the
face mask (:func:`face_mask`, ``(H, W)`` bool) and :class:`Candidates`: sub-pixel centroids of
the coloured stickers found on the face, with their colour class, area and circularity.

The steps are the paper's:

1. face mask: skin-tone thresholding in HSV, morphological opening, connected components; the
   face is the large skin blob enclosing the most non-skin spots (stickers, eyes, nostrils;
   a flat background object encloses none), with its holes filled, plus the skin pieces
   centred within its widened bounding box (the chin below open lips, parts cut off by an
   occluder). A skin-coloured background
   object that touches the face merges with it (colour cannot separate them);
2. per colour class: hue thresholding (``ColorClass.hue_deg``, wrapping ranges allowed) with
   the class's minimum saturation, inside the face mask dilated by a few pixels so that stickers
   at the face's edge count;
3. connected components, area thresholding, and elimination of false candidates by the
   circularity of Shapiro & Stockman (mean radial distance of the boundary pixels from the
   centroid divided by its standard deviation: large for a disc, small for an elongated or
   ragged blob);
4. the centroid of each remaining component, weighted by the colour-membership strength
   (saturation above the class minimum), in OpenCV pixel coordinates of the distorted image
   (pixel centres at integers).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.markers import ColorClass, MarkerLayout


@dataclass(frozen=True)
class DetectionParams:
    """Thresholds of marker detection (pixels at 640×480; hue in degrees 0–360).

    Attributes
    ----------
    skin_hue_deg : (lo, hi) hue range of skin, degrees (may wrap, lo > hi).
    skin_saturation : (lo, hi) saturation range of skin, 0–1.
    skin_value_min : minimum HSV value (brightness) of skin, 0–1.
    skin_open_px : diameter of the opening that removes skin-coloured specks and rims, px.
    face_min_area_px : smallest face blob, px².
    face_piece_min_area_px : smallest skin blob, centred within the face's bounding box
        (widened by 10 % sideways, 30 % up and down), that is added to the face (a piece cut off
        by an occluder or by the lips), px².
    hole_area_px : (lo, hi) area of an enclosed non-skin spot that counts toward "face", px².
    mask_margin_px : the face mask is dilated by this much before looking for stickers, px.
    marker_value_min : minimum HSV value of a sticker pixel, 0–1.
    area_px : (lo, hi) accepted sticker area, px².
    circularity_min : smallest accepted Shapiro–Stockman circularity (mean/std of the radial
        distance of the boundary); a digital disc of radius 4 px scores about 13, a 2:1 ellipse
        about 4, a 4:1 ellipse (a sticker seen 75° from its normal) about 2.4, and a long streak
        tends to √3 ≈ 1.73 (the radial distance is then uniform).
    """
    skin_hue_deg: tuple[float, float] = (6.0, 30.0)
    skin_saturation: tuple[float, float] = (0.2, 0.62)
    skin_value_min: float = 0.15
    skin_open_px: int = 9
    face_min_area_px: float = 2000.0
    face_piece_min_area_px: float = 150.0
    hole_area_px: tuple[float, float] = (20.0, 1500.0)
    mask_margin_px: int = 7
    marker_value_min: float = 0.12
    area_px: tuple[float, float] = (6.0, 250.0)
    circularity_min: float = 1.9


@dataclass(frozen=True)
class Candidates:
    """Marker candidates in one image.

    Attributes
    ----------
    xy_px : (K, 2) float64 sub-pixel centroids (x, y), distorted image, pixels.
    color : (K,) str colour-class names (keys of the layout's ``colors``).
    area_px : (K,) float64 component areas, px².
    circularity : (K,) float64 Shapiro–Stockman circularity (inf for a blob without spread).
    """
    xy_px: np.ndarray
    color: np.ndarray
    area_px: np.ndarray
    circularity: np.ndarray

    def __len__(self) -> int:
        return int(self.xy_px.shape[0])

    def of_color(self, name: str) -> np.ndarray:
        """(k,) indices of the candidates of colour class ``name``."""
        return np.flatnonzero(self.color == name)

    @classmethod
    def empty(cls) -> Candidates:
        return cls(np.zeros((0, 2)), np.zeros(0, dtype="<U1"), np.zeros(0), np.zeros(0))


def _check_image(image_bgr: np.ndarray) -> np.ndarray:
    image = np.asarray(image_bgr)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 8:
        raise FacelabError(f"must be an (H, W, 3) uint8 BGR image, got shape {image.shape} "
                           f"dtype {image.dtype}", field="image_bgr")
    return image


def _hue_intervals(contains) -> list[tuple[int, int]]:
    """Contiguous OpenCV hue intervals (0–179, inclusive) where ``contains(2·h)`` is True."""
    inside = np.asarray(contains(2.0 * np.arange(180)), dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[False], inside, [False]]).astype(int)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def _threshold(hsv: np.ndarray, contains, s_range: tuple[float, float],
               v_min: float) -> np.ndarray:
    """uint8 mask (0/255) of pixels whose hue ``contains`` accepts and whose S, V are in range."""
    s_lo, s_hi = int(np.ceil(255 * s_range[0])), int(np.floor(255 * s_range[1]))
    v_lo = int(np.ceil(255 * v_min))
    mask: np.ndarray = np.zeros(hsv.shape[:2], np.uint8)
    for lo, hi in _hue_intervals(contains):
        mask |= cv2.inRange(hsv, (lo, s_lo, v_lo), (hi, s_hi, 255))
    return mask


def _fill_holes(blob: np.ndarray) -> np.ndarray:
    """uint8 0/1 ``blob`` with every region not connected to the border filled."""
    padded = np.pad(blob, 1)
    outside = padded.copy()
    cv2.floodFill(outside, None, (0, 0), 1)
    return (blob | (1 - outside[1:-1, 1:-1])).astype(np.uint8)


def _count_holes(blob: np.ndarray, area_range: tuple[float, float]) -> tuple[int, np.ndarray]:
    """Number of enclosed holes with area in ``area_range`` and the filled blob (uint8 0/1)."""
    filled = _fill_holes(blob)
    n, _, stats, _ = cv2.connectedComponentsWithStats(filled - blob, connectivity=4)
    areas = stats[1:, cv2.CC_STAT_AREA]
    return int(np.count_nonzero((areas >= area_range[0]) & (areas <= area_range[1]))), filled


def face_mask(image_bgr: np.ndarray, *, params: DetectionParams = DetectionParams()) -> np.ndarray:
    """The speaker's face in ``image_bgr``: skin-tone pixels, the face blob, holes filled.

    The mask is computed at half resolution (for images at least 240 px high) and scaled up;
    pixel parameters are given at full resolution.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR image.
    params : detection thresholds (``skin_*``, ``face_min_area_px``, ``hole_area_px``).

    Returns
    -------
    (H, W) bool
        True on the face (stickers, eyes, mouth included); all False when no skin blob of at
        least ``face_min_area_px`` is found.
    """
    image = _check_image(image_bgr)
    f = 2 if min(image.shape[:2]) >= 240 else 1        # the mask is found at half resolution
    small = cv2.resize(image, (image.shape[1] // f, image.shape[0] // f),
                       interpolation=cv2.INTER_AREA) if f > 1 else image
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    hue_lo, hue_hi = params.skin_hue_deg
    skin_hue = ColorClass("skin", (hue_lo, hue_hi), 0.0)
    skin = _threshold(hsv, skin_hue.contains_hue, params.skin_saturation, params.skin_value_min)
    k = 2 * int(round((params.skin_open_px / f - 1) / 2)) + 1      # odd, at least 1
    skin_raw = skin
    skin = cv2.morphologyEx(skin, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    n, labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(
        skin, 8, cv2.CV_32S, cv2.CCL_SPAGHETTI)
    holes_px = (params.hole_area_px[0] / f ** 2, params.hole_area_px[1] / f ** 2)
    best, best_key = None, None
    order = 1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA])
    for i in order[:6]:                               # the largest few blobs
        if stats[i, cv2.CC_STAT_AREA] * f ** 2 < params.face_min_area_px:
            break
        x, y, w, h = stats[i, :4]
        blob = (labels[y:y + h, x:x + w] == i).astype(np.uint8)
        holes, filled = _count_holes(blob, holes_px)
        key = (holes, int(stats[i, cv2.CC_STAT_AREA]))
        if best_key is None or key > best_key:
            best, best_key = (x, y, w, h, filled), key
    out = np.zeros(hsv.shape[:2], np.uint8)
    if best is not None:
        x, y, w, h, filled = best
        out[y:y + h, x:x + w] = filled
        # Pieces of the face cut off by an occluder (a hand, a pen) or by open lips: sizeable
        # skin blobs whose centre lies within the face's bounding box, widened.
        gx, gy = 0.1 * w, 0.3 * h                      # the chin may lie beyond the lips
        pieces = ((centroids[:, 0] >= x - gx) & (centroids[:, 0] < x + w + gx)
                  & (centroids[:, 1] >= y - gy) & (centroids[:, 1] < y + h + gy)
                  & (stats[:, cv2.CC_STAT_AREA] * f ** 2 >= params.face_piece_min_area_px))
        pieces[0] = False
        for i in np.flatnonzero(pieces):
            px, py, pw, ph = stats[i, :4]
            out[py:py + ph, px:px + pw] |= _fill_holes((labels[py:py + ph, px:px + pw] == i)
                                                       .astype(np.uint8))
        out = _with_sticker_strips(out, skin_raw, hsv, skin_hue, k)
        out = _convex_hull(out)
    if f > 1:
        out = cv2.resize(out, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
    return out.astype(bool)


def _with_sticker_strips(face: np.ndarray, skin: np.ndarray, hsv: np.ndarray, skin_hue,
                         k: int) -> np.ndarray:
    """``face`` (uint8 0/1) plus skin that the opening lost between densely packed stickers.

    Where the face is seen obliquely its stickers crowd together and the skin between them is
    thinner than the opening's kernel, so a strip of face near the silhouette falls out of the
    opened skin mask. Strongly coloured, non-skin-hued pixels right next to (unopened) ``skin``
    — stickers are surrounded by skin — are counted as skin, the union is opened, and its
    components that overlap ``face`` are added with their holes filled.
    """
    hue_skin = _threshold(hsv, skin_hue.contains_hue, (0.0, 1.0), 0.0)
    coloured = cv2.inRange(hsv, (0, 90, 31), (179, 255, 255)) & ~hue_skin
    near_skin = cv2.dilate(skin, np.ones((5, 5), np.uint8))
    union = cv2.morphologyEx(skin | (coloured & near_skin), cv2.MORPH_OPEN,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    _, labels = cv2.connectedComponents(union, connectivity=8)
    touching = np.unique(labels[(face > 0) & (union > 0)])
    touching = touching[touching > 0]
    if touching.size == 0:
        return face
    return np.maximum(face, _fill_holes(np.isin(labels, touching).astype(np.uint8)))


def _convex_hull(face: np.ndarray) -> np.ndarray:
    """``face`` (uint8 0/1) filled out to its convex hull.

    A face seen from the side is shaded dark toward its silhouette, and its chin and jaw are
    crowded with stickers, so the skin found there is ragged and a sticker at the silhouette
    can lie well outside it; the face itself is convex, and its hull takes these strips back
    without reaching out to background objects beside the head.
    """
    points = cv2.findNonZero(face)
    if points is None:
        return face
    hull = np.zeros_like(face)
    cv2.fillConvexPoly(hull, cv2.convexHull(points), 1)
    return np.maximum(face, hull)


def _components(binary: np.ndarray, weight: np.ndarray, params: DetectionParams):
    """Centroids, areas and circularities of the components of ``binary`` that pass the filters.

    Works on all components at once with ``np.bincount`` over the labelled pixels.
    """
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    area = stats[:, cv2.CC_STAT_AREA].astype(float)
    keep = (area >= params.area_px[0]) & (area <= params.area_px[1])
    keep[0] = False
    if not keep.any():
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    ys, xs = np.nonzero(binary)
    lab = labels[ys, xs]
    w = weight[ys, xs].astype(float) + 1e-3
    wsum = np.bincount(lab, w, minlength=n)
    cx = np.bincount(lab, w * xs, minlength=n) / np.maximum(wsum, 1e-12)
    cy = np.bincount(lab, w * ys, minlength=n) / np.maximum(wsum, 1e-12)
    # Boundary pixels: in the component, with a 4-neighbour outside it.
    inner: np.ndarray = cv2.erode(binary, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    by, bx = np.nonzero(binary & ~inner)
    blab: np.ndarray = labels[by, bx]              # int32 component labels
    r = np.hypot(bx - centroids[blab, 0], by - centroids[blab, 1])
    count = np.maximum(np.bincount(blab, minlength=n), 1)
    mean_r = np.bincount(blab, r, minlength=n) / count
    var_r = np.maximum(np.bincount(blab, r * r, minlength=n) / count - mean_r ** 2, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        circularity = np.where(var_r > 1e-12, mean_r / np.sqrt(var_r), np.inf)
    keep &= circularity >= params.circularity_min
    idx = np.flatnonzero(keep)
    return np.stack([cx[idx], cy[idx]], axis=1), area[idx], circularity[idx]


def detect_candidates(image_bgr: np.ndarray, layout: MarkerLayout, *, mask: np.ndarray | None = None,
                      params: DetectionParams = DetectionParams()) -> Candidates:
    """Marker candidates: coloured, round, sticker-sized blobs on the face.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR image.
    layout : the marker layout; its colour classes (hue range in degrees, minimum saturation)
        define what a sticker looks like.
    mask : (H, W) bool face mask; None computes :func:`face_mask`. It is dilated by
        ``params.mask_margin_px`` so that stickers at the face's edge count.
    params : detection thresholds.

    Returns
    -------
    Candidates
        Sorted by colour class (layout order), then by y.
    """
    image = _check_image(image_bgr)
    if mask is None:
        mask = face_mask(image, params=params)
    mask = np.asarray(mask)
    if mask.shape != image.shape[:2]:
        raise FacelabError(f"has shape {mask.shape}; the image is {image.shape[:2]}", field="mask")
    region: np.ndarray = mask.astype(np.uint8)
    if not region.any():
        return Candidates.empty()
    m = int(params.mask_margin_px)
    ys, xs = np.nonzero(region.any(axis=1))[0], np.nonzero(region.any(axis=0))[0]
    y0, y1 = max(ys[0] - m - 1, 0), min(ys[-1] + m + 2, region.shape[0])
    x0, x1 = max(xs[0] - m - 1, 0), min(xs[-1] + m + 2, region.shape[1])
    region = region[y0:y1, x0:x1]                      # work inside the face's bounding box
    if m > 0:
        region = cv2.dilate(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1)))
    hsv = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
    sat = hsv[..., 1]
    parts = []
    for colour in layout.colors.values():
        binary = _threshold(hsv, colour.contains_hue, (colour.saturation_min, 1.0),
                            params.marker_value_min)
        binary = cv2.bitwise_and(binary, region)
        # cv2's stubs lack subtract's (array, scalar) form
        weight = cv2.subtract(sat, int(round(255 * colour.saturation_min)))  # type: ignore[call-overload]
        xy, area, circ = _components(binary, weight, params)
        xy = xy + [x0, y0]
        order = np.argsort(xy[:, 1], kind="stable")
        parts.append((xy[order], np.full(len(order), colour.name), area[order], circ[order]))
    if not parts:
        return Candidates.empty()
    return Candidates(xy_px=np.concatenate([p[0] for p in parts]).reshape(-1, 2),
                      color=np.concatenate([p[1] for p in parts]).astype(str),
                      area_px=np.concatenate([p[2] for p in parts]),
                      circularity=np.concatenate([p[3] for p in parts]))
