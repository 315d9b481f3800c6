"""Benchmark the capture core on a demo take: NCC tracking + triangulation + head-motion removal.

Builds a small demo study (seed 7) in a temporary folder, then, in fresh child processes,
tracks its first take from the true frame-0 positions (decoding included; the right camera in a
worker process), triangulates and removes head motion, several times (other work on the
machine skews single runs), and decodes the two videos alone. Reports the best and median frame
pairs per second, the CPU time per pair over all processes (the load-independent figure: a
2-core machine can do at most 2000 / that pairs per second), the peak resident memory of the
tracking process and of its worker, and the accuracy against the demo truth: 2-D RMS error,
hidden samples reported valid, and — through :func:`pipeline.tracking.take_tracking.track_take` and
:func:`pipeline.demo.compare.compare_take` — 3-D RMS error in the rig and head frames and the
head rotation error. Target (issue 3): ≥ 90 frame pairs/s on the 2-core machine.
"""
from __future__ import annotations

import json
import os
import statistics
import tempfile
from pathlib import Path

from benchmarks.common import Row

SEED = 7

_CHILD = r'''
import csv, json, resource, sys, time
import cv2, numpy as np
sys.path.insert(0, {root!r})
from pipeline.formats.calibration import read_calibration
from pipeline.formats.markers import read_markers
from pipeline.tracking.head_motion_removal import remove_head_motion
from pipeline.tracking.stereo_tracker import track_recording
from pipeline.tracking.triangulation import triangulate
study, mode = {study!r}, {mode!r}
take = study + "/recordings/take01"
if mode == "decode":
    caps = [cv2.VideoCapture(take + "/left.mkv"), cv2.VideoCapture(take + "/right.mkv")]
    started, n = time.perf_counter(), 0
    import threading
    counts = [0, 0]
    def read(i):
        while caps[i].read()[0]:
            counts[i] += 1
    threads = [threading.Thread(target=read, args=(i,)) for i in range(2)]
    [t.start() for t in threads]; [t.join() for t in threads]
    print(json.dumps({{"fps": counts[0] / (time.perf_counter() - started)}}))
    raise SystemExit
layout = read_markers(study + "/markers.toml")
calibration = read_calibration(study + "/rig/calibration.yaml")
names = layout.names
with open(study + "/truth/takes/take01/points2d.csv", newline="") as f:
    rows = list(csv.DictReader(f))
n = max(int(r["frame"]) for r in rows) + 1
P = np.full((2, n, len(names), 2), np.nan); V = np.zeros((2, n, len(names)), bool)
for r in rows:
    c, k, m = (0 if r["camera"] == "left" else 1), int(r["frame"]), names.index(r["marker"])
    P[c, k, m] = float(r["x_px"]), float(r["y_px"]); V[c, k, m] = r["visible"] == "1"
init = [np.where(V[c, 0][:, None], P[c, 0], np.nan) for c in range(2)]
cpu0 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
started = time.perf_counter()
res = track_recording(take + "/left.mkv", take + "/right.mkv", init[0], init[1], layout)
tri = triangulate(calibration, res.left_px, res.right_px)
head = remove_head_motion(tri.positions_mm, layout.rigid_indices, neutral_frame=0,
                          layout_neutral_mm=layout.neutral_mm, smooth_frames=9)
wall = time.perf_counter() - started
cpu1 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
cpu = sum(b.ru_utime + b.ru_stime - a.ru_utime - a.ru_stime for a, b in zip(cpu0, cpu1))
err = np.stack([np.linalg.norm(res.left_px - P[0], axis=2), np.linalg.norm(res.right_px - P[1], axis=2)])
good = np.isfinite(err) & V
out = {{"fps": n / wall, "cpu_ms": 1e3 * cpu / n, "rms": float(np.sqrt(np.mean(err[good] ** 2))),
        "coverage": float(good.sum() / V.sum()), "frames": n,
        "hidden_valid": int((np.isfinite(err) & ~V).sum()),
        "rss_self": cpu1[0].ru_maxrss / 1024, "rss_worker": cpu1[1].ru_maxrss / 1024}}
if mode == "accuracy":
    from pipeline.tracking.take_tracking import track_take
    from pipeline.demo.compare import compare_take
    track_take(take, study + "/results/bench-tracking")
    e = compare_take(study, study + "/results/bench-tracking", "take01")
    out.update(rig=e.rig_rms_mm, head=e.head_rms_mm, rot=e.rotation_rms_deg,
               hidden3d=e.hidden_reported_valid, wrong=e.wrong_valid)
print(json.dumps(out))
'''


def _child(study: Path, mode: str) -> dict:
    import subprocess
    import sys

    root = str(Path(__file__).resolve().parents[1])
    code = _CHILD.format(root=root, study=str(study), mode=mode)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(quick: bool) -> list[Row]:
    from pipeline.demo.build import build_demo

    repeats = 2 if quick else 3
    with tempfile.TemporaryDirectory(prefix="bench-tracking-") as tmp:
        study = build_demo(Path(tmp) / "study", utterances=1 if quick else 5, voices=0,
                           seed=SEED, workers=1)
        load = os.getloadavg()[0]
        runs = [_child(study, "track") for _ in range(repeats)]
        decode = [_child(study, "decode")["fps"] for _ in range(repeats)]
        acc = _child(study, "accuracy")
    fps = [r["fps"] for r in runs]
    cpu = min(r["cpu_ms"] for r in runs)
    return [
        Row(f"tracking+triangulation+head motion: pairs/s, best of {repeats} "
            f"({runs[0]['frames']} pairs, decode incl., load avg {load:.1f})",
            max(fps), "pairs/s", ">= 90", max(fps) >= 90),
        Row("tracking+triangulation+head motion: pairs/s, median", statistics.median(fps),
            "pairs/s"),
        Row("tracking+triangulation+head motion: CPU per pair, all processes (best)", cpu,
            "ms", "<= 22 (2 cores at 90 pairs/s)", cpu <= 22),
        Row("tracking: decode only (2 threads), best", max(decode), "pairs/s"),
        Row("tracking: peak memory, main process", max(r["rss_self"] for r in runs), "MiB",
            "bounded (streaming)"),
        Row("tracking: peak memory, right-camera worker", max(r["rss_worker"] for r in runs),
            "MiB", "bounded (streaming)"),
        Row("tracking: 2-D RMS error, visible samples reported", runs[0]["rms"], "px", "<= 0.2",
            runs[0]["rms"] <= 0.2),
        Row("tracking: share of visible samples reported", runs[0]["coverage"], ""),
        Row("tracking: hidden samples reported valid (2-D)", runs[0]["hidden_valid"], "samples"),
        Row("track_take: 3-D RMS error, rig frame", acc["rig"], "mm", "<= 0.5", acc["rig"] <= 0.5),
        Row("track_take: 3-D RMS error, head frame", acc["head"], "mm", "<= 0.5",
            acc["head"] <= 0.5),
        Row("track_take: head rotation RMS error", acc["rot"], "deg", "<= 0.1", acc["rot"] <= 0.1),
        Row("track_take: hidden samples reported valid (> 3 mm off)", acc["hidden3d"], "samples",
            "0", acc["hidden3d"] == 0),
    ]
