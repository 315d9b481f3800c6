"""Benchmark the whole capture pipeline (`facelab track`) on demo takes: speed, memory, accuracy.

Builds a demo study (6 sentences in two takes, seed 17: not one the stages were tuned on),
then, in a fresh child process, runs :func:`pipeline.tracking.take_tracking.track_take` on each take
(labeling, NCC tracking with decoding, triangulation, head-motion removal, resampling, writing)
and compares the outputs with the demo truth (:func:`pipeline.demo.compare.compare_take`).
Targets (issue 3): ≥ 90 frame pairs/s; 3-D RMS ≤ 0.5 mm rig frame and head frame; head rotation
error ≤ 0.1°; no hidden sample reported valid.
"""
from __future__ import annotations

import json
import tempfile

from benchmarks.common import Row, run_child

SEED = 17

_CHILD = r'''
import json, time
from pipeline.tracking.take_tracking import track_take
from pipeline.demo.compare import compare_take
study = {study!r}
out = study + "/results/tracking"
rows = []
for take in ("take01", "take02"):
    started = time.perf_counter()
    r = track_take(study + "/recordings/" + take, out)
    wall = time.perf_counter() - started
    e = compare_take(study, out, take)
    rows.append(dict(take=take, fps=r.n_frames / wall, **{{k: v for k, v in e.__dict__.items() if k != "take"}}))
print(json.dumps(rows))
'''


def run(quick: bool = False) -> list[Row]:
    from pipeline.demo.build import build_demo

    with tempfile.TemporaryDirectory() as tmp:
        study = build_demo(tmp + "/study", utterances=6, voices=0, seed=SEED)
        code = _CHILD.format(study=str(study))
        import subprocess
        import sys
        wall, peak = run_child(code)
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        rows = json.loads(proc.stdout.strip().splitlines()[-1])
    out = []
    for r in rows:
        t = r["take"]
        out += [Row(f"capture {t}: track+triangulate+head motion", r["fps"], "pairs/s", ">= 90",
                    r["fps"] >= 90),
                Row(f"capture {t}: 3-D RMS error, rig frame", r["rig_rms_mm"], "mm", "<= 0.5",
                    r["rig_rms_mm"] <= 0.5),
                Row(f"capture {t}: 3-D RMS error, head frame", r["head_rms_mm"], "mm", "<= 0.5",
                    r["head_rms_mm"] <= 0.5),
                Row(f"capture {t}: head rotation RMS error", r["rotation_rms_deg"], "deg", "<= 0.1",
                    r["rotation_rms_deg"] <= 0.1),
                Row(f"capture {t}: visible samples reported valid", 100 * r["valid_fraction"], "%"),
                Row(f"capture {t}: hidden samples reported valid (> 3 mm off)",
                    r["hidden_reported_valid"], "samples", "0", r["hidden_reported_valid"] == 0)]
    out.append(Row("capture: peak memory (largest process)", peak, "MiB"))
    return out
