"""Stereo calibration from the demo lab's board views: accuracy against the truth, and time.

The views are made as ``facelab demo`` makes them (``true_rig(rng([seed, 1]))``, 20 ChArUco
views from ``rng([seed, 2])``) for seeds the calibration was not tuned on. Targets (Capture
issue): baseline within 0.5 % of the truth, RMS <= 0.3 px; focal lengths within 1 %.
"""
from __future__ import annotations

import time

import numpy as np

from benchmarks.common import Row

SEEDS = (7, 101, 202)


def _one(seed: int) -> dict[str, float]:
    from pipeline.capture.stereo_calibration import calibrate_stereo_images
    from pipeline.demo import rig

    truth = rig.true_rig(np.random.default_rng([seed, 1]))
    views = rig.render_board_views(truth, n_views=20, rng=np.random.default_rng([seed, 2]))
    started = time.perf_counter()
    result = calibrate_stereo_images([(left, right) for left, right, _ in views], rig.board_spec())
    elapsed = time.perf_counter() - started
    cal, rep = result.calibration, result.repeatability
    focal = np.array([cal.K1[0, 0] / truth.K1[0, 0], cal.K1[1, 1] / truth.K1[1, 1],
                      cal.K2[0, 0] / truth.K2[0, 0], cal.K2[1, 1] / truth.K2[1, 1]]) - 1
    baseline_spread, focal_spread = rep.relative_spreads()
    return {"baseline": 100 * abs(cal.baseline_mm / truth.baseline_mm - 1),
            "focal": 100 * float(np.max(np.abs(focal))), "rms": cal.rms_px,
            "view_rms": float(result.views.rms_px[:, 2].max()),
            "baseline_spread": rep.baseline_spread_mm, "focal_spread": 100 * focal_spread,
            "seconds": elapsed}


def run(quick: bool = False) -> list[Row]:
    results = [_one(seed) for seed in (SEEDS[:1] if quick else SEEDS)]
    worst = {key: max(r[key] for r in results) for key in results[0]}
    n = len(results)
    return [
        Row(f"calibration ({n} demo rigs x 20 views): worst baseline error", worst["baseline"], "%",
            "<= 0.5 %", worst["baseline"] <= 0.5),
        Row("calibration: worst focal length error", worst["focal"], "%", "<= 1 %",
            worst["focal"] <= 1.0),
        Row("calibration: worst overall stereo RMS", worst["rms"], "px", "<= 0.3 px",
            worst["rms"] <= 0.3),
        Row("calibration: worst single-view stereo RMS", worst["view_rms"], "px"),
        Row("calibration: worst half-split baseline spread", worst["baseline_spread"], "mm"),
        Row("calibration: worst half-split focal spread", worst["focal_spread"], "%"),
        Row("calibration: detect + calibrate 20 views (slowest)", worst["seconds"], "s"),
    ]


if __name__ == "__main__":
    from benchmarks.__main__ import print_table

    print_table(run(quick=False))
