"""Shared pieces of the benchmarks: a result row and a child-process timer with peak memory."""
from __future__ import annotations

import resource
import subprocess
import sys
import time
from dataclasses import dataclass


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
