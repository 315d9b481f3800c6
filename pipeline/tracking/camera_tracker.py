"""One camera's marker tracker: the per-frame NCC tracking state of :mod:`pipeline.tracking.stereo_tracker`.

Consumes the frames of one camera's video, one at a time (BGR uint8 (H, W, 3)), the markers'
initial positions in the first of them (distorted pixels, NaN: not seen), each marker's colour
class with its membership lookup tables (:func:`membership_luts`) and the
:class:`pipeline.tracking.params.TrackingParams`; produces, per frame, every marker's sub-pixel
position (NaN where rejected or lost), its NCC score and a lost flag
(:meth:`CameraTracker.step`).

The building blocks, each vectorised across markers: colour-membership and edge-enhanced
search images of the region around the markers (:func:`class_images`), membership-weighted
blob centroids (:func:`blob_centroids`), coverage centroids linear in a sticker's sub-pixel position
(:func:`coverage_centroids`) and NaN-aware medians. Only ``cv2.matchTemplate`` runs once per
marker. Reading the videos, the two cameras' processes and the whole-take passes (forward and
backward from a labelled frame) are in :mod:`pipeline.tracking.stereo_tracker` and
:mod:`pipeline.tracking.streams`.
"""
from __future__ import annotations

import cv2
import numpy as np

from pipeline.formats.markers import ColorClass
from pipeline.tracking.params import TrackingParams

# ------------------------------------------------------------------------------ colour

def membership_luts(color: ColorClass, params: TrackingParams) -> tuple[np.ndarray, ...]:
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


def class_images(bgr_roi: np.ndarray, lut_list, edge_gain: float) -> list:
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


def _masked_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of each row of (K, P) ``values`` over its ``mask`` entries; NaN where none."""
    k, p = values.shape
    if p == 0:
        return np.full(k, np.nan)
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    n = mask.sum(axis=1)
    rows = np.arange(k)
    median = 0.5 * (ordered[rows, np.clip((n - 1) // 2, 0, None)]
                    + ordered[rows, np.clip(n // 2, 0, p - 1)])
    return np.where(n > 0, median, np.nan)


def blob_centroids(stack: np.ndarray, pad: int, cls: np.ndarray, cx: np.ndarray, cy: np.ndarray,
           radius: int, threshold: float):
    """Membership-weighted centroids (x, y) and areas of the thresholded blobs at (cx, cy).

    ``stack`` (C, h + 2 pad, w + 2 pad) holds the membership images of the C colour classes,
    zero-padded by ``pad`` ≥ 1 pixels; ``cls``, ``cx``, ``cy`` (K,) ints give each blob's class
    and integer start (unpadded coordinates). The centroid of the pixels above ``threshold``
    within ± ``radius`` is taken twice, the second time in a window re-centred on the first
    where it moved, so a match one pixel off does not clip the blob. Areas are the sums of the
    memberships above the threshold (pixels, continuous). Returns three (K,) arrays, in
    unpadded coordinates; (nan, nan, 0) where nothing passes.
    """
    k = len(cx)
    x, y, area = np.full(k, np.nan), np.full(k, np.nan), np.zeros(k)
    cx, cy = np.array(cx, dtype=np.intp), np.array(cy, dtype=np.intp)
    offs = np.arange(-radius, radius + 1)
    todo = np.arange(k)
    for _ in range(2):
        if todo.size == 0:
            break
        rows = np.clip(cy[todo, None] + offs + pad, 0, stack.shape[1] - 1)
        cols = np.clip(cx[todo, None] + offs + pad, 0, stack.shape[2] - 1)
        patch = stack[cls[todo, None, None], rows[:, :, None], cols[:, None, :]]
        weights = np.where(patch > threshold, patch, 0.0).astype(np.float64)
        m00 = weights.sum(axis=(1, 2))
        found = m00 > 1e-6
        safe = np.where(found, m00, 1.0)
        mx = cx[todo] + weights.sum(axis=1) @ offs / safe
        my = cy[todo] + weights.sum(axis=2) @ offs / safe
        x[todo], y[todo] = np.where(found, mx, np.nan), np.where(found, my, np.nan)
        area[todo] = np.where(found, m00, 0.0)
        nx = np.rint(np.where(found, mx, 0.0)).astype(np.intp)
        ny = np.rint(np.where(found, my, 0.0)).astype(np.intp)
        moved = found & ((nx != cx[todo]) | (ny != cy[todo]))
        cx[todo[moved]], cy[todo[moved]] = nx[moved], ny[moved]
        todo = todo[moved]
    return x, y, area


def _plane_fit(design: np.ndarray, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Least-squares planes (K, 3, 3) of (K, P, 3) ``values`` on ``design`` over ``mask``."""
    weighted = (design * mask[..., None]).transpose(0, 2, 1)                 # (K, 3, P)
    # A tiny ridge keeps a degenerate fit (too few pixels: rejected anyway) solvable.
    return np.linalg.solve(weighted @ design + 1e-9 * np.eye(3), weighted @ values)


def coverage_centroids(bgr: np.ndarray, x: np.ndarray, y: np.ndarray, area: np.ndarray, *,
                        iterations: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel centres of K stickers near (x, y), linear in how much of each pixel they cover.

    A pixel's colour is a mix of sticker and skin in proportion to the sticker's coverage, so
    its projection onto the sticker-minus-skin colour direction, clipped to [0, 1], is that
    coverage. The skin colour under the sticker is a plane (per channel, least squares) fitted
    to a ring around the blob, which also takes out a shading gradient; the sticker colour is
    the mean of the pixels farthest from the skin in colour. The centroid of the coverage is
    taken over a disc of radius ``r + 1`` px (``r = √(area / π)``), with a soft edge falling to
    zero at ``r + 2`` px, twice, re-centred. All K stickers are handled at once.

    Parameters
    ----------
    bgr : (h, w, 3) uint8
        The image; (x, y) and the result are in its pixel coordinates.
    x, y, area : (K,)
        Blob centroids (px) and areas (px²).

    Returns
    -------
    x, y : (K,)
        NaN where the window leaves the image, a fifth of the ring is not skin (the
        silhouette, the lips, a neighbour) or the sticker cannot be told from the skin.
    """
    h, w = bgr.shape[:2]
    out_x, out_y = np.full(len(x), np.nan), np.full(len(x), np.nan)
    r_blob = np.sqrt(np.maximum(area, 1.0) / np.pi)
    half = (np.ceil(r_blob + 4.5) + 1).astype(np.intp)
    act = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    x, y = np.asarray(x, float)[act], np.asarray(y, float)[act]
    for _ in range(iterations):
        cx, cy = np.rint(x).astype(np.intp), np.rint(y).astype(np.intp)
        hw = half[act]
        inside = (cx - hw >= 0) & (cy - hw >= 0) & (cx + hw < w) & (cy + hw < h)
        act, x, y, cx, cy = act[inside], x[inside], y[inside], cx[inside], cy[inside]
        if act.size == 0:
            return out_x, out_y
        x, y, ok = _coverage_step(bgr, x, y, cx, cy, r_blob[act], int(half[act].max()))
        act, x, y = act[ok], x[ok], y[ok]
    out_x[act], out_y[act] = x, y
    return out_x, out_y


def _coverage_step(bgr, x, y, cx, cy, r_blob, big):
    """One re-centring of :func:`coverage_centroids`; returns new (x, y) and which succeeded."""
    offs = np.arange(-big, big + 1)
    k, s = len(x), len(offs)
    rows, cols = cy[:, None] + offs, cx[:, None] + offs                      # (K, S)
    # The window fits each sticker's own (smaller) one; what it reads beyond lies outside the
    # sticker's ring and disc and carries no weight, so clipping at the border changes nothing.
    patch = bgr[np.clip(rows, 0, bgr.shape[0] - 1)[:, :, None],
                np.clip(cols, 0, bgr.shape[1] - 1)[:, None, :]].reshape(k, s * s, 3).astype(float)
    gx = np.broadcast_to(cols[:, None, :], (k, s, s)).reshape(k, -1).astype(float)
    gy = np.broadcast_to(rows[:, :, None], (k, s, s)).reshape(k, -1).astype(float)
    dx, dy = gx - x[:, None], gy - y[:, None]
    r = np.hypot(dx, dy)
    r_in, r_edge = (r_blob + 1.0)[:, None], (r_blob + 2.0)[:, None]
    ring = (r >= (r_blob + 2.5)[:, None]) & (r <= (r_blob + 4.5)[:, None])
    inner = r < r_edge
    n_ring, n_inner = ring.sum(axis=1), inner.sum(axis=1)
    ok = (n_ring >= 8) & (n_inner >= 3)
    design = np.stack([np.ones_like(dx), dx, dy], axis=2)                   # (K, P, 3)
    plane = _plane_fit(design, patch, ring)
    # Refit without ring pixels that are not skin (a neighbouring sticker, the lips, the
    # background beyond the silhouette); not on plain skin when a fifth of the ring is off.
    off = np.linalg.norm(patch - design @ plane, axis=2)
    keep = ring & (off <= np.maximum(2.5 * _masked_median(off, ring), 6.0)[:, None])
    ok &= keep.sum(axis=1) / np.maximum(n_ring, 1) >= 0.8
    plane = _plane_fit(design, patch, keep)
    skin = design @ plane
    diff = patch - skin                                                      # colour − skin
    # Shading: the sticker is lit like the skin around it, so its contrast scales with the
    # skin's brightness across the window.
    shade = np.clip(skin.sum(axis=2) / np.maximum(plane[:, 0].sum(axis=1), 1.0)[:, None],
                    0.5, 2.0)
    scaled = diff / shade[..., None]
    dist = np.where(inner, (scaled ** 2).sum(axis=2), -np.inf)
    n_core = np.maximum(3, (0.25 * n_inner).astype(np.intp))
    top = np.argsort(dist, axis=1)[:, ::-1][:, :int(n_core.max())]
    chosen = np.arange(top.shape[1])[None] < n_core[:, None]
    direction = (np.take_along_axis(scaled, top[..., None], axis=1)
                 * chosen[..., None]).sum(axis=1) / n_core[:, None]           # (K, 3)
    norm2 = (direction ** 2).sum(axis=1)
    ok &= norm2 >= 400.0                                    # ≥ 20 grey levels of contrast
    norm2 = np.where(ok, norm2, 1.0)
    cover = np.clip((diff @ direction[:, :, None])[..., 0] / (norm2[:, None] * shade),
                    0.0, 1.0)
    weight = cover * np.clip((r_edge - r) / (r_edge - r_in), 0.0, 1.0)
    total = weight.sum(axis=1)
    ok &= total > 1e-6
    total = np.where(ok, total, 1.0)
    return (weight * gx).sum(axis=1) / total, (weight * gy).sum(axis=1) / total, ok


def _nan_median_rows(values: np.ndarray) -> np.ndarray:
    """Median over axis 1 of (M, K, 2) ignoring NaN; NaN where a row has none (vectorised)."""
    ordered = np.sort(values, axis=1)                       # NaN sort last
    n = np.isfinite(ordered).sum(axis=1)                    # (M, 2)
    lo = np.clip((n - 1) // 2, 0, None)[:, None, :]
    hi = np.clip(n // 2, 0, values.shape[1] - 1)[:, None, :]
    median = 0.5 * (np.take_along_axis(ordered, lo, 1) + np.take_along_axis(ordered, hi, 1))[:, 0]
    return np.where(n > 0, median, np.nan)


# ------------------------------------------------------------------------------ one camera

class CameraTracker:
    """Tracking state of all markers in one camera (positions relative to the full image).

    Per-marker work is vectorised across markers; only the template match itself
    (``cv2.matchTemplate``, C) runs once per marker.
    """

    def __init__(self, initial_px: np.ndarray, class_index: np.ndarray, lut_list,
                 params: TrackingParams, refine: np.ndarray | None = None) -> None:
        self.p = params
        self.cls = np.asarray(class_index, dtype=np.intp)
        self.luts = lut_list
        m = len(initial_px)
        t = 2 * params.template_radius_px + 1
        self.pos = np.asarray(initial_px, float).copy()          # last accepted position
        self.vel = np.zeros((m, 2))
        self.lost = ~np.isfinite(self.pos).all(axis=1)
        self.templates = np.zeros((m, t, t), np.float32)
        self.has_template = np.zeros(m, dtype=bool)
        self.areas = np.full((m, params.area_memory), np.nan)    # recent good areas (ring)
        self.area_next = np.zeros(m, dtype=np.intp)
        self.nbrs = self._neighbours(self.pos, params.neighbours)
        self.anchor = np.full((m, self.nbrs.shape[1], 2), np.nan)  # neighbours when m was lost
        self.started = False
        self.refine = np.ones(m, dtype=bool) if refine is None else np.asarray(refine, bool)
        self.pad = 2 * params.centroid_radius_px + 1
        self.bgr = np.zeros((0, 0, 3), np.uint8)                  # this frame's ROI
        self.members = np.zeros((0, 0, 0), np.float32)            # per class, padded membership
        self.enhanced: list[np.ndarray] = []                      # per class, the search image

    @staticmethod
    def _neighbours(pos: np.ndarray, k: int) -> np.ndarray:
        d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        d = np.where(np.isfinite(d), d, np.inf)
        np.fill_diagonal(d, np.inf)
        return np.argsort(d, axis=1)[:, :min(k, max(len(pos) - 1, 1))]

    # -- per frame
    def _prepare(self, frame: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """Crop the region around ``centres`` and make its class images; return its origin."""
        h, w = frame.shape[:2]
        ok = np.isfinite(centres).all(axis=1)
        pad = max(self.p.search_radius_px, self.p.lost_search_radius_px) \
            + self.p.template_radius_px + 2
        if ok.any():
            lo = np.floor(centres[ok].min(axis=0)).astype(int) - pad
            hi = np.ceil(centres[ok].max(axis=0)).astype(int) + pad + 1
            x0, y0, x1, y1 = max(lo[0], 0), max(lo[1], 0), min(hi[0], w), min(hi[1], h)
        else:
            x0 = y0 = x1 = y1 = 0
        self.bgr = roi = frame[y0:max(y1, y0), x0:max(x1, x0)]
        images = class_images(roi, self.luts, self.p.edge_gain) if roi.size else \
            [(np.zeros(roi.shape[:2], np.float32),) * 2 for _ in self.luts]
        q = self.pad
        self.members = np.zeros((len(images), roi.shape[0] + 2 * q, roi.shape[1] + 2 * q),
                                np.float32)
        for c, (member, _) in enumerate(images):
            self.members[c, q:q + roi.shape[0], q:q + roi.shape[1]] = member
        self.enhanced = [enhanced for _, enhanced in images]
        return np.array([x0, y0], float)

    def _centroids(self, ms: np.ndarray, cx: np.ndarray, cy: np.ndarray):
        """Blob centroids of markers ``ms`` at integer (cx, cy), coverage-refined where asked."""
        x, y, area = blob_centroids(self.members, self.pad, self.cls[ms], cx, cy,
                            self.p.centroid_radius_px, self.p.membership_threshold)
        if not self.p.coverage_centroid:
            return x, y, area
        sel = np.flatnonzero(self.refine[ms] & np.isfinite(x))
        if sel.size:
            xc, yc = coverage_centroids(self.bgr, x[sel], y[sel], area[sel])
            with np.errstate(invalid="ignore"):
                good = np.hypot(xc - x[sel], yc - y[sel]) <= 0.5   # else not a plain sticker
            x[sel[good]], y[sel[good]] = xc[good], yc[good]
        return x, y, area

    def _match(self, ms: np.ndarray, centres: np.ndarray, radius: int):
        """Best matches of markers ``ms``' templates within ± radius of (K, 2) ROI centres.

        Returns (x, y, area, score), each (K,); x = nan where no search was possible or no
        blob is there, score = nan where no search was possible.
        """
        k = len(ms)
        t = self.p.template_radius_px
        h, w = self.bgr.shape[:2]
        c = np.rint(centres).astype(np.intp)
        x0 = np.maximum(c[:, 0] - radius - t, 0)
        y0 = np.maximum(c[:, 1] - radius - t, 0)
        x1 = np.minimum(c[:, 0] + radius + t + 1, w)
        y1 = np.minimum(c[:, 1] + radius + t + 1, h)
        ok = (x1 - x0 >= 2 * t + 1) & (y1 - y0 >= 2 * t + 1) & self.has_template[ms]
        mx, my = np.zeros(k, np.intp), np.zeros(k, np.intp)
        score = np.full(k, np.nan)
        cls = self.cls
        for i in np.flatnonzero(ok).tolist():
            m, a, b = int(ms[i]), int(x0[i]), int(y0[i])
            result = cv2.matchTemplate(self.enhanced[cls[m]][b:int(y1[i]), a:int(x1[i])],
                                       self.templates[m], cv2.TM_CCOEFF_NORMED)
            _, best, _, loc = cv2.minMaxLoc(result)
            mx[i], my[i], score[i] = a + loc[0] + t, b + loc[1] + t, best
        x, y, area = np.full(k, np.nan), np.full(k, np.nan), np.zeros(k)
        found = np.flatnonzero(ok)
        if found.size:
            x[found], y[found], area[found] = self._centroids(ms[found], mx[found], my[found])
        return x, y, area, np.clip(score, 0.0, 1.0)

    def _area_off(self, ms: np.ndarray, area: np.ndarray) -> np.ndarray:
        """|area − reference| in units of the allowed deviation (> 1: reject), (K,)."""
        past = self.areas[ms]
        ref = _masked_median(past, np.isfinite(past))
        allowed = np.maximum(self.p.area_tolerance * np.nan_to_num(ref), self.p.area_slack_px)
        empty = np.where(area >= 3, 0.0, np.inf)
        return np.where(np.isfinite(ref), np.abs(area - np.nan_to_num(ref)) / allowed, empty)

    def _accept(self, ms: np.ndarray, x: np.ndarray, y: np.ndarray, area: np.ndarray,
                score: np.ndarray) -> None:
        """Remember accepted samples' areas; renew templates from the good ones (ROI coords)."""
        if ms.size == 0:
            return
        t = self.p.template_radius_px
        renew = ~self.has_template[ms] | ((score >= self.p.template_score)
                                          & (self._area_off(ms, area) <= 0.5))
        cx, cy = np.rint(x).astype(np.intp), np.rint(y).astype(np.intp)
        h, w = self.bgr.shape[:2]
        renew &= (t <= cx) & (cx < w - t) & (t <= cy) & (cy < h - t)
        offs = np.arange(-t, t + 1)
        for c, enhanced in enumerate(self.enhanced):
            sel = np.flatnonzero(renew & (self.cls[ms] == c))
            if sel.size:
                rows, cols = cy[sel, None] + offs, cx[sel, None] + offs
                self.templates[ms[sel]] = enhanced[rows[:, :, None], cols[:, None, :]]
                self.has_template[ms[sel]] = True
        memory = self.areas.shape[1]
        self.areas[ms, self.area_next[ms] % memory] = area
        self.area_next[ms] += 1

    def _mark_lost(self, ms: np.ndarray) -> None:
        self.lost[ms] = True
        self.vel[ms] = 0.0
        nb = self.nbrs[ms]
        self.anchor[ms] = np.where(self.lost[nb][..., None], np.nan, self.pos[nb])

    def _start(self, frame: np.ndarray):
        """The first frame: centroid and template of every marker at its initial position."""
        origin = self._prepare(frame, self.pos)
        m_count = len(self.pos)
        out = np.full((m_count, 2), np.nan)
        scores = np.full(m_count, np.nan)
        ms = np.flatnonzero(~self.lost)
        c = np.rint(self.pos[ms] - origin).astype(np.intp)
        x, y, area = self._centroids(ms, c[:, 0], c[:, 1])
        big = area >= 3
        self._accept(ms[big], x[big], y[big], area[big], np.ones(int(big.sum())))
        good = big & self.has_template[ms]
        out[ms[good]] = np.stack([x[good], y[good]], axis=1) + origin
        scores[ms[good]] = 1.0
        self.lost[ms[~good]] = True
        self.pos = np.where(np.isfinite(out), out, self.pos)
        self._mark_lost(np.flatnonzero(self.lost))
        self.started = True
        return out, scores, self.lost.copy()

    def step(self, frame: np.ndarray):
        """Track one frame; return (positions (M, 2) with NaN, scores (M,), lost (M,))."""
        if not self.started:
            return self._start(frame)
        p = self.p
        prev = self.pos.copy()
        prev_lost = self.lost.copy()
        origin = self._prepare(frame, prev)
        m_count = len(prev)
        new = np.full((m_count, 2), np.nan)
        areas = np.zeros(m_count)
        scores = np.full(m_count, np.nan)
        ms = np.flatnonzero(~prev_lost)
        x, y, area, score = self._match(ms, prev[ms] + self.vel[ms] - origin, p.search_radius_px)
        scores[ms] = score
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(x) & (score >= p.min_score) & (self._area_off(ms, area) <= 1.0)
        new[ms[ok]] = np.stack([x[ok], y[ok]], axis=1) + origin
        areas[ms[ok]] = area[ok]
        # Motion consistent with the neighbours' (catches jumps onto another blob).
        motion = new - prev
        neighbour_motion = _nan_median_rows(motion[self.nbrs])
        jump = np.linalg.norm(motion - np.where(np.isfinite(neighbour_motion),
                                                neighbour_motion, 0.0), axis=1)
        new[np.isfinite(jump) & (jump > p.max_jump_px)] = np.nan
        kept = np.isfinite(new[ms, 0])
        acc = ms[kept]
        self._accept(acc, new[acc, 0] - origin[0], new[acc, 1] - origin[1], areas[acc],
                     scores[acc])
        self.vel[acc] = new[acc] - prev[acc]
        self.pos[acc] = new[acc]
        self._mark_lost(ms[~kept])
        self._reacquire(np.flatnonzero(prev_lost), new, scores, origin)
        return new, scores, ~np.isfinite(new[:, 0])

    def _reacquire(self, candidates: np.ndarray, new, scores, origin) -> None:
        """Look for markers lost before this frame around their neighbour-moved last position."""
        p = self.p
        for m in candidates[self.has_template[candidates]]:
            nb = self.nbrs[m]
            shift = _nan_median_rows((new[nb] - self.anchor[m])[None])[0]
            shift = np.where(np.isfinite(shift), shift, 0.0)
            one = np.array([m])
            x, y, area, score = self._match(one, (self.pos[m] + shift - origin)[None],
                                            p.lost_search_radius_px)
            scores[m] = score[0]
            if not (np.isfinite(x[0]) and score[0] >= p.reacquire_score
                    and self._area_off(one, area)[0] <= 1.0):
                continue
            found = np.array([x[0], y[0]]) + origin
            same = (self.cls == self.cls[m]) & np.isfinite(new[:, 0])
            same[m] = False
            if same.any() and np.linalg.norm(new[same] - found, axis=1).min() < p.min_separation_px:
                continue
            new[m] = found
            self._accept(one, x, y, area, score)
            self.pos[m] = found
            self.vel[m] = 0.0
            self.lost[m] = False
