"""Capture errors of every take of a demo study against its truth: median and range.

    python tools/capture_errors.py STUDY

Reads ``STUDY/results/tracking`` (what ``facelab demo`` or ``facelab track`` wrote) and
``STUDY/truth`` (:func:`pipeline.demo.compare.compare_take`); prints the 3-D RMS errors in the rig
and the head frame, the head rotation error, the share of visible samples reported, the samples
more than 3 mm off reported valid and the hidden samples reported valid.
"""
from __future__ import annotations

import statistics
import sys

from pipeline.demo.compare import compare_take
from pipeline.study.layout import StudyLayout

FIGURES = ("rig_rms_mm", "head_rms_mm", "rotation_rms_deg", "valid_fraction", "wrong_valid",
           "hidden_valid")


def main(study: str) -> None:
    layout = StudyLayout(study)
    rows = [compare_take(study, layout.tracking_dir, folder.name) for folder in layout.recordings()]
    for name in FIGURES:
        values = [getattr(r, name) for r in rows]
        print(f"{name}: median {statistics.median(values):.4g}  min {min(values):.4g}  "
              f"max {max(values):.4g}  ({len(values)} takes)")


if __name__ == "__main__":
    main(sys.argv[1])
