"""Compare what the capture pipeline measured on a demo take with the demo's ground truth.

Consumes a demo study's ``truth/takes/NAME/`` and the outputs of :mod:`pipeline.tracking.take_tracking`
for that take; produces :class:`CaptureErrors` (the Capture issue's accuracy figures).
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.core.resample import resample_nearest, resample_positions
from pipeline.formats.recording import read_recording
from pipeline.formats.trajectories import read_c3d
from pipeline.tracking.head_motion_removal import read_head_pose_csv


@dataclass(frozen=True)
class CaptureErrors:
    take: str
    rig_rms_mm: float            # 3-D RMS error, rig frame, valid samples
    head_rms_mm: float           # 3-D RMS error, head frame, valid samples
    rotation_rms_deg: float      # head rotation error (RMS over frames)
    valid_fraction: float        # share of truly visible (both cameras) samples reported valid
    wrong_valid: int             # valid samples more than 3 mm from the truth
    hidden_reported_valid: int   # samples hidden in a camera yet reported valid (> 3 mm off)
    hidden_valid: int = 0        # samples hidden in a camera yet reported valid (any error)


def _truth_positions(folder: Path, n_markers: int) -> tuple[np.ndarray, np.ndarray]:
    with open(folder / "positions.csv", newline="") as handle:
        rows = np.array([[float(v) for v in r[2:]] for r in list(csv.reader(handle))[1:]])
    rows = rows.reshape(-1, n_markers, 6)
    return rows[..., :3], rows[..., 3:]


def read_points2d(path: str | Path, names) -> tuple[np.ndarray, np.ndarray]:
    """A take's true image points (``truth/takes/NAME/points2d.csv``): positions (2, N, M, 2) px,
    left camera first, markers in the order of ``names``, and visibility (2, N, M)."""
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    n = max(int(r["frame"]) for r in rows) + 1
    index = {name: i for i, name in enumerate(names)}
    points = np.full((2, n, len(names), 2), np.nan)
    visible = np.zeros((2, n, len(names)), bool)
    for r in rows:
        c, k, m = (0 if r["camera"] == "left" else 1), int(r["frame"]), index[r["marker"]]
        points[c, k, m] = float(r["x_px"]), float(r["y_px"])
        visible[c, k, m] = r["visible"] == "1"
    return points, visible


def _truth_visible(folder: Path, labels) -> np.ndarray:
    """(N, M) True where the marker is seen by both cameras."""
    return np.all(read_points2d(folder / "points2d.csv", labels)[1], axis=0)


def compare_take(study: str | Path, tracks_dir: str | Path, take: str) -> CaptureErrors:
    """Errors of ``tracks_dir/take.*`` against ``study/truth/takes/take``.

    The truth is resampled onto the audio clock exactly as the pipeline resamples its
    measurements, so the figures measure the pipeline and not the resampling.
    """
    study, tracks = Path(study), Path(tracks_dir)
    truth = study / "truth" / "takes" / take
    rec = read_recording(study / "recordings" / take)
    raw = read_c3d(tracks / f"{take}.raw.c3d")
    head = read_c3d(tracks / f"{take}.c3d")
    m = len(raw.labels)
    rig_t, head_t = _truth_positions(truth, m)
    times = rec.frame_times_s
    n_out = len(raw.positions_mm)
    rig_true = resample_positions(rig_t, times, fps=raw.rate_hz, n_frames=n_out).positions_mm
    head_true = resample_positions(head_t, times, fps=raw.rate_hz, n_frames=n_out).positions_mm
    visible = resample_nearest(_truth_visible(truth, raw.labels), times, fps=raw.rate_hz,
                               n_frames=n_out, fill=False).astype(bool)
    err_rig = np.linalg.norm(raw.positions_mm - rig_true, axis=2)
    err_head = np.linalg.norm(head.positions_mm - head_true, axis=2)
    valid = np.isfinite(err_rig) & np.isfinite(rig_true).all(axis=2)
    pose = np.loadtxt(truth / "head_pose.csv", delimiter=",", skiprows=1)
    rotvec, _, _ = read_head_pose_csv(tracks / f"{take}.head_pose.csv")   # empty cells: NaN
    ok = np.isfinite(rotvec).all(axis=1)
    R_true = Rotation.from_rotvec(pose[ok, 2:5])
    R_meas = Rotation.from_rotvec(rotvec[ok])
    angle = np.degrees((R_meas * R_true.inv()).magnitude())
    hvalid = np.isfinite(err_head)
    return CaptureErrors(
        take=take,
        rig_rms_mm=float(np.sqrt(np.mean(err_rig[valid] ** 2))),
        head_rms_mm=float(np.sqrt(np.mean(err_head[hvalid] ** 2))),
        rotation_rms_deg=float(np.sqrt(np.mean(angle ** 2))),
        valid_fraction=float(valid[visible].mean()) if visible.any() else float("nan"),
        wrong_valid=int((err_rig[valid] > 3.0).sum()),
        hidden_reported_valid=int((valid & ~visible & (np.nan_to_num(err_rig, nan=0) > 3.0)).sum()),
        hidden_valid=int((valid & ~visible).sum()))
