"""The plainest marker tracker there is, as the peer facelab's tracker must beat (issue #15).

Per camera and sticker: threshold the frame on the sticker's colour class (hue range and minimum
saturation of ``markers.toml``, a brightness floor), take the connected blob nearest to where the
sticker was in the previous frame, within ``window_px``, and report the centroid of its pixels.
It starts from known labels (the true positions in the first frame) and has no prediction, no
template, no epipolar check and no occlusion handling: a sticker whose blob is not found is
missing in that frame, and the search stays where the sticker was last seen. Given the known
labels of every frame (the demo truth) it searches around those instead: then it measures how
precise a plain centroid of the sticker's pixels is, with no tracking at all.

The 2-D tracks then go through the same triangulation, rigid head-pose fit (per frame, no
smoothing) and resampling as facelab's own (:func:`pipeline.tracking.take_tracking.write_products`),
so that the take's files (``NAME.raw.c3d``, ``NAME.c3d``, ``NAME.head_pose.csv``) compare with the
truth exactly as facelab's do (:func:`pipeline.demo.compare.compare_take`), and a difference in
the figures is a difference of the 2-D trackers.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.formats.markers import MarkerLayout, read_markers
from pipeline.formats.recording import read_recording
from pipeline.tracking.take_tracking import TakeTracking, write_products
from pipeline.tracking.track_store import SOURCES, Tracks2D, write_tracks

#: Half-width of the square searched around the previous position, px.
WINDOW_PX = 8
#: Brightness (HSV value, 0–1) below which a pixel is not a sticker.
VALUE_MIN = 0.12


def colour_masks(frame_bgr: np.ndarray, layout: MarkerLayout, *, value_min: float = VALUE_MIN
                 ) -> dict[str, np.ndarray]:
    """(H, W) bool mask per colour class: hue inside the class's range, saturation at or above its
    minimum, brightness at or above ``value_min``."""
    hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV_FULL).astype(np.float32)
    hue = hsv[..., 0] * (360.0 / 256.0)
    saturation, value = hsv[..., 1] / 255.0, hsv[..., 2] / 255.0
    bright = value >= value_min
    return {name: np.asarray(cls.contains_hue(hue)) & (saturation >= cls.saturation_min) & bright
            for name, cls in layout.colors.items()}


def nearest_blob_centroid(mask: np.ndarray, near_px: np.ndarray, window_px: int = WINDOW_PX
                          ) -> np.ndarray:
    """(2,) centroid (x, y) of the 8-connected blob of ``mask`` nearest to ``near_px`` whose pixels
    lie within ``window_px`` of it; NaN when there is none. Blobs are cut at the window's edge."""
    h, w = mask.shape
    cx, cy = int(round(float(near_px[0]))), int(round(float(near_px[1])))
    x0, x1 = max(cx - window_px, 0), min(cx + window_px + 1, w)
    y0, y1 = max(cy - window_px, 0), min(cy + window_px + 1, h)
    if x0 >= x1 or y0 >= y1:
        return np.full(2, np.nan)
    window = mask[y0:y1, x0:x1].astype(np.uint8)
    n, labels, _, centroids = cv2.connectedComponentsWithStats(window, connectivity=8)
    if n <= 1:
        return np.full(2, np.nan)
    centres = centroids[1:] + (x0, y0)
    best = int(np.argmin(np.linalg.norm(centres - near_px, axis=1)))
    return centres[best].astype(float)


def track_centroids(video_path: str | Path, initial_px: np.ndarray, layout: MarkerLayout, *,
                    guide_px: np.ndarray | None = None, window_px: int = WINDOW_PX) -> np.ndarray:
    """(N, M, 2) sticker centroids, px, in every frame of one camera's video; NaN = not found.

    ``initial_px`` (M, 2): the stickers' positions in frame 0 (the known labels); NaN for a
    sticker not seen there, which then stays missing. ``guide_px`` (N, M, 2), optional: known
    labels in every frame (the demo truth), searched around instead of the last position found;
    NaN there (a hidden sticker) means not looked for in that frame. With it the figures measure
    the centroid's precision alone, without any tracking.
    """
    capture = cv2.VideoCapture(str(video_path))
    if not capture.isOpened():
        raise OSError(f"{video_path}: cannot be opened as a video")
    colours = [m.color for m in layout.markers]
    last = np.asarray(initial_px, dtype=float).copy()
    frames = []
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            masks = colour_masks(frame, layout)
            found = np.full_like(last, np.nan)
            if guide_px is not None:
                k = len(frames)
                last = guide_px[k] if k < len(guide_px) else np.full_like(last, np.nan)
            for m, colour in enumerate(colours):
                if np.isfinite(last[m]).all():
                    found[m] = nearest_blob_centroid(masks[colour], last[m], window_px)
            seen = np.isfinite(found).all(axis=1)
            last[seen] = found[seen]
            frames.append(found)
    finally:
        capture.release()
    return np.array(frames).reshape(len(frames), len(colours), 2)


def reference_take(recording_dir: str | Path, out_dir: str | Path, initial_left_px: np.ndarray,
                   initial_right_px: np.ndarray, *, guide_px: np.ndarray | None = None) -> TakeTracking:
    """Track a recording with :func:`track_centroids` in both cameras (``guide_px`` (2, N, M, 2):
    known labels in every frame of each camera, optional) and write the take's files into
    ``out_dir`` as facelab's ``track_take`` does (``NAME.tracks2d.*`` too; per-frame head pose,
    no smoothing)."""
    recording = read_recording(recording_dir)
    layout = read_markers(recording.markers_path)
    guides = (None, None) if guide_px is None else (guide_px[0], guide_px[1])
    left = track_centroids(recording.left_path, initial_left_px, layout, guide_px=guides[0])
    right = track_centroids(recording.right_path, initial_right_px, layout, guide_px=guides[1])
    if not len(left) == len(right) == recording.n_frames:
        raise ValueError(f"{recording_dir}: the videos hold {len(left)} and {len(right)} frames, "
                         f"frames.csv {recording.n_frames}")
    px = np.stack([left, right])
    found = np.isfinite(px).all(axis=3)
    tracks = Tracks2D(names=layout.names, px=px, score=found.astype(float),
                      source=np.where(found, SOURCES.index("tracked"),
                                      SOURCES.index("missing")).astype(np.uint8),
                      confidence=np.ones(len(layout.names)), recording=str(recording_dir))
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    write_tracks(tracks, Path(out_dir) / Path(recording_dir).name)
    return write_products(recording, tracks, out_dir, layout=layout, head_smoothing_frames=0)
