"""Suspect samples of a take's tracks, for a person to review, sorted by badness.

Consumes :class:`pipeline.tracking.track_store.Tracks2D` and, where known, the stereo reprojection error
(N, M) px and the rigid-fit residual (N, M) mm (see :func:`review_metrics`, which computes both
from the tracks, the calibration and the layout); produces a list of :class:`Suspect`, worst
first. Kinds:

- ``low_score``: a tracked sample whose NCC score is below ``min_score``;
- ``reprojection``: a stereo sample whose reprojection error is above ``max_reproj_px``;
- ``rigid``: a rigid marker that moved from its neutral head-frame place by more than
  ``max_rigid_mm``;
- ``jump``: a frame-to-frame motion that disagrees with the motion of the marker's nearest
  neighbours by more than ``jump_sigma`` robust deviations of the marker's own disagreement
  (and at least ``min_jump_px``);
- ``swap``: two markers of the same colour that exchange places between two frames (each is
  nearer the other's previous position than its own), i.e. the labels were swapped there;
- ``missing``: a run of missing samples (an occlusion or a lost marker), reported once at its
  first frame with its length.

Badness is a number where 1 means "at the threshold"; kinds are scaled so that a swap or a
long occlusion ranks above a marginal score.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np

from pipeline.tracking.head_motion_removal import remove_head_motion
from pipeline.tracking.track_store import SOURCES, Tracks2D
from pipeline.tracking.triangulation import triangulate

KINDS = ("swap", "missing", "jump", "reprojection", "rigid", "low_score")
_TRACKED = SOURCES.index("tracked")


@dataclass(frozen=True)
class Suspect:
    """One sample (or run of samples) to look at.

    ``camera`` is 0 (left), 1 (right) or -1 (the stereo pair); ``last_frame`` is the end of a
    missing run (else ``frame``); ``other`` is the partner marker of a swap (else -1).
    """
    frame: int
    marker: int
    camera: int
    kind: str
    badness: float
    last_frame: int = -1
    other: int = -1

    def describe(self, names) -> str:
        cam = {0: "left", 1: "right", -1: "stereo"}[self.camera]
        text = f"{self.kind} · {names[self.marker]} · {cam} · frame {self.frame}"
        if self.kind == "missing" and self.last_frame > self.frame:
            text += f"–{self.last_frame}"
        if self.other >= 0:
            text += f" ↔ {names[self.other]}"
        return text


@dataclass(frozen=True)
class ReviewMetrics:
    """Per-sample measures of a take, for the heat strip and the suspect list.

    score : (N, M) lower NCC score of the two cameras (NaN: no sample).
    reproj_px : (N, M) RMS stereo reprojection error, px (NaN: not triangulated).
    rigid_residual_mm : (N, M) rigid markers' distance from their neutral head-frame place, mm
        (NaN for non-rigid markers and missing samples).
    positions_mm : (N, M, 3) rig-frame positions (left camera), mm.
    """
    score: np.ndarray
    reproj_px: np.ndarray
    rigid_residual_mm: np.ndarray
    positions_mm: np.ndarray


def review_metrics(tracks: Tracks2D, calibration, layout, *, neutral_frame: int = 0) -> ReviewMetrics:
    """Triangulate the tracks and measure score, reprojection error and rigid-fit residual."""

    tri = triangulate(calibration, tracks.px[0], tracks.px[1])
    n, m = tracks.n_frames, tracks.px.shape[2]
    residual = np.full((n, m), np.nan)
    rigid = list(layout.rigid_indices)
    try:
        head = remove_head_motion(tri.positions_mm, rigid, neutral_frame=neutral_frame,
                                  layout_neutral_mm=layout.neutral_mm)
        ref = head.positions_head_mm[neutral_frame, rigid]
        residual[:, rigid] = np.linalg.norm(head.positions_head_mm[:, rigid] - ref, axis=2)
    except Exception:  # noqa: BLE001 - too few rigid markers: the residual stays unknown
        pass
    with np.errstate(invalid="ignore"):
        score = np.fmin(tracks.score[0], tracks.score[1])
    return ReviewMetrics(score, tri.reproj_px, residual, tri.positions_mm)


# ------------------------------------------------------------------------------ detectors

def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) of each run of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def _missing(tracks: Tracks2D) -> list[Suspect]:
    out = []
    n = tracks.n_frames
    for cam in (0, 1):
        missing = ~np.isfinite(tracks.px[cam]).all(axis=2)
        for marker in range(missing.shape[1]):
            for first, last in _runs(missing[:, marker]):
                length = last - first + 1
                whole = first == 0 and last == n - 1
                badness = 1.0 if whole else 1.5 + np.log2(length)
                out.append(Suspect(first, marker, cam, "missing", float(badness), last))
    return out


def _low_scores(tracks: Tracks2D, min_score: float) -> list[Suspect]:
    out = []
    for cam in (0, 1):
        score = tracks.score[cam]
        tracked = (tracks.source[cam] == _TRACKED) & np.isfinite(tracks.px[cam]).all(axis=2)
        with np.errstate(invalid="ignore"):
            bad = tracked & (score < min_score)
        for f, m in zip(*np.nonzero(bad)):
            out.append(Suspect(int(f), int(m), cam, "low_score",
                               float(1.0 + (min_score - score[f, m]) / min_score)))
    return out


def _over(values, limit: float, kind: str) -> list[Suspect]:
    if values is None:
        return []
    values = np.asarray(values, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = values > limit
    return [Suspect(int(f), int(m), -1, kind, float(values[f, m] / limit))
            for f, m in zip(*np.nonzero(bad))]


def _neighbours(px: np.ndarray, k: int) -> np.ndarray:
    """(M, k) nearest markers by median position."""
    with np.errstate(invalid="ignore"):
        centre = np.nanmedian(px, axis=0) if np.isfinite(px).any() else px[0]
    d = np.linalg.norm(centre[:, None] - centre[None], axis=2)
    d = np.where(np.isfinite(d), d, np.inf)
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1)[:, :min(k, len(centre) - 1)]


def _jumps(tracks: Tracks2D, sigma: float, min_px: float, k: int) -> list[Suspect]:
    out = []
    for cam in (0, 1):
        px = tracks.px[cam]
        if px.shape[1] < 2 or px.shape[0] < 3:
            continue
        motion = np.diff(px, axis=0)                                     # (N-1, M, 2)
        with np.errstate(invalid="ignore"), _quiet():
            neighbour = np.nanmedian(motion[:, _neighbours(px, k)], axis=2)
            off = np.linalg.norm(motion - neighbour, axis=2)            # (N-1, M)
            med = np.nanmedian(off, axis=0)
            mad = np.nanmedian(np.abs(off - med), axis=0)
            limit = np.maximum(med + sigma * 1.4826 * mad, min_px)
            bad = off > limit
        for f, m in zip(*np.nonzero(bad)):
            out.append(Suspect(int(f) + 1, int(m), cam, "jump", float(off[f, m] / limit[m])))
    return out


def _swaps(tracks: Tracks2D, colors, ratio: float) -> list[Suspect]:
    out = []
    colors = np.asarray(colors)
    for cam in (0, 1):
        px = tracks.px[cam]
        prev, cur = px[:-1], px[1:]
        for a in range(px.shape[1]):
            for b in range(a + 1, px.shape[1]):
                if colors[a] != colors[b]:
                    continue
                own = np.linalg.norm(cur[:, a] - prev[:, a], axis=1) + \
                    np.linalg.norm(cur[:, b] - prev[:, b], axis=1)
                crossed = np.linalg.norm(cur[:, a] - prev[:, b], axis=1) + \
                    np.linalg.norm(cur[:, b] - prev[:, a], axis=1)
                apart = np.linalg.norm(prev[:, a] - prev[:, b], axis=1)
                with np.errstate(invalid="ignore", divide="ignore"):
                    bad = (crossed * ratio < own) & (apart > 2.0)
                    value = 2.0 + np.log2(own / np.maximum(crossed, 0.25))
                for f in np.flatnonzero(bad):
                    out.append(Suspect(int(f) + 1, a, cam, "swap", float(value[f]), other=b))
    return out


class _quiet:
    """Silence numpy's all-NaN-slice RuntimeWarning inside a block."""

    def __enter__(self):
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def find_suspects(tracks: Tracks2D, *, reproj_px=None, rigid_residual_mm=None, colors=None,
                  min_score: float = 0.75, max_reproj_px: float = 1.5,
                  max_rigid_mm: float = 1.5, jump_sigma: float = 8.0, min_jump_px: float = 3.0,
                  neighbours: int = 4, swap_ratio: float = 3.0,
                  limit: int | None = None) -> list[Suspect]:
    """Suspect samples of ``tracks``, worst first.

    Parameters
    ----------
    tracks : Tracks2D
        (2, N, M, 2) pixel tracks with scores and sources.
    reproj_px : (N, M) array, optional
        Stereo reprojection error, px.
    rigid_residual_mm : (N, M) array, optional
        Rigid markers' distance from their neutral head-frame place, mm.
    colors : sequence of M colour-class names, optional
        Needed for swap detection (swaps happen between markers of the same colour).
    min_score, max_reproj_px, max_rigid_mm
        Thresholds (NCC 0–1, px, mm).
    jump_sigma, min_jump_px, neighbours
        Jump rule: robust deviations, least jump in px, and neighbours whose motion is compared.
    swap_ratio
        An exchange counts as a swap when moving "crossed" is this many times shorter.
    limit
        Keep only the ``limit`` worst.

    Returns
    -------
    list of Suspect
        Sorted by badness, descending (ties: by frame, marker).
    """
    found = (_missing(tracks) + _low_scores(tracks, min_score)
             + _over(reproj_px, max_reproj_px, "reprojection")
             + _over(rigid_residual_mm, max_rigid_mm, "rigid")
             + _jumps(tracks, jump_sigma, min_jump_px, neighbours)
             + (_swaps(tracks, colors, swap_ratio) if colors is not None else []))
    found.sort(key=lambda s: (-s.badness, s.frame, s.marker, s.camera))
    return found[:limit] if limit is not None else found


def update_metrics(metrics: ReviewMetrics, tracks: Tracks2D, calibration, layout, frames, *,
                   neutral_frame: int = 0) -> ReviewMetrics:
    """:func:`review_metrics` recomputed only for ``frames`` (after an edit there), merged in.

    Each frame's head fit depends only on that frame and the neutral frame, so the result equals
    a full recomputation unless the neutral frame itself was edited (then call
    :func:`review_metrics`).
    """
    frames = sorted({int(f) for f in frames})
    if not frames:
        return metrics
    if neutral_frame in frames:
        return review_metrics(tracks, calibration, layout, neutral_frame=neutral_frame)
    rows = [neutral_frame] + frames
    part = review_metrics(dataclasses.replace(tracks, px=tracks.px[:, rows],
                                              score=tracks.score[:, rows],
                                              source=tracks.source[:, rows]),
                          calibration, layout, neutral_frame=0)
    out = [a.copy() for a in (metrics.score, metrics.reproj_px, metrics.rigid_residual_mm,
                              metrics.positions_mm)]
    for array, new in zip(out, (part.score, part.reproj_px, part.rigid_residual_mm,
                                part.positions_mm)):
        array[frames] = new[1:]
    return ReviewMetrics(*out)
