"""Review tab scrubbing: decode and draw one frame pair at random, sequential and cached frames.

Target (the review issue): each frame shown (decode and draw) within 50 ms on this machine.
Uses a small demo study built into a temporary folder (tracks = the demo's true 2-D points).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import Row

TARGET_MS = 50.0


def _study(folder: Path) -> Path:
    from pipeline.demo.build import build_demo
    from pipeline.track_store import write_tracks
    from tests.test_corrections import truth_tracks

    study = folder / "study"
    build_demo(study, utterances=3, voices=0, seed=5)
    write_tracks(truth_tracks(study, "take01"), study / "results" / "tracking" / "take01")
    return study


def run(quick: bool = False) -> list[Row]:
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtWidgets import QApplication

    from app.study_model import StudyModel
    from app.tabs import TabContext
    from app.tabs.review import ReviewTab

    app = QApplication.instance() or QApplication([])
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["FACELAB_CONFIG_DIR"] = tmp
        study = _study(Path(tmp))
        model = StudyModel(preferences_file=Path(tmp) / "prefs.toml")
        tab = ReviewTab(TabContext(model, lambda *a, **k: None))
        tab.resize(1400, 900)
        tab.show()
        model.open_study(study)
        app.processEvents()
        n = tab.n_frames
        rng = np.random.default_rng(0)
        rows = []
        for label, frames in (("random", rng.integers(0, n, 30 if quick else 80)),
                              ("sequential", np.arange(min(n, 60))),
                              ("cached", np.repeat(np.arange(5), 4))):
            tab.frames.cache.clear() if label != "cached" else None
            times = []
            for f in frames:
                start = time.perf_counter()
                tab.show_frame(int(f))
                tab.stereo.repaint()
                app.processEvents()
                times.append((time.perf_counter() - start) * 1000)
            p95 = float(np.percentile(times, 95))
            rows.append(Row(f"review: show a frame, {label} access (p95)", p95, "ms",
                            f"< {TARGET_MS:.0f} ms", p95 < TARGET_MS))
        tab.close_take()
    return rows


if __name__ == "__main__":
    from benchmarks.__main__ import print_table
    print_table(run(quick=True))
