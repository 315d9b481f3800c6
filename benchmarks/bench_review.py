"""Review tab scrubbing: decode and draw one frame pair, for frames not yet decoded and others.

Target (the review issue): each frame shown (decode and draw) within 50 ms on this machine.
A "frame shown" is ``ReviewTab.show_frame`` (decode, overlays, 3-D view, timeline cursor) plus
the repaint and the events it causes, timed on the GUI thread:

- random: frames anywhere in the take, each one not in the cache (the cache is emptied and
  the prefetcher stopped before every frame), with the default decoder (PyAV where installed)
  and with the OpenCV fallback;
- drag: what dragging on the timeline asks for (runs of 1–6 frame steps forward, then back,
  one every :data:`widgets.timeline.MIN_INTERVAL_MS`, the prefetcher running between them);
- sequential (the arrow keys) and cached frames.

Uses a small demo study built into a temporary folder (tracks = the demo's true 2-D points),
or the study given on the command line (``python -m benchmarks.bench_review STUDY``).
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import Row

TARGET_MS = 50.0


def _study(folder: Path) -> Path:
    from pipeline.demo.build import build_demo
    from pipeline.tracking.track_store import write_tracks
    from tests.fixtures.tracks import truth_tracks

    study = folder / "study"
    build_demo(study, utterances=3, voices=0, seed=5)
    write_tracks(truth_tracks(study, "take01"), study / "results" / "tracking" / "take01")
    return study


def _show(app, tab, frame: int) -> float:
    start = time.perf_counter()
    tab.show_frame(int(frame))
    tab.stereo.repaint()
    app.processEvents()
    return (time.perf_counter() - start) * 1000


def _drag_frames(n: int, rng, count: int) -> list[int]:
    frames, f = [], int(n // 2)
    while len(frames) < count:
        step = int(rng.integers(1, 7)) * (1 if (len(frames) // 20) % 2 == 0 else -1)
        f = int(np.clip(f + step, 0, n - 1))
        frames.append(f)
    return frames


def _measure(app, tab, quick: bool) -> dict[str, list[float]]:
    from widgets.timeline import MIN_INTERVAL_MS

    n = tab.n_frames
    rng = np.random.default_rng(0)
    out = {"random": []}
    for f in rng.integers(0, n, 30 if quick else 80):
        tab.frames.clear()
        tab.frames.wait_prefetched()
        out["random"].append(_show(app, tab, f))
    tab.frames.clear()
    out["drag"] = []
    for f in _drag_frames(n, rng, 40 if quick else 100):
        out["drag"].append(_show(app, tab, f))
        time.sleep(MIN_INTERVAL_MS / 1000)       # the timeline sends at most one frame per interval
        app.processEvents()
    tab.frames.clear()
    tab.frames.wait_prefetched()
    out["sequential"] = [_show(app, tab, f) for f in range(min(n, 60))]
    out["cached"] = [_show(app, tab, f) for f in np.repeat(np.arange(5), 4)]
    return out


def _opencv_random(app, tab, quick: bool) -> list[float]:
    from pipeline.core.video_frames import StereoFrames

    paths = tab.frames.paths
    tab.frames.close()
    tab.frames = StereoFrames(*paths, n_frames=tab.n_frames, backend="opencv")
    rng = np.random.default_rng(1)
    times = []
    for f in rng.integers(0, tab.n_frames, 15 if quick else 40):
        tab.frames.clear()
        tab.frames.wait_prefetched()
        times.append(_show(app, tab, f))
    return times


def run(quick: bool = False, study: Path | None = None) -> list[Row]:
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtWidgets import QApplication

    from app.study_model import StudyModel
    from app.tabs.context import TabContext
    from app.tabs.review import ReviewTab

    app = QApplication.instance() or QApplication([])
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["FACELAB_CONFIG_DIR"] = tmp
        study = Path(study) if study is not None else _study(Path(tmp))
        model = StudyModel(preferences_file=Path(tmp) / "prefs.toml")
        tab = ReviewTab(TabContext(model, lambda *a, **k: None))
        tab.resize(1400, 900)
        tab.show()
        model.open_study(study)
        app.processEvents()
        backend = tab.frames.backend
        times = _measure(app, tab, quick)
        times["random, OpenCV decoder"] = _opencv_random(app, tab, quick)
        tab.close_take()
    rows = []
    for label, values in times.items():
        name = f"random, {backend} decoder" if label == "random" else label
        for q in (50, 95):
            value = float(np.percentile(values, q))
            rows.append(Row(f"review: show a frame, {name} (p{q})", value, "ms",
                            f"< {TARGET_MS:.0f} ms" if q == 95 else "",
                            value < TARGET_MS if q == 95 else None))
    return rows


if __name__ == "__main__":
    from benchmarks.__main__ import print_table
    print_table(run(quick=True, study=Path(sys.argv[1]) if len(sys.argv) > 1 else None))
