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
score that no other marker already claims.

Speed: the per-marker work (blob centroids, coverage centroids, area checks, template renewal)
is vectorised across markers; only ``cv2.matchTemplate`` runs once per marker. The left camera
is tracked in this process and the right one in a worker process (a fresh interpreter, never a
fork), each decoding its own video in a thread through a small bounded queue and streaming its
samples back in batches, so a take is never held in memory. Tracking may start at any labelled
frame k: forward from k to the end, then backward from k to 0, the frames before k decoded in
chunks after a seek that is checked against a checksum of every frame taken on the forward
reading (a codec whose seek is not frame-exact falls back to reading from the start).
One camera's tracking state and its vectorised building blocks (membership images, blob and
coverage centroids) are in :mod:`pipeline.tracking.camera_tracker`; the decoding, the worker process and
the collector of the two cameras' samples are in :mod:`pipeline.tracking.streams`.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.markers import MarkerLayout
from pipeline.tracking.camera_tracker import CameraTracker, membership_luts
from pipeline.tracking.params import TrackingParams
from pipeline.tracking.streams import (
    FrameReader,
    SampleCollector,
    backward_frames,
    forward_frames,
    open_video,
    pack_samples,
    track_in_parallel,
)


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


# ------------------------------------------------------------------------------ one camera, whole take

#: Frames read per seek when a take is tracked backward from a labelled frame (bounds memory).
BACKWARD_CHUNK_FRAMES = 32
#: Samples sent together from a camera's tracker to the collector.
_BATCH = 16


@dataclass(frozen=True)
class _CameraJob:
    """What one camera's tracking needs (picklable: it is sent to a worker process)."""
    path: Path
    initial_px: np.ndarray
    class_index: np.ndarray
    lut_list: list
    params: TrackingParams
    refine: np.ndarray | None
    start_frame: int


def _run_pass(job: _CameraJob, frames, first: int, direction: int, emit, cancel) -> tuple:
    """Track ``frames`` (absolute indices ``first``, ``first + direction``, …) from the labels.

    ``emit(first_index, direction, samples)`` receives the samples in batches; with
    ``direction`` −1 the first frame (the labelled one) only starts the tracker. Returns
    (number of frames, a copy of the first frame).
    """
    tracker = CameraTracker(job.initial_px, job.class_index, job.lut_list, job.params, job.refine)
    batch, count, head = [], 0, None
    for frame in frames:
        check_cancel(cancel)
        sample = tracker.step(frame)
        if count == 0:
            head = frame.copy()
        if direction > 0 or count > 0:
            batch.append(sample)
        count += 1
        if len(batch) == _BATCH:
            emit(first + direction * (count - len(batch)), direction, batch)
            batch = []
    if batch:
        emit(first + direction * (count - len(batch)), direction, batch)
    return count, head


def _track_camera(job: _CameraJob, emit, cancel) -> int:
    """Track one camera's video forward from ``job.start_frame``, then backward to frame 0.

    Returns the number of frames of the video.
    """
    k = job.start_frame
    fingerprints: list = []
    reader = FrameReader(forward_frames(job.path, k, fingerprints), job.params.queue_size,
                          job.path.name)
    reader.start()
    try:
        count, head = _run_pass(job, reader, k, 1, emit, cancel)
    finally:
        reader.close()
    if count == 0:
        if k == 0:
            raise FacelabError("has no frames that OpenCV can decode", path=job.path)
        raise FacelabError(f"has {len(fingerprints)} frames; cannot start tracking at frame {k}",
                           path=job.path, field="start_frame")
    if k > 0:
        back = FrameReader(backward_frames(job.path, k - 1, fingerprints,
                                             BACKWARD_CHUNK_FRAMES), 2, job.path.name)
        back.start()
        try:
            _run_pass(job, itertools.chain([head], back), k, -1, emit, cancel)
        finally:
            back.close()
    return k + count


# ------------------------------------------------------------------------------ both cameras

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


def _frame_count(paths) -> int:
    """Frames the container says the left video has (0 when it does not say); opens both."""
    counts = []
    for path in paths:
        if not path.is_file():
            raise FacelabError("does not exist or is not a file", path=path)
        capture = open_video(path)
        counts.append(max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0), 0))
        capture.release()
    return counts[0]


def track_recording(left_video: str | PathLike, right_video: str | PathLike,
                    initial_left_px: np.ndarray, initial_right_px: np.ndarray,
                    layout: MarkerLayout, *, params: TrackingParams = TrackingParams(),
                    start_frame: int = 0, parallel: bool = True,
                    progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> TrackResult:
    """Track every marker through both videos of a stereo take by NCC template matching.

    Parameters
    ----------
    left_video, right_video
        Video files of the left and right camera (same number of frames).
    initial_left_px, initial_right_px : (M, 2)
        Marker positions in frame ``start_frame``, distorted pixel coordinates, in layout
        order; NaN for a marker not seen (it stays missing: there is nothing to search around).
    layout
        The marker layout; each marker's colour class makes its membership image.
    params
        :class:`TrackingParams`.
    start_frame
        The frame the initial positions belong to (0: the first). Markers are tracked from it
        to the end and from it back to frame 0 (decoded in chunks of
        :data:`BACKWARD_CHUNK_FRAMES` frames, so memory stays bounded); the result is indexed
        by absolute frame either way.
    parallel
        Track the right camera in a worker process (decoding its own video) while this process
        tracks the left one, so the two cores both work; False tracks both here, one after the
        other (same results).
    progress, cancel
        ``progress(fraction, message)`` and ``cancel() -> bool`` callbacks.

    Returns
    -------
    TrackResult
        (N, M, 2) positions, (N, M) scores and lost flags per camera.

    Raises
    ------
    FacelabError
        A video that cannot be opened or yields no frame, videos of different lengths, a
        ``start_frame`` outside the take, or initial positions of the wrong shape.
    CancelledError
        When ``cancel()`` returns True.
    """
    params.check()
    left0, right0 = _check_inputs(initial_left_px, initial_right_px, layout)
    if not isinstance(start_frame, (int, np.integer)) or start_frame < 0:
        raise FacelabError(f"is {start_frame!r}; expected a frame number ≥ 0", field="start_frame")
    paths = [Path(left_video), Path(right_video)]
    expected = _frame_count(paths)
    names = list(layout.colors)
    lut_list = [membership_luts(layout.colors[n], params) for n in names]
    class_index = np.array([names.index(m.color) for m in layout.markers], dtype=int)
    refine = np.array([marker.rigid for marker in layout.markers], dtype=bool) \
        if params.coverage_rigid_only else None
    jobs = [_CameraJob(path, init, class_index, lut_list, params, refine, int(start_frame))
            for path, init in zip(paths, (left0, right0))]
    work = expected + int(start_frame)
    collector = SampleCollector(work, progress)
    if parallel:
        track_in_parallel(_track_camera, jobs, collector, cancel)
    else:
        for camera, job in enumerate(jobs):
            collector.counts[camera] = _track_camera(
                job, lambda *batch, c=camera: collector.add(c, pack_samples(*batch)), cancel)
    (lp, ls, ll), (rp, rs, rl) = collector.result(len(layout.names), paths)
    return TrackResult(names=layout.names, left_px=lp, right_px=rp, score_left=ls,
                       score_right=rs, lost_left=ll, lost_right=rl)


