"""NCC marker tracking in the two videos of a stereo take (paper, section 2, tracking).

Consumes the left and right videos of a recording (FORMATS.md §3), the initial image position of
every marker in each camera (from detection and labeling) and the marker layout (its colour
classes); produces :class:`TrackResult`: per frame, camera and marker the sub-pixel position
(distorted pixel coordinates, NaN where missing), the NCC score and a lost flag.

Per marker and camera, as in the paper: the new position is searched in a square window centred
on a constant-velocity prediction of the previous one, by template matching with normalised
cross-correlation (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``). Template and search images are
made from the marker's colour: a colour-membership image of its class (hue closeness ×
saturation ramp × brightness ramp, computed only inside the region around the markers), with
edge enhancement (unsharp masking) to emphasise the sticker's shape. The final position is the
membership-weighted centroid of the pixels above a membership threshold at the match.

A sample is rejected — reported missing (NaN, ``lost``) — when the score is below
``min_score``, the blob's area is off from the marker's recent area, or its motion disagrees with
its neighbours'. While lost, a marker is searched for every frame around its last position moved
with its neighbours, and reacquired when a blob of its colour and size is there with a good
score that no other marker already claims. Frames are decoded in one thread per camera (OpenCV
releases the GIL) through small bounded queues, so a take is never held in memory.
"""
from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import CancelledError, FacelabError, check_cancel
from pipeline.formats.markers import ColorClass, MarkerLayout

_END = object()


@dataclass(frozen=True)
class TrackingParams:
    """Parameters of :func:`track_recording` (pixels unless named otherwise).

    Attributes
    ----------
    search_radius_px : the match is searched within ± this of the prediction.
    lost_search_radius_px : likewise, for a lost marker being looked for.
    template_radius_px : templates are ``2 r + 1`` pixels square.
    centroid_radius_px : the centroid is taken within ± this of the match.
    membership_threshold : membership (0–1) below which a pixel does not count ("reliable pixels").
    hue_margin_deg : membership falls from 1 to 0 over this many degrees outside a class's hue range.
    saturation_ramp : membership rises from 0 to 1 between ``saturation_min`` and this above it.
    value_range : brightness (0–255) over which membership rises from 0 to 1 (dark hue is noise).
    edge_gain : unsharp-mask gain of the search images (0: plain membership).
    min_score : NCC below which a tracked sample is rejected.
    reacquire_score : NCC a lost marker needs to be found again.
    area_tolerance, area_slack_px : a blob's area (pixels above the threshold) may differ from
        the median of the marker's recent areas (sums of membership) by ``max(area_tolerance × median, area_slack_px)``.
    template_score : the template is renewed from a sample only when its score reaches this and
        its area is within half the area tolerance (a partly hidden sticker makes a bad template).
    max_jump_px : largest difference between a marker's motion and its neighbours' median motion.
    min_separation_px : a (re)found marker closer than this to another of its colour is rejected.
    neighbours : number of nearest markers whose motion guides a marker.
    area_memory : number of recent good frames whose median area is the reference.
    queue_size : decoded frames buffered per camera.
    coverage_centroid : the final position is the centroid of the sticker's coverage of each
        pixel (:func:`_coverage_centroid`, linear in sub-pixel position) rather than the
        membership-weighted centroid of the thresholded blob, whose membership is not linear in
        coverage and so is biased by up to ~0.1 px depending on the sticker's sub-pixel phase.
    coverage_rigid_only : use the coverage centroid for the layout's rigid markers only (they
        fix the head pose, where the bias matters most); it costs about 0.8 ms per marker and
        frame, so applying it to every marker makes tracking about 3 times slower.
    """
    search_radius_px: int = 8
    lost_search_radius_px: int = 10
    template_radius_px: int = 6
    centroid_radius_px: int = 6
    membership_threshold: float = 0.3
    hue_margin_deg: float = 12.0
    saturation_ramp: float = 0.2
    value_range: tuple[float, float] = (30.0, 70.0)
    edge_gain: float = 1.0
    min_score: float = 0.6
    reacquire_score: float = 0.75
    area_tolerance: float = 0.35
    area_slack_px: float = 3.0
    template_score: float = 0.8
    max_jump_px: float = 6.0
    min_separation_px: float = 8.0
    neighbours: int = 4
    area_memory: int = 9
    queue_size: int = 4
    coverage_centroid: bool = True
    coverage_rigid_only: bool = True

    def check(self) -> None:
        """Raise :class:`FacelabError` naming the first parameter that is out of range."""
        ints = {"search_radius_px": 1, "lost_search_radius_px": 1, "template_radius_px": 2,
                "centroid_radius_px": 1, "neighbours": 1, "area_memory": 1, "queue_size": 1}
        for name, low in ints.items():
            value = getattr(self, name)
            if not isinstance(value, int) or value < low:
                raise FacelabError(f"is {value!r}; expected an integer ≥ {low}",
                                   field=f"tracking.{name}")
        for name in ("membership_threshold", "min_score", "reacquire_score"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise FacelabError(f"is {value!r}; expected 0 < value < 1", field=f"tracking.{name}")
        if not 0.0 < self.area_tolerance < 1.0 or self.area_slack_px < 0:
            raise FacelabError(f"area_tolerance {self.area_tolerance!r} must be in (0, 1) and "
                               f"area_slack_px {self.area_slack_px!r} ≥ 0",
                               field="tracking.area_tolerance")
        v0, v1 = self.value_range
        if not 0.0 <= v0 < v1 <= 255.0:
            raise FacelabError(f"is {self.value_range!r}; expected 0 ≤ low < high ≤ 255",
                               field="tracking.value_range")


@dataclass(frozen=True)
class TrackResult:
    """Tracked marker positions of a stereo take.

    Attributes
    ----------
    names : (M,) marker names, in layout order.
    left_px, right_px : (N, M, 2) positions, distorted pixel coordinates (x right, y down;
        pixel centres at integers); NaN where the marker is missing.
    score_left, score_right : (N, M) NCC score 0–1 of the best match in the search window
        (also where the sample was rejected); NaN where no search was possible.
    lost_left, lost_right : (N, M) True where the sample is missing.
    """
    names: tuple[str, ...]
    left_px: np.ndarray
    right_px: np.ndarray
    score_left: np.ndarray
    score_right: np.ndarray
    lost_left: np.ndarray
    lost_right: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.left_px.shape[0])


# ------------------------------------------------------------------------------ colour

def _membership_luts(color: ColorClass, params: TrackingParams) -> tuple[np.ndarray, ...]:
    """Lookup tables (256,) float32 for full-range OpenCV HSV (H 0–255 for 0–360°, S, V)."""
    hue = np.arange(256) * (360.0 / 256.0)
    lo, hi = color.hue_deg
    centre = (lo + ((hi - lo) % 360.0) / 2.0) % 360.0
    half = ((hi - lo) % 360.0) / 2.0
    off = np.abs((hue - centre + 180.0) % 360.0 - 180.0) - half
    lut_h = np.clip(1.0 - off / params.hue_margin_deg, 0.0, 1.0)
    sat = np.arange(256) / 255.0
    lut_s = np.clip((sat - color.saturation_min) / params.saturation_ramp, 0.0, 1.0)
    v0, v1 = params.value_range
    lut_v = np.clip((np.arange(256) - v0) / (v1 - v0), 0.0, 1.0)
    return tuple(np.ascontiguousarray(t, dtype=np.float32) for t in (lut_h, lut_s, lut_v))


def _class_images_all(bgr_roi: np.ndarray, lut_list, edge_gain: float) -> list:
    """Per colour class: membership (h, w) float32 0–1 and its edge-enhanced search image.

    Membership = hue closeness × saturation ramp × brightness ramp (full-range HSV of the
    region ``bgr_roi`` only); the search image adds ``edge_gain`` × (membership − its Gaussian
    blur, σ 1.5 px), which sharpens the sticker's outline.
    """
    hsv = cv2.cvtColor(bgr_roi, cv2.COLOR_BGR2HSV_FULL)
    h, s, v = cv2.split(hsv)
    out = []
    for luts in lut_list:
        member = cv2.multiply(cv2.multiply(cv2.LUT(h, luts[0]), cv2.LUT(s, luts[1])),
                              cv2.LUT(v, luts[2]))
        if edge_gain > 0:
            blur = cv2.GaussianBlur(member, (0, 0), 1.5)
            enhanced = cv2.addWeighted(member, 1.0 + edge_gain, blur, -edge_gain, 0.0)
        else:
            enhanced = member
        out.append((member, enhanced))
    return out


def _blob(member: np.ndarray, cx: int, cy: int, radius: int, threshold: float):
    """Membership-weighted centroid (x, y) and area of the thresholded blob at (cx, cy).

    The centroid is taken twice, the second time in a window re-centred on the first, so a
    match one pixel off does not clip the blob. The area is the sum of the memberships above
    the threshold (pixels, continuous). Coordinates are those of ``member``; returns
    (nan, nan, 0) when nothing passes.
    """
    h, w = member.shape
    x = y = np.nan
    area = 0.0
    for _ in range(2):
        x0, y0 = max(cx - radius, 0), max(cy - radius, 0)
        x1, y1 = min(cx + radius + 1, w), min(cy + radius + 1, h)
        if x1 <= x0 or y1 <= y0:
            return np.nan, np.nan, 0.0
        _, weights = cv2.threshold(member[y0:y1, x0:x1], threshold, 0.0, cv2.THRESH_TOZERO)
        moments = cv2.moments(weights)
        area = moments["m00"]
        if area <= 1e-6:
            return np.nan, np.nan, 0.0
        x, y = x0 + moments["m10"] / area, y0 + moments["m01"] / area
        if int(round(x)) == cx and int(round(y)) == cy:
            break
        cx, cy = int(round(x)), int(round(y))
    return x, y, area


def _coverage_centroid(bgr: np.ndarray, x: float, y: float, area: float, *,
                       iterations: int = 2) -> tuple[float, float]:
    """Sub-pixel centre of the sticker near (x, y), linear in how much of each pixel it covers.

    A pixel's colour is a mix of sticker and skin in proportion to the sticker's coverage, so
    its projection onto the sticker-minus-skin colour direction, clipped to [0, 1], is that
    coverage. The skin colour under the sticker is a plane (per channel, least squares) fitted
    to a ring around the blob, which also takes out a shading gradient; the sticker colour is
    the mean of the pixels farthest from the skin in colour. The centroid of the coverage is
    taken over a disc of radius ``r + 1`` px (``r = √(area / π)``), with a soft edge falling to
    zero at ``r + 2`` px, twice, re-centred. ``bgr`` (h, w, 3) uint8, (x, y) and the result in
    its pixel coordinates; returns (nan, nan) where the window leaves the image, a fifth of the
    ring is not skin (the silhouette, the lips, a neighbour) or the sticker cannot be told from
    the skin.
    """
    h, w = bgr.shape[:2]
    r_blob = float(np.sqrt(max(area, 1.0) / np.pi))
    r_in, r_edge = r_blob + 1.0, r_blob + 2.0
    r_ring0, r_ring1 = r_blob + 2.5, r_blob + 4.5
    half = int(np.ceil(r_ring1)) + 1
    for _ in range(iterations):
        cx, cy = int(round(x)), int(round(y))
        if cx - half < 0 or cy - half < 0 or cx + half >= w or cy + half >= h:
            return np.nan, np.nan
        patch = bgr[cy - half:cy + half + 1, cx - half:cx + half + 1].reshape(-1, 3).astype(float)
        offs = np.arange(-half, half + 1, dtype=float)
        gx = np.tile(offs, 2 * half + 1) + cx
        gy = np.repeat(offs, 2 * half + 1) + cy
        r = np.hypot(gx - x, gy - y)
        ring = (r >= r_ring0) & (r <= r_ring1)
        inner = r < r_edge
        if ring.sum() < 8 or inner.sum() < 3:
            return np.nan, np.nan
        design = np.stack([np.ones_like(gx), gx - x, gy - y], axis=1)
        plane, *_ = np.linalg.lstsq(design[ring], patch[ring], rcond=None)     # (3, 3)
        # Refit without ring pixels that are not skin (a neighbouring sticker, the lips, the
        # background beyond the silhouette).
        off = np.linalg.norm(patch[ring] - design[ring] @ plane, axis=1)
        keep = off <= max(2.5 * float(np.median(off)), 6.0)
        if keep.mean() < 0.8:          # not on plain skin (the silhouette, the lips): no refinement
            return np.nan, np.nan
        plane, *_ = np.linalg.lstsq(design[ring][keep], patch[ring][keep], rcond=None)
        skin = design @ plane
        diff = patch - skin                                                    # colour − skin
        # Shading: the sticker is lit like the skin around it, so its contrast scales with the
        # skin's brightness across the window.
        shade = np.clip(skin.sum(axis=1) / max(float(plane[0].sum()), 1.0), 0.5, 2.0)
        dist = np.einsum("ij,ij->i", diff, diff) / shade ** 2
        core = np.flatnonzero(inner)
        core = core[np.argsort(dist[core])[-max(3, int(0.25 * core.size)):]]
        direction = (diff[core] / shade[core, None]).mean(axis=0)
        norm2 = float(direction @ direction)
        if norm2 < 400.0:                                      # < 20 grey levels of contrast
            return np.nan, np.nan
        cover = np.clip(diff @ direction / (norm2 * shade), 0.0, 1.0)
        weight = cover * np.clip((r_edge - r) / (r_edge - r_in), 0.0, 1.0)
        total = weight.sum()
        if total <= 1e-6:
            return np.nan, np.nan
        x, y = float(weight @ gx / total), float(weight @ gy / total)
    return x, y


def _nan_median_rows(values: np.ndarray) -> np.ndarray:
    """Median over axis 1 of (M, K, 2) ignoring NaN; NaN where a row has none (vectorised)."""
    ordered = np.sort(values, axis=1)                       # NaN sort last
    n = np.isfinite(ordered).sum(axis=1)                    # (M, 2)
    lo = np.clip((n - 1) // 2, 0, None)[:, None, :]
    hi = np.clip(n // 2, 0, values.shape[1] - 1)[:, None, :]
    median = 0.5 * (np.take_along_axis(ordered, lo, 1) + np.take_along_axis(ordered, hi, 1))[:, 0]
    return np.where(n > 0, median, np.nan)


# ------------------------------------------------------------------------------ one camera

class _CameraTracker:
    """Tracking state of all markers in one camera (positions relative to the full image)."""

    def __init__(self, initial_px: np.ndarray, class_index: np.ndarray, lut_list,
                 params: TrackingParams) -> None:
        self.p = params
        self.cls = class_index
        self.luts = lut_list
        m = len(initial_px)
        self.pos = np.asarray(initial_px, float).copy()          # last accepted position
        self.vel = np.zeros((m, 2))
        self.lost = ~np.isfinite(self.pos).all(axis=1)
        self.templates: list[np.ndarray | None] = [None] * m
        self.areas: list[list[float]] = [[] for _ in range(m)]   # recent good areas
        self.nbrs = self._neighbours(self.pos, params.neighbours)
        self.anchor = np.full((m, self.nbrs.shape[1], 2), np.nan)  # neighbours when m was lost
        self.started = False
        self.bgr = np.zeros((0, 0, 3), np.uint8)                  # this frame's ROI
        self.refine = np.ones(m, dtype=bool)     # markers that get the coverage centroid

    @staticmethod
    def _neighbours(pos: np.ndarray, k: int) -> np.ndarray:
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        d = np.where(np.isfinite(d), d, np.inf)
        np.fill_diagonal(d, np.inf)
        return np.argsort(d, axis=1)[:, :min(k, max(len(pos) - 1, 1))]

    # -- per frame
    def _roi(self, frame: np.ndarray, centres: np.ndarray) -> tuple[int, int, np.ndarray]:
        h, w = frame.shape[:2]
        ok = np.isfinite(centres).all(axis=1)
        if not ok.any():
            return 0, 0, frame[:0, :0]
        pad = max(self.p.search_radius_px, self.p.lost_search_radius_px) \
            + self.p.template_radius_px + 2
        lo = np.floor(centres[ok].min(axis=0)).astype(int) - pad
        hi = np.ceil(centres[ok].max(axis=0)).astype(int) + pad + 1
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w), min(hi[1], h)
        return x0, y0, frame[y0:max(y1, y0), x0:max(x1, x0)]

    def _match(self, images, m: int, centre: np.ndarray, radius: int):
        """Best match of marker m's template within ± radius of centre (ROI coordinates).

        Returns (x, y, area, score); x = nan when no search was possible or no blob is there.
        """
        member, enhanced = images[self.cls[m]]
        t = self.p.template_radius_px
        template = self.templates[m]
        cx, cy = int(round(centre[0])), int(round(centre[1]))
        h, w = member.shape
        x0, y0 = cx - radius - t, cy - radius - t
        x1, y1 = cx + radius + t + 1, cy + radius + t + 1
        x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1c - x0c < 2 * t + 1 or y1c - y0c < 2 * t + 1 or template is None:
            return np.nan, np.nan, 0, np.nan
        result = cv2.matchTemplate(enhanced[y0c:y1c, x0c:x1c], template, cv2.TM_CCOEFF_NORMED)
        _, score, _, loc = cv2.minMaxLoc(result)
        mx, my = x0c + loc[0] + t, y0c + loc[1] + t
        x, y, area = _blob(member, mx, my, self.p.centroid_radius_px, self.p.membership_threshold)
        x, y = self._refine(x, y, area, m)
        return x, y, area, min(max(float(score), 0.0), 1.0)

    def _refine(self, x: float, y: float, area: float, m: int) -> tuple[float, float]:
        """The coverage centroid near the blob's (x, y) (ROI coordinates), if it can be had."""
        if not (self.p.coverage_centroid and self.refine[m] and np.isfinite(x)):
            return x, y
        xc, yc = _coverage_centroid(self.bgr, x, y, area)
        if np.isfinite(xc) and np.hypot(xc - x, yc - y) <= 0.5:   # else not a plain sticker
            return xc, yc
        return x, y

    def _accept(self, images, m: int, x: float, y: float, area: float, score: float) -> None:
        _, enhanced = images[self.cls[m]]
        t = self.p.template_radius_px
        cx, cy = int(round(x)), int(round(y))
        renew = self.templates[m] is None or (score >= self.p.template_score
                                              and self._area_off(m, area) <= 0.5)
        if renew and t <= cx < enhanced.shape[1] - t and t <= cy < enhanced.shape[0] - t:
            self.templates[m] = enhanced[cy - t:cy + t + 1, cx - t:cx + t + 1].copy()
        recent = self.areas[m]
        recent.append(float(area))
        if len(recent) > self.p.area_memory:
            del recent[0]

    def _area_off(self, m: int, area: float) -> float:
        """|area − reference| in units of the allowed deviation (> 1: reject)."""
        past = sorted(self.areas[m])
        if not past:
            return 0.0 if area >= 3 else np.inf
        n = len(past)
        ref = 0.5 * (past[(n - 1) // 2] + past[n // 2])
        return abs(area - ref) / max(self.p.area_tolerance * ref, self.p.area_slack_px)

    def _start(self, frame: np.ndarray):
        """Frame 0: centroid and template of every marker at its initial position."""
        x0, y0, roi = self._roi(frame, self.pos)
        self.bgr = roi
        images = _class_images_all(roi, self.luts, self.p.edge_gain)
        m_count = len(self.pos)
        out = np.full((m_count, 2), np.nan)
        scores = np.full(m_count, np.nan)
        for m in np.flatnonzero(~self.lost):
            member = images[self.cls[m]][0]
            cx, cy = int(round(self.pos[m, 0] - x0)), int(round(self.pos[m, 1] - y0))
            x, y, area = _blob(member, cx, cy, self.p.centroid_radius_px,
                               self.p.membership_threshold)
            x, y = self._refine(x, y, area, m)
            if area >= 3:
                self._accept(images, m, x, y, area, 1.0)
            if area < 3 or self.templates[m] is None:
                self.lost[m] = True
                continue
            out[m] = (x + x0, y + y0)
            scores[m] = 1.0
        self.pos = np.where(np.isfinite(out), out, self.pos)
        for m in np.flatnonzero(self.lost):
            self._mark_lost(m)
        self.started = True
        return out, scores, self.lost.copy()

    def _mark_lost(self, m: int) -> None:
        self.lost[m] = True
        self.vel[m] = 0.0
        nb = self.nbrs[m]
        self.anchor[m] = np.where(self.lost[nb, None], np.nan, self.pos[nb])

    def step(self, frame: np.ndarray):
        """Track one frame; return (positions (M, 2) with NaN, scores (M,), lost (M,))."""
        if not self.started:
            return self._start(frame)
        p = self.p
        prev = self.pos.copy()
        prev_lost = self.lost.copy()
        predicted = prev + self.vel
        x0, y0, roi = self._roi(frame, prev)
        self.bgr = roi
        images = _class_images_all(roi, self.luts, p.edge_gain)
        m_count = len(prev)
        new = np.full((m_count, 2), np.nan)
        areas = np.zeros(m_count)
        scores = np.full(m_count, np.nan)
        for m in np.flatnonzero(~prev_lost):
            x, y, area, score = self._match(images, m, predicted[m] - (x0, y0), p.search_radius_px)
            scores[m] = score
            if np.isfinite(x) and score >= p.min_score and self._area_off(m, area) <= 1.0:
                new[m] = (x + x0, y + y0)
                areas[m] = area
        # Motion consistent with the neighbours' (catches jumps onto another blob).
        motion = new - prev
        neighbour_motion = _nan_median_rows(motion[self.nbrs])
        jump = np.linalg.norm(motion - np.where(np.isfinite(neighbour_motion),
                                                neighbour_motion, 0.0), axis=1)
        new[np.isfinite(jump) & (jump > p.max_jump_px)] = np.nan
        for m in np.flatnonzero(~prev_lost):
            if np.isfinite(new[m, 0]):
                self._accept(images, m, new[m, 0] - x0, new[m, 1] - y0, areas[m], scores[m])
                self.vel[m] = new[m] - prev[m]
                self.pos[m] = new[m]
            else:
                self._mark_lost(m)
        self._reacquire(images, prev_lost, new, scores, (x0, y0))
        return new, scores, ~np.isfinite(new[:, 0])

    def _reacquire(self, images, candidates: np.ndarray, new, scores, origin) -> None:
        """Look for markers lost before this frame around their neighbour-moved last position."""
        p = self.p
        x0, y0 = origin
        for m in np.flatnonzero(candidates):
            if self.templates[m] is None:
                continue
            nb = self.nbrs[m]
            shift = _nan_median_rows((new[nb] - self.anchor[m])[None])[0]
            shift = np.where(np.isfinite(shift), shift, 0.0)
            centre = self.pos[m] + shift
            x, y, area, score = self._match(images, m, centre - (x0, y0), p.lost_search_radius_px)
            scores[m] = score
            if not (np.isfinite(x) and score >= p.reacquire_score and self._area_off(m, area) <= 1.0):
                continue
            found = np.array([x + x0, y + y0])
            same = (self.cls == self.cls[m]) & np.isfinite(new[:, 0])
            same[m] = False
            if same.any() and np.linalg.norm(new[same] - found, axis=1).min() < p.min_separation_px:
                continue
            new[m] = found
            self._accept(images, m, x, y, area, score)
            self.pos[m] = found
            self.vel[m] = 0.0
            self.lost[m] = False


# ------------------------------------------------------------------------------ decoding

class _FrameReader(threading.Thread):
    """Decodes one video into a bounded queue (frames, then ``_END`` or the exception)."""

    def __init__(self, path: Path, size: int) -> None:
        super().__init__(daemon=True, name=f"decode {path.name}")
        self.path = path
        self.frames: queue.Queue = queue.Queue(maxsize=size)
        self.stop = threading.Event()
        self.capture = cv2.VideoCapture(str(path))
        if not self.capture.isOpened():
            self.capture.release()
            raise FacelabError("cannot be opened by OpenCV as a video", path=path)
        count = self.capture.get(cv2.CAP_PROP_FRAME_COUNT)
        self.expected = int(count) if count and count > 0 else 0

    def _put(self, item) -> bool:
        while not self.stop.is_set():
            try:
                self.frames.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                ok, frame = self.capture.read()
                if not ok:
                    break
                if not self._put(frame):
                    return
            self._put(_END)
        except Exception as error:  # handed to the consumer, which raises it
            self._put(error)
        finally:
            self.capture.release()

    def get(self):
        item = self.frames.get()
        if isinstance(item, Exception):
            raise item
        return item

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=5.0)


def _check_inputs(initial_left_px, initial_right_px, layout: MarkerLayout):
    m = len(layout.markers)
    arrays = []
    for name, value in (("initial_left_px", initial_left_px), ("initial_right_px", initial_right_px)):
        a = np.asarray(value, dtype=float)
        if a.shape != (m, 2):
            raise FacelabError(f"has shape {a.shape}; expected ({m}, 2), one row per marker of the "
                               f"layout", field=name)
        if not np.isfinite(a).any():
            raise FacelabError("has no marker position at all (all NaN)", field=name)
        arrays.append(a)
    return arrays


def track_recording(left_video: str | PathLike, right_video: str | PathLike,
                    initial_left_px: np.ndarray, initial_right_px: np.ndarray,
                    layout: MarkerLayout, *, params: TrackingParams = TrackingParams(),
                    progress=None, cancel=None) -> TrackResult:
    """Track every marker through both videos of a stereo take by NCC template matching.

    Parameters
    ----------
    left_video, right_video
        Video files of the left and right camera (same number of frames).
    initial_left_px, initial_right_px : (M, 2)
        Marker positions in frame 0, distorted pixel coordinates, in layout order; NaN for a
        marker not seen (it stays missing: there is nothing to search around).
    layout
        The marker layout; each marker's colour class makes its membership image.
    params
        :class:`TrackingParams`.
    progress, cancel
        ``progress(fraction, message)`` and ``cancel() -> bool`` callbacks.

    Returns
    -------
    TrackResult
        (N, M, 2) positions, (N, M) scores and lost flags per camera.

    Raises
    ------
    FacelabError
        A video that cannot be opened or yields no frame, videos of different lengths, or
        initial positions of the wrong shape.
    CancelledError
        When ``cancel()`` returns True.
    """
    params.check()
    left0, right0 = _check_inputs(initial_left_px, initial_right_px, layout)
    paths = [Path(left_video), Path(right_video)]
    for path in paths:
        if not path.is_file():
            raise FacelabError("does not exist or is not a file", path=path)
    names = list(layout.colors)
    lut_list = [_membership_luts(layout.colors[n], params) for n in names]
    class_index = np.array([names.index(m.color) for m in layout.markers], dtype=int)
    trackers = [_CameraTracker(init, class_index, lut_list, params) for init in (left0, right0)]
    if params.coverage_rigid_only:
        for tracker in trackers:
            tracker.refine = np.array([marker.rigid for marker in layout.markers], dtype=bool)
    readers = []
    try:
        for path in paths:
            readers.append(_FrameReader(path, params.queue_size))
        for reader in readers:
            reader.start()
        samples = _track_frames(readers, trackers, progress, cancel)
    finally:
        for reader in readers:
            reader.close()
    if not samples[0]:
        raise FacelabError("has no frames that OpenCV can decode", path=paths[0])
    (lp, ls, ll), (rp, rs, rl) = (tuple(np.array(column) for column in zip(*cam))
                                  for cam in samples)
    return TrackResult(names=layout.names, left_px=lp, right_px=rp, score_left=ls,
                       score_right=rs, lost_left=ll, lost_right=rl)


def _track_frames(readers, trackers, progress, cancel):
    samples: tuple[list, list] = ([], [])
    expected = max(readers[0].expected, 1)
    k = 0
    while True:
        check_cancel(cancel)
        frames = [reader.get() for reader in readers]
        ended = [f is _END for f in frames]
        if all(ended):
            return samples
        if any(ended):
            short = readers[ended.index(True)]
            other = readers[ended.index(False)]
            raise FacelabError(f"ends after {k} frames, but {other.path.name} has more "
                               f"(left and right must have the same number of frames)",
                               path=short.path)
        for c in range(2):
            samples[c].append(trackers[c].step(frames[c]))
        k += 1
        if progress is not None and k % 15 == 0:
            progress(min(k / expected, 0.99), f"frame {k}")


__all__ = ["TrackingParams", "TrackResult", "track_recording", "CancelledError"]
