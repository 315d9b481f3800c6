"""``facelab evaluate``: Table 1 and Table 2 of the paper, baselines and per-speaker PM (FORMATS.md §9)."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import add_knots_option, progress_bar

_ROWS = (("Training data (raw)", "train_raw"), ("Training data (smoothed)", "train_smoothed"),
         ("Test data (raw)", "test_raw"), ("Test data (smoothed)", "test_smoothed"))
_POINTS = (("Lower lip (y)", "lower_lip_y"), ("Upper lip (y)", "upper_lip_y"),
           ("Whole lip (z)", "lip_z"), ("Lip corners (x)", "lip_corners_x"))


def _cell(value) -> str:
    return "   n/a" if value is None else f"{value:.4f}"


def format_report(report: dict) -> str:
    """The report as the paper's tables (plain text)."""
    lines = [f"Table 1: synthesis performance (PM, eq. 10), context level {report['context_level']}, "
             f"top {report['top_n']}, {report['n_pcs']} PCs; {report['utterances']['train']} train / "
             f"{report['utterances']['test']} test utterances",
             f"  {'Test condition':<28} {'PM':>7}"]
    lines += [f"  {name:<28} {_cell(report['pm'][key]):>7}" for name, key in _ROWS]
    lines += ["", "Table 2: average correlation of face point trajectories",
              f"  {'Average CC':<18} {'raw test':>9} {'raw train':>10} {'sm. test':>9} {'sm. train':>10}"]
    for name, key in _POINTS:
        row = report["face_points"][key]
        lines.append(f"  {name:<18} {_cell(row['test_raw']):>9} {_cell(row['train_raw']):>10} "
                     f"{_cell(row['test_smoothed']):>9} {_cell(row['train_smoothed']):>10}")
    lines += ["", f"RMSE (test, smoothed, speech markers, 3-D): {report['rmse_mm']['test_smoothed']:.3f} mm"]
    baselines = report.get("baselines", {})
    if baselines:
        lines += ["", "Baselines (no audio), test PM:", f"  {'':<16} {'raw':>7} {'smoothed':>9}",
                  f"  {'codebook':<16} {_cell(report['pm']['test_raw']):>7} "
                  f"{_cell(report['pm']['test_smoothed']):>9}"]
        lines += [f"  {name:<16} {_cell(b['test_raw']):>7} {_cell(b['test_smoothed']):>9}"
                  for name, b in baselines.items()]
    if report.get("speakers"):
        lines += ["", "Other speakers (their audio and alignment against their visual truth), test PM smoothed:"]
        lines += [f"  {s:<10} {_cell(v['pm_test_smoothed'])}" for s, v in report["speakers"].items()]
    knots = report.get("smoothing_knots")
    if knots:
        lines += ["", "Smoothing knot spacing m (frames) vs PM of the re-smoothed raw synthesis:",
                  "  m      " + " ".join(f"{m:>7}" for m in knots["knot_factor_m"]),
                  "  test   " + " ".join(f"{_cell(v):>7}" for v in knots["test_smoothed"]),
                  "  train  " + " ".join(f"{_cell(v):>7}" for v in knots["train_smoothed"])]
        if "measured_test" in knots:
            lines.append("  measured test PCs smoothed alike (what smoothing keeps of real motion): "
                         + " ".join(f"{_cell(v):>7}" for v in knots["measured_test"]))
    motion = report.get("face_point_motion")
    if motion:
        lines += ["", "Face point motion (measured test): std, tracking jitter bound, phone-mean CC",
                  f"  {'point':<16} {'std mm':>7} {'jitter mm':>10} {'phone-mean CC':>14}"]
        lines += [f"  {name:<16} {_cell(m.get('std_mm')):>7} {_cell(m.get('jitter_mm')):>10} "
                  f"{_cell(m.get('phone_mean_test_smoothed')):>14}" for name, m in motion.items()]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pipeline.codebook.model import load_model  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.codebook.params import (
        CodebookParams,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.evaluation.report import (
        evaluate_corpus,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.formats.evaluation import (
        write_evaluation,  # deferred: CLI start-up, facelab --help loads no stage
    )

    model = None if args.model is None else load_model(args.model)
    base = CodebookParams(n_pcs=args.pcs, speakers=args.speakers) if model is None else model.settings
    params = base.override(context=args.context, top_n=args.top, knot_factor_m=args.knots)
    with progress_bar("evaluating") as progress:
        report = evaluate_corpus(args.corpus, model=model, params=params, progress=progress)
    write_evaluation(report, args.json)
    print(format_report(report))
    print(f"written to {Path(args.json).resolve()}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="evaluate codebook synthesis on a corpus (Tables 1 and 2)",
                       description="Synthesize every train and test utterance of the audio-visual "
                                   "speaker from its audio and alignment, compare with its measured "
                                   "trajectories (PM, eq. 10; face points; RMSE), compare with "
                                   "per-phone and triphone mean baselines and with other speakers' "
                                   "visual truth, and write the FORMATS.md §9 report. Trains on the "
                                   "corpus's train split when no model is given.")
    p.add_argument("corpus", type=Path, metavar="CORPUS", help="corpus folder")
    p.add_argument("--model", type=Path, default=None, metavar="MODEL", help="a trained model file")
    p.add_argument("--context", type=int, default=3, help="context level C (default 3)")
    p.add_argument("--top", type=int, default=6, help="top N most similar context-phones (default 6)")
    p.add_argument("--pcs", type=int, default=20, help="PCs kept when training here (default 20)")
    add_knots_option(p)
    p.add_argument("--speakers", choices=("all", "av"), default="all",
                   help="codebook speakers when training here (default all)")
    p.add_argument("--json", type=Path, required=True, metavar="REPORT.json", help="report to write")
    p.set_defaults(func=run)
