"""``facelab import-textgrid``: Praat / MFA TextGrids → tr29 TextGrids (FORMATS.md §5)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.commands import progress_bar


def run(args: argparse.Namespace) -> int:
    from pipeline.speech.textgrid_import import (
        import_textgrids,
    )  # deferred: CLI start-up, facelab --help loads no stage

    with progress_bar("import") as progress:
        summary = import_textgrids(args.src, args.out, mapping=args.mapping,
                                   phones_tier=args.tier, progress=progress)
    print(f"{len(summary.written)} TextGrid(s) written to {Path(args.out).resolve()}")
    if summary.failed:
        print(f"{len(summary.failed)} file(s) refused:", file=sys.stderr)
        for path, message in summary.failed:
            print(f"  {path}: {message}" if str(path) not in message else f"  {message}",
                  file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    p = sub.add_parser("import-textgrid",
                       help="import phone alignments from Praat or the Montreal Forced Aligner",
                       description="Read every *.TextGrid under SRC_DIR (Praat long or short "
                                   "text format, UTF-8 or UTF-16; MFA output with 'phones' or "
                                   "'<speaker> - phones' tiers), map its phone labels to tr29, "
                                   "fill gaps, merge silences (sil at the ends, sp inside) and "
                                   "write the same tree of tr29 TextGrids under --out. A file "
                                   "that fails is listed at the end; the others are written.")
    p.add_argument("src", type=Path, metavar="SRC_DIR", help="folder of TextGrids (searched "
                   "recursively)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--mapping", default=None, metavar="FILE",
                   help="label mapping, TSV 'phone<TAB>tr29 label(s)' (default: tr29 labels "
                        "as they are, else resources/mfa_tr_to_tr29.tsv); 'tr29' for files "
                        "already labelled in tr29")
    p.add_argument("--tier", default=None, metavar="NAME",
                   help="name of the phones tier (default: 'phones' or '<speaker> - phones')")
    p.set_defaults(func=run)
