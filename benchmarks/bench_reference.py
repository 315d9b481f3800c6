"""facelab's tracker against the plain centroid tracker (benchmarks/reference_tracker.py), same takes.

Builds a demo study in a temporary folder (seed 23, named here and used for nothing else; 10
sentences in two takes, or 4 with ``--quick``), or measures on ``STUDY`` when run as
``python -m benchmarks.bench_reference STUDY``. On every take both trackers start from the
true frame-0 positions: facelab through :func:`pipeline.tracking.take_tracking.track_take` with
those labels, the reference through :func:`benchmarks.reference_tracker.reference_take` given
the known labels of every frame (the truth of the visible stickers: the centroid's precision,
as issue #15 measured it, not a tracker's). Both
are scored by :func:`pipeline.demo.compare.compare_take` (3-D RMS in the rig and head frames,
share of visible samples reported, wrong samples reported valid) and by the 2-D RMS error of
their tracks against ``truth/takes/NAME/points2d.csv`` (visible samples). Prints the median and
the worst take of each figure for both. Issue #15's target: facelab at least as precise as the
reference on every figure.

The held-out suite (benchmarks/bench_heldout.py) runs this comparison on every lab configuration.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import Row
from benchmarks.reference_tracker import reference_take
from pipeline.demo.compare import compare_take, read_points2d
from pipeline.formats.markers import read_markers
from pipeline.formats.recording import read_recording
from pipeline.study.layout import StudyLayout
from pipeline.tracking.auto_labeling import Labeling
from pipeline.tracking.take_tracking import track_take
from pipeline.tracking.track_store import read_tracks

#: Seed of the benchmark's own demo study; no parameter was tuned on it.
SEED = 23


def _true_labeling(left_px: np.ndarray, right_px: np.ndarray, names: tuple[str, ...]) -> Labeling:
    """The labels a person would confirm: the true frame-0 positions (NaN where not seen)."""
    m = len(names)
    both = np.isfinite(left_px).all(axis=1) & np.isfinite(right_px).all(axis=1)
    return Labeling(left_px=left_px.copy(), right_px=right_px.copy(), confidence=both.astype(float),
                    unlabeled=tuple(n for n, ok in zip(names, both) if not ok),
                    R_head=np.full((3, 3), np.nan), t_head_mm=np.full(3, np.nan), scale=float("nan"),
                    residual_mm=float("nan"), distance_mm=np.full(m, np.nan),
                    left_index=np.full(m, -1), right_index=np.full(m, -1))


def _rms_2d(px: np.ndarray, truth: np.ndarray, visible: np.ndarray) -> float:
    n = min(px.shape[1], truth.shape[1])
    error = np.linalg.norm(px[:, :n] - truth[:, :n], axis=3)
    ok = visible[:, :n] & np.isfinite(error)
    return float(np.sqrt(np.mean(error[ok] ** 2)))


def measure(study: Path) -> dict[str, dict[str, list[float]]]:
    """Per tracker, per figure: one value per take of ``study``."""
    layout_paths = StudyLayout(study)
    figures: dict[str, dict[str, list[float]]] = {"facelab": {}, "reference": {}}
    with tempfile.TemporaryDirectory(prefix="bench-reference-") as tmp:
        for folder in layout_paths.recordings():
            take = folder.name
            recording = read_recording(folder)
            layout = read_markers(recording.markers_path)
            truth, visible = read_points2d(layout_paths.truth_takes_dir / take / "points2d.csv", layout.names)
            outs = {"facelab": Path(tmp) / "facelab", "reference": Path(tmp) / "reference"}
            labeling = _true_labeling(truth[0, 0], truth[1, 0], layout.names)
            track_take(folder, outs["facelab"], labeling=labeling)
            guide = np.where(visible[..., None], truth, np.nan)
            reference_take(folder, outs["reference"], truth[0, 0], truth[1, 0], guide_px=guide)
            for tracker, out in outs.items():
                errors = compare_take(study, out, take)
                tracks = read_tracks(out / take)
                row = figures[tracker]
                row.setdefault("2-D RMS error, visible samples (px)", []).append(
                    _rms_2d(tracks.px, truth, visible))
                row.setdefault("3-D RMS error, rig frame (mm)", []).append(errors.rig_rms_mm)
                row.setdefault("3-D RMS error, head frame (mm)", []).append(errors.head_rms_mm)
                row.setdefault("visible samples reported (share)", []).append(errors.valid_fraction)
                row.setdefault("samples > 3 mm off reported valid", []).append(errors.wrong_valid)
                row.setdefault("samples hidden in a camera reported valid", []).append(errors.hidden_valid)
    return figures


def rows(figures: dict[str, dict[str, list[float]]], what: str) -> list[Row]:
    out = []
    for name, facelab in figures["facelab"].items():
        reference = figures["reference"][name]
        higher_is_better = name.startswith("visible")
        worst = max if not higher_is_better else min
        precision = "RMS" in name          # the reference knows the labels: coverage is no contest
        for label, pick in (("median", statistics.median), ("worst take", worst)):
            ours, theirs = pick(facelab), pick(reference)
            ok = (ours >= theirs if higher_is_better else ours <= theirs) if precision else None
            out.append(Row(f"{what}: {name}, {label}: facelab (reference {theirs:.4g})", ours, "",
                           "at least as precise as the reference" if precision else "", ok))
    return out


def run(quick: bool) -> list[Row]:
    from pipeline.demo.build import build_demo  # deferred: only this benchmark builds its own study

    with tempfile.TemporaryDirectory(prefix="bench-reference-study-") as tmp:
        study = build_demo(Path(tmp) / "study", utterances=4 if quick else 10, voices=0, seed=SEED)
        n_takes = len(StudyLayout(study).recordings())
        return rows(measure(study), f"tracking vs plain centroids (demo seed {SEED}, {n_takes} takes)")


if __name__ == "__main__":
    from benchmarks.__main__ import print_table  # deferred: the table printer of the suite

    target = Path(sys.argv[1])
    print_table(rows(measure(target), f"tracking vs plain centroids ({target.name})"))
