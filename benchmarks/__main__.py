"""Run facelab's benchmarks and print a table of measured figures.

    python -m benchmarks [--only NAME ...] [--quick] [--json OUT.json]

Each benchmark module in this folder exposes ``run(quick: bool) -> list[Row]``; rows are printed
as a table with the target each issue sets. Timings are wall-clock on this machine.
"""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
from pathlib import Path

from benchmarks.common import Row

BENCHMARKS = ("bench_demo", "bench_render", "bench_calibration", "bench_tracking", "bench_reference",
              "bench_heldout", "bench_capture", "bench_speech_features", "bench_alignment", "bench_review",
              "bench_evaluation", "bench_codebook", "bench_gui_latency", "bench_live", "bench_face", "bench_codec")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    parser.add_argument("--only", nargs="*", default=None, help="benchmark modules to run")
    parser.add_argument("--quick", action="store_true", help="skip the paper-sized cases")
    parser.add_argument("--json", type=Path, default=Path(".bench/results.json"))
    args = parser.parse_args(argv)
    rows: list[Row] = []
    for name in args.only or BENCHMARKS:
        module = importlib.import_module(f"benchmarks.{name}")
        started = time.perf_counter()
        print(f"running {name} ...", file=sys.stderr, flush=True)
        rows.extend(module.run(quick=args.quick))
        print(f"  {name} took {time.perf_counter() - started:.1f} s", file=sys.stderr)
    print_table(rows)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"machine": platform.platform(), "python": sys.version.split()[0],
                                     "rows": [r.__dict__ for r in rows]}, indent=2))
    return 0


def print_table(rows) -> None:
    headers = ("benchmark", "measured", "unit", "target", "ok")
    cells = [(r.name, f"{r.value:.4g}", r.unit, r.target or "", "" if r.ok is None else
              ("yes" if r.ok else "NO")) for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    line = " | ".join(h.ljust(w) for h, w in zip(headers, widths))
    print(line)
    print("-+-".join("-" * w for w in widths))
    for c in cells:
        print(" | ".join(v.ljust(w) for v, w in zip(c, widths)))


if __name__ == "__main__":
    sys.exit(main())
