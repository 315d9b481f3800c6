"""Print the demo study's measured results as Markdown tables (for the README).

    .venv/bin/python tools/results_tables.py STUDY

Reads what `facelab demo` wrote: results/evaluation.json (Tables 1 and 2), results/sweep.json
(Figure 9), results/alignment_eval.json, and compares results/tracking with the demo truth.
Every number printed is read from those files or computed from them here.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def _f(value) -> str:
    return "—" if value is None else f"{value:.3f}"


def main() -> int:
    from pipeline.demo.compare import compare_take

    study = Path(sys.argv[1])
    results = study / "results"
    meta = (study / "study.toml").read_text(encoding="utf-8")
    print(f"Measured on the demo lab `{study.name}` ({' '.join(meta.split('[demo]')[-1].split())})\n")

    print("**Capture** (`facelab track`, against the demo truth)\n")
    print("| take | 3-D RMS rig frame (mm) | 3-D RMS head frame (mm) | head rotation RMS (°) | visible samples reported | hidden samples reported valid |")
    print("|---|---|---|---|---|---|")
    for take in sorted(p.name for p in (study / "recordings").iterdir()):
        e = compare_take(study, results / "tracking", take)
        print(f"| {take} | {e.rig_rms_mm:.3f} | {e.head_rms_mm:.3f} | {e.rotation_rms_deg:.3f} | "
              f"{100 * e.valid_fraction:.1f} % | {e.hidden_reported_valid} |")

    align = json.loads((results / "alignment_eval.json").read_text())
    print("\n**Forced alignment** (aligner trained on the study's voices, transcripts through "
          "grapheme-to-phoneme, against the speech engine's phone timings)\n")
    print("| boundaries | within 10 ms | within 20 ms | within 40 ms | median error |")
    print("|---|---|---|---|---|")
    print(f"| {align['n_boundaries']} | {100 * align['within_10ms']:.1f} % | "
          f"{100 * align['within_20ms']:.1f} % | {100 * align['within_40ms']:.1f} % | "
          f"{align['median_abs_ms']:.1f} ms |")

    report = json.loads((results / "evaluation.json").read_text())
    pm = report["pm"]
    print(f"\n**Table 1** (context level {report['context_level']}, top {report['top_n']}, "
          f"{report['n_pcs']} PCs; {report['utterances']['train']} train / "
          f"{report['utterances']['test']} test utterances)\n")
    print("| test condition | PM |")
    print("|---|---|")
    for key, label in (("train_raw", "Training data (raw)"), ("train_smoothed", "Training data (smoothed)"),
                       ("test_raw", "Test data (raw)"), ("test_smoothed", "Test data (smoothed)")):
        print(f"| {label} | {_f(pm[key])} |")
    for name, b in report.get("baselines", {}).items():
        print(f"| baseline {name.replace('_', ' ')}, test (raw / smoothed) | "
              f"{_f(b['test_raw'])} / {_f(b['test_smoothed'])} |")
    for speaker, s in sorted(report.get("speakers", {}).items()):
        print(f"| held-out voice {speaker}, test smoothed | {_f(s['pm_test_smoothed'])} |")

    print("\n**Table 2** (average correlation of face-point trajectories)\n")
    print("| | test raw | train raw | test smoothed | train smoothed |")
    print("|---|---|---|---|---|")
    names = {"lower_lip_y": "Lower lip (y)", "upper_lip_y": "Upper lip (y)",
             "lip_z": "Whole lip (z)", "lip_corners_x": "Lip corners (x)"}
    for key, label in names.items():
        f = report["face_points"][key]
        print(f"| {label} | {_f(f['test_raw'])} | {_f(f['train_raw'])} | "
              f"{_f(f['test_smoothed'])} | {_f(f['train_smoothed'])} |")

    sweep = json.loads((results / "sweep.json").read_text())
    tops = sweep["tops"]
    print("\n**Figure 9** (PM, smoothed, against the number N of most similar context-phones)\n")
    print("| split, context | " + " | ".join(f"N={n}" for n in tops) + " |")
    print("|---" * (len(tops) + 1) + "|")
    for split in ("train_smoothed", "test_smoothed"):
        for c, row in zip(sweep["contexts"], sweep["pm"][split]):
            print(f"| {split.split('_')[0]}, C={c} | " + " | ".join(_f(v) for v in row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
