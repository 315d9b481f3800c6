"""``facelab sweep``: the paper's Figure 9, PM against the number of top context-phones per context level."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import add_knots_option, progress_bar


def parse_levels(text: str) -> tuple[int, ...]:
    """``"1..12"`` → 1 … 12; ``"1,2,6"`` → (1, 2, 6); ``"0,2..4"`` → (0, 2, 3, 4)."""
    values: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if ".." in part:
                low, high = (int(x) for x in part.split(".."))
                if high < low:
                    raise ValueError
                values.extend(range(low, high + 1))
            else:
                values.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list like 1..12 or 1,2,6") from None
    return tuple(dict.fromkeys(values))


def format_sweep(report: dict) -> str:
    """The sweep as one table per split: rows C, columns N."""
    lines = []
    for split in ("train_raw", "train_smoothed", "test_raw", "test_smoothed"):
        lines += [f"PM {split.replace('_', ' ')}", "  C \\ N " + " ".join(f"{n:>6}" for n in report["tops"])]
        for c, row in zip(report["contexts"], report["pm"][split]):
            lines.append(f"  {c:<6} " + " ".join("   n/a" if v is None else f"{v:6.3f}" for v in row))
        lines.append("")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pipeline.codebook.model import load_model  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.codebook.params import (
        CodebookParams,  # deferred: CLI start-up, facelab --help loads no stage
    )
    from pipeline.evaluation.sweep import (  # deferred: CLI start-up, facelab --help loads no stage
        best_top,
        sweep,
        write_sweep,
    )

    model = None if args.model is None else load_model(args.model)
    base = CodebookParams(speakers=args.speakers) if model is None else model.settings
    params = base.override(knot_factor_m=args.knots)
    with progress_bar("sweep") as progress:
        report = sweep(args.corpus, contexts=args.context, tops=args.top, model=model,
                       params=params, progress=progress)
    write_sweep(report, args.json)
    print(format_sweep(report))
    for c, n, pm in best_top(report):
        print(f"context {c}: best test PM (smoothed) {pm if pm is None else round(pm, 4)} at N = {n}")
    print(f"written to {Path(args.json).resolve()}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("sweep", help="PM against top N for each context level (Figure 9)",
                       description="Train on the corpus's train split (or use --model) and synthesize "
                                   "every train and test utterance for each context level and N; "
                                   "writes facelab-sweep/1 JSON.")
    p.add_argument("corpus", type=Path, metavar="CORPUS", help="corpus folder")
    p.add_argument("--context", type=parse_levels, default=(0, 1, 2, 3, 4),
                   help="context levels, e.g. 0,1,2,3,4 or 0..4 (default)")
    p.add_argument("--top", type=parse_levels, default=tuple(range(1, 13)),
                   help="numbers of top context-phones, e.g. 1..12 (default) or 1,2,6")
    p.add_argument("--model", type=Path, default=None, metavar="MODEL", help="a trained model file")
    add_knots_option(p)
    p.add_argument("--speakers", choices=("all", "av"), default="all",
                   help="codebook speakers when training here (default all)")
    p.add_argument("--json", type=Path, required=True, metavar="SWEEP.json", help="report to write")
    p.set_defaults(func=run)
