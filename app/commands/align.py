"""``facelab align`` and ``facelab align-eval``: HMM forced alignment of a corpus and its accuracy."""
from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import progress_bar


def run_align(args: argparse.Namespace) -> int:
    from pipeline.speech.alignment import align_corpus  # deferred: CLI start-up, facelab --help loads no stage

    with progress_bar("aligning") as progress:
        summary = align_corpus(args.corpus, args.out, model=args.model, train=args.train,
                               save_model=args.save_model, phones_dir=args.phones_from,
                               calibrate_from=args.calibrate, progress=progress)
    how = "trained on the corpus" if summary.trained else f"model {args.model}"
    print(f"aligned {summary.n_aligned} of {summary.n_utterances} utterances "
          f"({summary.audio_s:.0f} s of audio; {how})")
    if summary.trained:
        print(f"training took {summary.train_s:.1f} s")
    speed = summary.audio_s / summary.align_s if summary.align_s > 0 else float("inf")
    print(f"alignment took {summary.align_s:.1f} s ({speed:.0f}x real time)")
    if summary.calibration is not None:
        print(calibration_report(summary.calibration))
    if summary.model_path is not None:
        print(f"model saved to {summary.model_path} (+ {summary.model_path.with_suffix('.npz').name})")
    for note in summary.notes:
        print(f"warning: {note}")
    if summary.skipped:
        print(f"skipped {len(summary.skipped)} utterance(s):")
        for s in summary.skipped:
            print(f"  {s.speaker}/{s.uid}: {s.message}")
    print(f"TextGrids written to {Path(args.out).resolve()}")
    return 0


def calibration_report(calibration, top: int = 6) -> str:
    """A few lines on a learned boundary calibration: its size and its largest class offsets."""
    from pipeline.speech.boundary_calibration import MANNER  # deferred: CLI start-up, facelab --help loads no stage

    classes = set(MANNER.values())

    def general(key: str) -> bool:               # "NAS>V", "START sil>STOP": classes both sides
        return all(side in classes for side in key.split(" ")[-1].split(">"))

    biggest = sorted(((k, v) for k, v in calibration.offsets.items() if general(k)),
                     key=lambda kv: -abs(kv[1]))[:top]
    lines = [f"boundary calibration learned from {len(calibration.utterances)} labelled "
             f"utterance(s), {calibration.n_boundaries} boundaries, {len(calibration.offsets)} keys"]
    if biggest:
        lines.append("  largest class offsets (aligner - labels): " +
                     ", ".join(f"{k} {1000 * v:+.0f} ms" for k, v in biggest))
    return "\n".join(lines)


def run_eval(args: argparse.Namespace) -> int:
    from pipeline.speech.alignment_eval import (
        evaluate_alignments,
    )  # deferred: CLI start-up, facelab --help loads no stage

    exclude = ()
    if args.exclude_calibrated is not None:
        from pipeline.speech.boundary_calibration import (
            BoundaryCalibration,
        )  # deferred: CLI start-up, facelab --help loads no stage
        from pipeline.speech.hmm import load_hmm  # deferred: CLI start-up, facelab --help loads no stage
        exclude = BoundaryCalibration.from_json(load_hmm(args.exclude_calibrated).calibration).utterances
        print(f"leaving out the {len(exclude)} utterance(s) the calibration was learned from")
    print(evaluate_alignments(args.truth, args.out, exclude=exclude).table())
    return 0


def register(sub) -> None:
    p = sub.add_parser("align", help="force-align a corpus with HMM phone models (TextGrids)",
                       description="Align every utterance of every speaker of a corpus folder with "
                                   "tr29 phone HMMs (3-state phones, sil, tied sp; up to 6 Gaussians "
                                   "a state) and write OUT/SPEAKER/UID.TextGrid with 'phones' and "
                                   "'words' tiers. Without --model the models are trained on the "
                                   "corpus itself (flat start, embedded Baum-Welch, mixture splitting).")
    p.add_argument("corpus", type=Path, metavar="CORPUS", help="corpus folder (corpus.toml)")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--model", type=Path, metavar="M", help="trained model file (M.json + M.npz)")
    source.add_argument("--train", action="store_true",
                        help="train models on the corpus first (the default without --model)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--save-model", type=Path, metavar="M", help="save the trained models here")
    p.add_argument("--phones-from", type=Path, metavar="DIR",
                   help="take phone sequences from DIR/SPEAKER/UID.TextGrid instead of the "
                        "transcripts (grapheme-to-phoneme)")
    p.add_argument("--calibrate", type=Path, metavar="DIR",
                   help="labelled TextGrids (DIR/SPEAKER/UID.TextGrid, e.g. hand-corrected in "
                        "Praat) for some utterances: learn the offsets between the aligner's "
                        "boundaries and these labels per kind of boundary, store them in the "
                        "model and correct every alignment with them")
    p.set_defaults(func=run_align)
    e = sub.add_parser("align-eval", help="phone boundary accuracy of alignments against the truth",
                       description="Match the phone label sequences of TRUTH_DIR/**/X.TextGrid and "
                                   "OUT_DIR/**/X.TextGrid and report the share of boundaries within "
                                   "10, 20 and 40 ms and the median absolute boundary error.")
    e.add_argument("truth", type=Path, metavar="TRUTH_DIR", help="reference TextGrids")
    e.add_argument("out", type=Path, metavar="OUT_DIR", help="TextGrids to evaluate (same layout)")
    e.add_argument("--exclude-calibrated", type=Path, metavar="M",
                   help="leave out the utterances model M's boundary calibration was learned from "
                        "(a held-out evaluation)")
    e.set_defaults(func=run_eval)
