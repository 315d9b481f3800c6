"""Benchmark the demo lab's stereo renderer: frame pairs per second and milliseconds per part.

Run: ``.venv/bin/python benchmarks/bench_render.py [--frames 200] [--threads 1]``.
Target: >= 40 frame pairs/s on one core (the default demo renders ~3,000 pairs).
"""
from __future__ import annotations

import argparse
import collections
import functools
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.demo import rig
from pipeline.demo.render import StereoRenderer
from pipeline.formats.markers import read_markers
from resources import resource_path

LAYOUT = resource_path("markers.toml")
PARTS = ("_update_mouth", "_shade_head", "_draw_stickers", "_draw_occluders", "_finish")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (1 = one core)")
    parser.add_argument("--occluder", action="store_true", help="add a finger in front of the face")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    rng = np.random.default_rng(0)
    calibration = rig.true_rig(rng)
    layout = read_markers(LAYOUT)
    t0 = time.perf_counter()
    renderer = StereoRenderer(calibration, layout, rng=rng)
    print(f"set-up: {1e3 * (time.perf_counter() - t0):.0f} ms")

    spent = collections.defaultdict(float)
    for name in PARTS:
        method = getattr(renderer, name)

        @functools.wraps(method)
        def timed(*a, _method=method, _name=name, **k):
            start = time.perf_counter()
            try:
                return _method(*a, **k)
            finally:
                spent[_name] += time.perf_counter() - start
        setattr(renderer, name, timed)

    neutral = layout.neutral_mm
    occluders = (((20.0, 60.0, 560.0), (60.0, -10.0, 560.0), 8.0),) if args.occluder else ()
    start = time.perf_counter()
    for k in range(args.frames):
        phase = 2 * np.pi * k / 90.0
        R_head = np.diag([1.0, -1.0, -1.0]) @ cv2.Rodrigues(
            np.array([0.08 * np.sin(phase), 0.3 * np.sin(0.7 * phase), 0.05]))[0]
        t_head = np.array([60.0 + 10 * np.sin(phase), -60.0, 620.0])
        markers = neutral + rng.normal(0, 1.0, neutral.shape)
        renderer.render(R_head, t_head, markers, occluders=occluders, rng=rng)
    total = time.perf_counter() - start
    print(f"{args.frames} frame pairs in {total:.2f} s: {args.frames / total:.1f} frame pairs/s "
          f"({1e3 * total / args.frames:.1f} ms per pair, OpenCV threads {args.threads})")
    accounted = 0.0
    for name in PARTS:
        accounted += spent[name]
        print(f"  {name:16s} {1e3 * spent[name] / args.frames:6.2f} ms per pair")
    print(f"  {'other':16s} {1e3 * (total - accounted) / args.frames:6.2f} ms per pair")


def run(quick: bool = False) -> list:
    """For `python -m benchmarks`: frame pairs/s of the renderer on one core."""
    import re
    import subprocess
    import sys

    from benchmarks.common import Row

    frames = 60 if quick else 200
    proc = subprocess.run([sys.executable, __file__, "--frames", str(frames)], check=True,
                          capture_output=True, text=True)
    fps = float(re.search(r"([0-9.]+) frame pairs/s", proc.stdout).group(1))
    return [Row("demo renderer: stereo frame pairs/s (one core)", fps, "pairs/s", ">= 40", fps >= 40)]


if __name__ == "__main__":
    main()
