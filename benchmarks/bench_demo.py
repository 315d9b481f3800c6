"""Time and peak memory to build the demo lab: the default size and the paper-sized study."""
from __future__ import annotations

import tempfile

from benchmarks.common import Row, run_child

CASES = (("default demo (40 utt., 4 voices)", 40, 4, 120.0),
         ("paper-sized demo (200 utt., 16 voices)", 200, 16, None))


def run(quick: bool = False) -> list[Row]:
    rows = []
    for label, utterances, voices, target_s in CASES[:1] if quick else CASES:
        with tempfile.TemporaryDirectory() as tmp:
            code = ("from pipeline.demo.build import build_demo; "
                    f"build_demo({tmp + '/study'!r}, utterances={utterances}, voices={voices}, seed=7)")
            wall, peak = run_child(code)
        rows.append(Row(f"{label}: build time", wall, "s",
                        f"<= {target_s:.0f} s" if target_s else "",
                        None if target_s is None else wall <= target_s))
        rows.append(Row(f"{label}: peak memory (largest process)", peak, "MiB"))
    return rows
