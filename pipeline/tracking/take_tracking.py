"""One take from stereo video to head-frame marker trajectories (the paper's section 2, whole).

Consumes a recording folder (FORMATS.md §3); produces, in an output folder (FORMATS.md §4):
``NAME.raw.c3d`` (rig frame), ``NAME.c3d`` (head frame, head motion removed), ``NAME.quality.csv``,
``NAME.head_pose.csv`` (frame, rotation vector, translation mm, fit residual mm), ``NAME.wav``
(the take's audio: the C3D frames are at k / fps on its clock), where NAME is the take's folder
name, and the 2-D tracks for review (``NAME.tracks2d.npz/.json``, :mod:`pipeline.tracking.track_store`).
Stages: detection and labeling of one frame (the first unless told) → NCC tracking (forward
and backward from it) → pose-guided re-acquisition of lost markers
(:mod:`pipeline.tracking.reacquisition`) → triangulation →
head-motion removal (Arun) → resampling onto the audio clock.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import numpy.typing as npt

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.core.resample import resample_nearest, resample_positions
from pipeline.core.video_frames import VideoFrames
from pipeline.formats.calibration import read_calibration
from pipeline.formats.markers import read_markers
from pipeline.formats.recording import read_recording
from pipeline.formats.trajectories import Quality, Trajectories, write_c3d, write_quality_csv
from pipeline.tracking.auto_labeling import label_markers
from pipeline.tracking.detection import detect_candidates
from pipeline.tracking.head_motion_removal import remove_head_motion, write_head_pose_csv
from pipeline.tracking.reacquisition import reacquire
from pipeline.tracking.stereo_tracker import track_recording
from pipeline.tracking.track_store import SOURCES, from_track_result, write_tracks
from pipeline.tracking.triangulation import triangulate


@dataclass(frozen=True)
class TakeTracking:
    """What :func:`track_take` wrote and measured."""
    name: str
    out_dir: Path
    n_frames: int
    labeled_confidence: np.ndarray     # (M,) labeling confidence (of the labelled frame)
    missing_fraction: float            # share of head-frame samples that are missing
    median_reproj_px: float
    median_rigid_residual_mm: float

    @property
    def paths(self) -> dict[str, Path]:
        stem = self.out_dir / self.name
        return {"raw": stem.with_suffix(".raw.c3d"), "head": stem.with_suffix(".c3d"),
                "quality": stem.with_suffix(".quality.csv"),
                "pose": stem.with_suffix(".head_pose.csv"), "audio": stem.with_suffix(".wav")}


def frames_at(recording, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """The left and right images (H, W, 3) BGR uint8 of frame ``frame``, exactly.

    :class:`pipeline.core.video_frames.VideoFrames` seeks to the frame (PyAV; OpenCV where PyAV is
    missing) rather than decoding every frame before it, so labeling late in a long take is
    fast; its images are the same pixels as reading the video from the start.
    """
    frames = []
    for path in (recording.left_path, recording.right_path):
        video = VideoFrames(path)
        try:
            frames.append(video.read(frame))
        finally:
            video.close()
    return frames[0], frames[1]


def label_frame(recording, calibration, layout, *, frame: int = 0):
    """Detect and label the markers in one frame pair; refuse a layout that isn't seen.

    Parameters
    ----------
    recording, calibration, layout
        The take (:func:`pipeline.formats.recording.read_recording`), its rig calibration and
        marker layout.
    frame
        The frame to label (0: the first); pass the same number as ``start_frame`` to
        :func:`track_take`.

    Returns
    -------
    pipeline.tracking.auto_labeling.Labeling
        Pixel positions of every marker in both cameras (NaN where not labeled).

    Raises
    ------
    FacelabError
        The frame cannot be read, or fewer than 3 rigid markers could be labeled in it.
    """

    if not isinstance(frame, (int, np.integer)) or frame < 0:
        raise FacelabError(f"is {frame!r}; expected a frame number ≥ 0", field="frame")
    left, right = frames_at(recording, int(frame))
    labeling = label_markers(detect_candidates(left, layout), detect_candidates(right, layout),
                             calibration, layout)
    # reducing axis 0 of the (2, M) array gives an (M,) array, never a scalar
    both = cast(npt.NDArray[np.bool_], labeling.labeled.all(axis=0))
    rigid_ok = both[layout.rigid_indices].sum()
    if rigid_ok < 3:
        where = "the first frame" if frame == 0 else f"frame {frame}"
        raise FacelabError(
            f"only {rigid_ok} rigid markers could be labeled in {where} (3 are needed); "
            f"unlabeled: {', '.join(labeling.unlabeled) or 'none'} — does the layout match "
            "what the cameras see?", path=recording.markers_path)
    return labeling


def label_first_frame(recording, calibration, layout):
    """:func:`label_frame` of frame 0."""
    return label_frame(recording, calibration, layout, frame=0)


#: Savitzky–Golay window (frames) for the head pose; 0 fits every frame on its own (the paper).
HEAD_SMOOTHING_FRAMES = 9


def track_take(recording_dir: str | Path, out_dir: str | Path, *, labeling=None,
               start_frame: int = 0, head_smoothing_frames: int = HEAD_SMOOTHING_FRAMES,
               progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> TakeTracking:
    """Track one take and write its trajectories (see the module docstring).

    Parameters
    ----------
    recording_dir
        A recording folder (FORMATS.md §3).
    out_dir
        Folder for the outputs (created).
    labeling
        Labels of frame ``start_frame`` (:class:`pipeline.tracking.auto_labeling.Labeling`), e.g. corrected
        by a person; detected automatically (:func:`label_frame`) when None. Markers left
        unlabeled stay missing.
    start_frame
        The labelled frame: markers are tracked from it to the end and back to frame 0.
    head_smoothing_frames
        Window of the head pose's temporal smoothing (see
        :func:`pipeline.tracking.head_motion_removal.remove_head_motion`); 0 for per-frame poses.
    progress, cancel
        ``progress(fraction, message)``, ``cancel() -> bool``.
    """

    report = progress or no_progress
    recording = read_recording(recording_dir)
    calibration = read_calibration(recording.calibration_path)
    layout = read_markers(recording.markers_path)
    name = Path(recording.folder).name
    report(0.0, f"{name}: labeling")
    if labeling is None:
        labeling = label_frame(recording, calibration, layout, frame=start_frame)
    check_cancel(cancel)
    tracked = track_recording(recording.left_path, recording.right_path, labeling.left_px,
                              labeling.right_px, layout, start_frame=start_frame, cancel=cancel,
                              progress=lambda f, m: report(0.02 + 0.88 * f, f"{name}: tracking"))
    report(0.90, f"{name}: re-acquiring lost markers")
    tracked = reacquire(tracked, recording.left_path, recording.right_path, calibration, layout,
                        start_frame=start_frame, cancel=cancel)
    report(0.95, f"{name}: triangulation")
    tracks = from_track_result(tracked, confidence=labeling.confidence,
                               recording=str(Path(recording.folder).resolve()))
    result = write_products(recording, tracks, out_dir, calibration=calibration, layout=layout,
                            head_smoothing_frames=head_smoothing_frames)
    write_tracks(tracks, Path(out_dir) / name)
    report(1.0, f"{name}: done")
    return result


def _combined_source(tracks, valid) -> np.ndarray:
    """(N, M) quality source of a 3-D sample from the two cameras' 2-D sources."""

    names = np.array(SOURCES)[tracks.source]            # (2, N, M)
    out = np.full(names.shape[1:], "tracked", dtype=object)
    for label in ("interpolated", "manual"):             # manual wins over interpolated
        out[(names == label).any(axis=0)] = label
    out[~valid] = "missing"
    return out.astype(str)


def write_products(recording, tracks, out_dir, *, calibration=None, layout=None,
                   head_smoothing_frames: int = HEAD_SMOOTHING_FRAMES) -> TakeTracking:
    """Triangulate 2-D tracks, remove head motion, resample and write the take's files.

    Used by :func:`track_take` and again after manual corrections (the review tab's export).
    """

    calibration = calibration or read_calibration(recording.calibration_path)
    layout = layout or read_markers(recording.markers_path)
    name = Path(recording.folder).name
    if tracks.names != layout.names:
        raise FacelabError("the tracks' markers differ from the layout's",
                           path=recording.markers_path)
    tri = triangulate(calibration, tracks.px[0], tracks.px[1])
    neutral = int(recording.manifest.neutral_frame)
    if not 0 <= neutral < tracks.n_frames:
        raise FacelabError(f"is {neutral}, but the take has {tracks.n_frames} frames",
                           path=Path(recording.folder) / "recording.toml", field="neutral_frame")
    head = remove_head_motion(tri.positions_mm, layout.rigid_indices, neutral_frame=neutral,
                              layout_neutral_mm=layout.neutral_mm,
                              smooth_frames=head_smoothing_frames)
    times = recording.frame_times_s
    fps = float(recording.manifest.fps)
    n_out = int(np.floor(recording.n_audio_samples / recording.audio_rate_hz * fps)) + 1
    raw = resample_positions(tri.positions_mm, times, fps=fps, n_frames=n_out)
    stab = resample_positions(head.positions_head_mm, times, fps=fps, n_frames=n_out)
    valid = np.isfinite(stab.positions_mm).all(axis=2)
    score = np.fmin(tracks.score[0], tracks.score[1])
    source = resample_nearest(_combined_source(tracks, np.isfinite(tri.positions_mm).all(axis=2)),
                              times, fps=fps, n_frames=n_out, fill="missing")
    quality = Quality(score=np.clip(resample_nearest(score, times, fps=fps, n_frames=n_out), 0, 1),
                      reproj_px=resample_nearest(tri.reproj_px, times, fps=fps, n_frames=n_out),
                      source=np.where(valid, source, "missing"), labels=layout.names)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / name
    write_c3d(Trajectories(layout.names, raw.positions_mm, fps), stem.with_suffix(".raw.c3d"))
    write_c3d(Trajectories(layout.names, stab.positions_mm, fps), stem.with_suffix(".c3d"))
    write_quality_csv(quality, stem.with_suffix(".quality.csv"), labels=layout.names)
    write_head_pose_csv(stem.with_suffix(".head_pose.csv"), head)
    with atomic_path(stem.with_suffix(".wav")) as tmp:
        shutil.copyfile(recording.audio_path, tmp)
    return TakeTracking(name, out, tracks.n_frames, tracks.confidence,
                        float(1.0 - valid.mean()), float(np.nanmedian(tri.reproj_px)),
                        float(np.nanmedian(head.residual_mm)))


def track_takes(recording_dirs, out_dir, *, head_smoothing_frames: int = HEAD_SMOOTHING_FRAMES,
                progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> list[TakeTracking]:
    """:func:`track_take` for several takes, one after the other, with one progress bar."""
    report = progress or no_progress
    results = []
    n = len(recording_dirs)
    for i, folder in enumerate(recording_dirs):
        def take_progress(fraction: float, message: str, i: int = i) -> None:
            report((i + fraction) / n, message)
        results.append(track_take(folder, out_dir, cancel=cancel,
                                  head_smoothing_frames=head_smoothing_frames, progress=take_progress))
    return results
