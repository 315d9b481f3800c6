"""``facelab demo``: build the demo lab study."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from app.commands import progress_bar


def build_demo_study(out: str | Path, **options: Any) -> Path:
    """Build the demo lab study in ``out`` (the GUI's File ▸ Build demo lab calls this): the one
    way from the product into :mod:`pipeline.demo`, which no product package imports."""
    from pipeline.demo import build  # deferred: CLI start-up, facelab --help loads no stage

    return build.build_demo(out, **options)


def run(args: argparse.Namespace) -> int:
    from pipeline.demo.build import build_demo, describe_demo  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.study.layout import StudyLayout  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.study.workflow import run_all_stages  # deferred: CLI start-up, facelab --help loads no stage

    with progress_bar("demo lab") as progress:
        study = build_demo(args.out, utterances=args.utterances, voices=args.voices,
                           seed=args.seed, rig=args.rig, lab=args.lab, markers=args.markers,
                           progress=progress,
                           overwrite=args.force)
    if not args.no_stages:
        layout = StudyLayout(study)
        with progress_bar("pipeline") as progress:
            result = run_all_stages(study, progress=progress)
        missing = sum(t.missing_fraction for t in result.tracking) / len(result.tracking)
        print(f"Tracked {len(result.tracking)} takes into {layout.tracking_dir} "
              f"({100 * missing:.1f} % of samples missing); corpus in {result.corpus}")
        a = result.alignment
        print(f"Aligned {a.n_aligned} of {a.n_utterances} utterances with an HMM aligner trained "
              f"on the study's voices ({len(a.skipped)} skipped)")
        if result.alignment_eval is not None:
            e = result.alignment_eval
            n_cal = len(a.calibration.utterances) if a.calibration is not None else 0
            print(f"  against the truth: {100 * e.within_20ms:.1f} % of phone boundaries within "
                  f"20 ms, median error {e.median_abs_ms:.1f} ms ({e.n_files} utterances; "
                  f"boundaries calibrated on the truth of {n_cal} others)")
        if result.evaluation is not None:
            pm = result.evaluation["pm"]
            base = result.evaluation["baselines"]["phone_mean"]
            print(f"Codebook (context {result.evaluation['context_level']}, top "
                  f"{result.evaluation['top_n']}): PM train {pm['train_smoothed']:.3f}, test "
                  f"{pm['test_smoothed']:.3f} smoothed; per-phone baseline "
                  f"{base['test_smoothed']:.3f}; {layout.evaluation_report}, "
                  f"Figure 9 in {layout.sweep_report}")
        if result.video is not None:
            print(f"MPEG-4: {len(result.fap_files)} .fap files in {layout.fap_dir}; "
                  f"Mike speaking a test sentence: {result.video}")
    print(describe_demo(study))
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="build the demo lab: recordings with known ground truth",
                       description="Build a demo study (stereo video, audio, calibration board "
                                   "views, audio-only voices and ground truth) from a seed.")
    p.add_argument("--out", type=Path, default=Path("demo-study"), help="study folder to write")
    p.add_argument("--utterances", type=int, default=40, help="sentences read (default 40)")
    p.add_argument("--voices", type=int, default=4, help="audio-only voices (default 4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--lab", type=Path, default=None, metavar="LAB.toml",
                   help="lab configuration: rig, marker layout, head motion, occluders, light, "
                        "stickers, voices (docs/demo-lab.md, 'Lab configurations')")
    p.add_argument("--rig", default=None, metavar="PRESET",
                   help="stereo rig, replacing the lab file's: bumblebee (the paper's parallel "
                        "120 mm camera, default), converging (a toed-in 200 mm pair), wide "
                        "(1280x720, 250 mm) or random (drawn from the lab file's ranges)")
    p.add_argument("--markers", default=None, metavar="LAYOUT",
                   help="marker layout, replacing the lab file's: shipped (default), "
                        "paper-minimal (the paper's 15 FAP markers + 4 rigid) or a markers.toml")
    p.add_argument("--force", action="store_true", help="replace an existing demo study")
    p.add_argument("--no-stages", action="store_true",
                   help="only build the study; don't run the pipeline's stages on it")
    p.set_defaults(func=run)
