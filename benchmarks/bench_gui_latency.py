"""Event-loop latency of the window while training runs (the Training tab issue: under 100 ms
throughout).

Runs the Training tab's job (alignment excluded: the corpus has its TextGrids) on a worker
thread with a real :class:`app.jobs.JobRunner`, while a 10 ms ``QTimer`` on the GUI thread
records when it fires; latency is each gap minus the 10 ms period. The corpus is a synthetic one
(``tests.fixtures.av_corpus.make_corpus``, 12 utterances × 3 voices) with ``--quick``; otherwise the aligned
corpus of the demo study at ``$FACELAB_BENCH_STUDY`` (default .bench/demo60: 60 sentences, 4 voices)
when there is one, else a synthetic 40 × 4. Trained in a fresh Python on the ``offscreen`` Qt
platform; the model goes to a temporary study.
"""
from __future__ import annotations

import json

from benchmarks import common
from benchmarks.common import Row

TARGET_MS = 100.0

_CHILD = r"""
import json, os, sys, tempfile, time
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
from pathlib import Path
import numpy as np
from PySide6.QtCore import QElapsedTimer, QTimer
from PySide6.QtWidgets import QApplication
app = QApplication(sys.argv)
from app.jobs import JobRunner
from app.study_model import StudyModel
from app.tabs.context import TabContext
from app.tabs.training import TrainingTab
from pipeline.study.summary import create_study
from tests.fixtures.av_corpus import make_corpus

root = Path(tempfile.mkdtemp(prefix="bench-gui-latency-"))
create_study(root / "study", "latency")
corpus = Path(CORPUS) if CORPUS else make_corpus(root / "study" / "corpus", n_utts=N_UTTS,
                                                 n_speakers=N_SPK, seed=1)
model = StudyModel(preferences_file=root / "preferences.toml")
runners = []
def run_job(fn, *args, title, on_success=None, **kwargs):
    runner = JobRunner()
    if on_success is not None:
        runner.succeeded.connect(on_success)
    runners.append(runner)
    runner.start(fn, *args, title=title, **kwargs)
    return runner
tab = TrainingTab(TabContext(model, run_job))
tab.resize(1400, 860)
tab.show()
model.open_study(root / "study")
tab.set_corpus(corpus)
end = time.perf_counter() + 0.5          # the window is up and painted before Train is pressed
while time.perf_counter() < end:
    app.processEvents()
    time.sleep(0.01)
clock = QElapsedTimer()
stamps = []
timer = QTimer()
timer.setInterval(10)
timer.timeout.connect(lambda: stamps.append(clock.nsecsElapsed() / 1e6))
clock.start()
timer.start()
t0 = time.perf_counter()
tab.train()
runner = tab.runner
runner.finished.connect(app.quit)
app.exec()
train_s = time.perf_counter() - t0
timer.stop()
gaps = np.diff(np.asarray(stamps)) - 10.0
print(json.dumps({"max_ms": float(gaps.max()), "p99_ms": float(np.percentile(gaps, 99)),
                  "ticks": int(gaps.size), "train_s": train_s, "outcome": tab.outcome(),
                  "entries": tab.trained.codebook.n_entries if tab.trained is not None else 0}))
"""


def _demo_corpus() -> str:
    corpus = common.bench_study() / "corpus"
    if (corpus / "corpus.toml").is_file() and any(corpus.glob("*/u001.TextGrid")):
        return str(corpus)
    return ""


def run(quick: bool) -> list[Row]:
    n_utts, n_spk = (12, 3) if quick else (40, 4)
    corpus = "" if quick else _demo_corpus()
    code = (_CHILD.replace("N_UTTS", str(n_utts)).replace("N_SPK", str(n_spk))
            .replace("CORPUS", repr(corpus)))
    common.run_child(code)
    result = json.loads(common.LAST_STDOUT.strip().splitlines()[-1])
    if result["outcome"] != "done":
        raise RuntimeError(f"training in the latency benchmark ended: {result['outcome']}")
    what = f"demo corpus {corpus}" if corpus else f"synthetic {n_utts} utt × {n_spk} voices"
    return [Row(f"GUI latency while training: training time ({what})", result["train_s"], "s"),
            Row("GUI latency while training: codebook entries", result["entries"], "entries"),
            Row("GUI latency while training: max", result["max_ms"], "ms", f"< {TARGET_MS:.0f}",
                result["max_ms"] < TARGET_MS),
            Row("GUI latency while training: 99th percentile", result["p99_ms"], "ms",
                f"< {TARGET_MS:.0f}", result["p99_ms"] < TARGET_MS),
            Row("GUI latency while training: timer ticks measured", result["ticks"], "ticks")]
