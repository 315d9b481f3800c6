"""Shared pieces of the benchmarks: a result row and a child-process timer with peak memory."""
from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: The demo studies the benchmarks measure on, when they exist (``make bench-studies`` builds
#: them): a 60-sentence study and the paper-sized one (200 sentences, 150 train / 50 test).
#: ``$FACELAB_BENCH_STUDY`` and ``$FACELAB_BENCH_PAPER`` point elsewhere. Without them each
#: benchmark falls back to a small study or corpus it builds, and says so in its rows.
_ROOT = Path(__file__).resolve().parent.parent
STUDY_COMMAND = "facelab demo --out .bench/demo60 --utterances 60 --voices 3 --seed 8"
PAPER_COMMAND = "facelab demo --out .bench/paper200 --utterances 200 --voices 3 --seed 8"


def bench_study() -> Path:
    """The 60-sentence demo study (``$FACELAB_BENCH_STUDY``, default ``.bench/demo60``)."""
    return Path(os.environ.get("FACELAB_BENCH_STUDY", _ROOT / ".bench" / "demo60"))


def paper_study() -> Path:
    """The paper-sized demo study (``$FACELAB_BENCH_PAPER``, default ``.bench/paper200``)."""
    return Path(os.environ.get("FACELAB_BENCH_PAPER", _ROOT / ".bench" / "paper200"))


LAST_STDOUT = ""


@dataclass
class Row:
    name: str
    value: float
    unit: str
    target: str = ""
    ok: bool | None = None


def run_child(code: str) -> tuple[float, float]:
    """Run ``code`` in a fresh Python; return (wall seconds, peak resident memory in MiB).

    What the child printed last on stdout is kept in :data:`LAST_STDOUT`.

    The peak is the largest resident set of the child and of any process it started
    (ru_maxrss of RUSAGE_CHILDREN is the maximum over the waited-for descendants).
    """
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed:\n{proc.stderr[-2000:]}")
    global LAST_STDOUT
    LAST_STDOUT = proc.stdout
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return wall, peak_kib / 1024.0
