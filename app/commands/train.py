"""``facelab train``: a corpus → the codebook model (PCA, context-phone codebook, similarity)."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from app.commands import add_knots_option, progress_bar


def run(args: argparse.Namespace) -> int:
    from pipeline.codebook.model import (  # deferred: CLI start-up, facelab --help loads no stage
        save_model,
        train_model,
    )
    from pipeline.codebook.params import (
        CodebookParams,  # deferred: CLI start-up, facelab --help loads no stage
    )

    params = CodebookParams(context=args.context, top_n=args.top, n_pcs=args.pcs,
                            speakers=args.speakers).override(knot_factor_m=args.knots)
    started = time.perf_counter()
    with progress_bar("training") as progress:
        model = train_model(args.corpus, params=params, progress=progress)
    took = time.perf_counter() - started
    path = save_model(model, args.out)
    pca, cb = model.pca, model.codebook
    shown = sorted({min(5, pca.n_components), pca.n_components})
    explained = ", ".join(f"{k} PCs {100 * pca.cumulative_explained(k):.1f} %" for k in shown)
    print(f"explained variance: {explained} (of {pca.components.shape[1]} dimensions)")
    print(f"codebook: {cb.n_entries} entries from {len(model.record.utterances)} utterances, "
          f"{cb.n_context_phones(params.context)} distinct context-phones at context level "
          f"{params.context}, {cb.audio_lsf.shape[0]} acoustic vectors")
    counts = cb.vectors_per_speaker()
    print(f"speakers ({len(cb.speakers)}): " + ", ".join(f"{s} {counts[s]}" for s in cb.speakers))
    for note in model.record.notes:
        print(f"warning: {note}")
    print(f"trained in {took:.1f} s; model written to {path} (+ {path.with_suffix('.npz').name})")
    return 0


def register(sub) -> None:
    p = sub.add_parser("train", help="train the speech-to-face codebook model on a corpus",
                       description="PCA of the audio-visual speaker's marker displacements, the "
                                   "context-phone codebook (LSF and PC vectors at 5 locations per "
                                   "phone, other speakers' audio added to the same entries) and the "
                                   "visual phoneme similarity matrix; written as MODEL.json + MODEL.npz.")
    p.add_argument("corpus", type=Path, metavar="CORPUS", help="corpus folder (corpus.toml), aligned")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL", help="model file to write")
    p.add_argument("--context", type=int, default=3, help="context level C, 0–4 (default 3)")
    p.add_argument("--top", type=int, default=6, help="top N context-phones (default 6)")
    p.add_argument("--pcs", type=int, default=20, help="principal components kept (default 20)")
    add_knots_option(p)
    p.add_argument("--speakers", choices=("all", "av"), default="all",
                   help="all: multi-speaker codebook (default); av: the audio-visual speaker only")
    p.set_defaults(func=run)
