"""The held-out configuration suite (issue #15): facelab on labs it was never tuned on.

Every configuration of :data:`HELD_OUT` is a demo lab (pipeline/demo/lab_config.py) with a seed
named here as never to be used for tuning: no parameter of facelab may be chosen by looking at
these studies (tune on other seeds; the tracking work used seeds 100–199). Together they cover
every rig preset (bumblebee, converging, wide, random), both shipped layouts, head turns up to
±25° yaw, ±15° pitch and ±10° roll, a pen, a hand and a microphone in front of the face, light
changes, motion blur and varied stickers.

For each configuration the suite builds the study (``UTTERANCES`` sentences, ``VOICES``
audio-only voices), then measures

- tracking, facelab against the plain reference tracker (benchmarks/reference_tracker.py) on the
  same takes, both from the true frame-0 labels (:func:`benchmarks.bench_reference.measure`):
  2-D RMS error, 3-D RMS error in the rig and the head frame, the share of truth-visible
  samples reported valid, samples more than 3 mm off reported valid, occluded samples reported
  valid;
- the codebook, on the study's own pipeline run as a user runs it (automatic labelling,
  tracking, corpus, alignment, training, evaluation: pipeline/study/workflow.py): test PM
  smoothed against the per-phone baseline on the same split.

It prints every figure per configuration, then the median and the worst configuration of each,
with issue #15's targets. ``--quick`` runs the first three configurations with fewer sentences
and 10 sentences
(a smoke run: its figures are not the suite's). Alignment on held-out voices is
:mod:`benchmarks.bench_alignment`'s.

    python -m benchmarks.bench_heldout [--quick] [--only NAME ...] [--keep DIR]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.bench_reference import measure as measure_tracking
from benchmarks.common import Row
from pipeline.core.errors import FacelabError
from pipeline.demo.lab_config import HeadConfig, ImagingConfig, LabConfig, OccluderEvent
from pipeline.demo.render import StickerVariation

UTTERANCES = 15          # three takes of five sentences
VOICES = 1


@dataclass(frozen=True)
class HeldOut:
    """One held-out lab: its ``name``, its ``seed`` (never to be used for tuning) and the lab."""
    name: str
    seed: int
    lab: LabConfig


_TURNS = HeadConfig(turn_deg=(25.0, 15.0, 10.0), turns_per_take=2)
_OCCLUDERS = (OccluderEvent("hand", take=1, at_s=3.0, duration_s=1.5),
              OccluderEvent("microphone", take=2, at_s=2.0, duration_s=2.0),
              OccluderEvent("pen", take=2))
_LIGHT = ImagingConfig(changes_per_take=2, depth=0.3, exposure_ms=12.0)
_STICKERS = StickerVariation(radius_mm=(2.2, 4.0), hue=(0.2, 0.8), value=(0.6, 0.95),
                             saturation_scale=(0.7, 1.0))

#: The held-out configurations. Their seeds (9001–9010) are used for nothing else: not for
#: tuning, not in tests, not in the demo.
HELD_OUT = (
    HeldOut("bumblebee", 9001, LabConfig(rig="bumblebee")),
    HeldOut("bumblebee-turns", 9002, LabConfig(rig="bumblebee", head=_TURNS)),
    HeldOut("bumblebee-occluders-light", 9003,
            LabConfig(rig="bumblebee", occluders=_OCCLUDERS, imaging=_LIGHT)),
    HeldOut("bumblebee-paper-minimal-stickers", 9004,
            LabConfig(rig="bumblebee", markers="paper-minimal", stickers=_STICKERS)),
    HeldOut("converging", 9005, LabConfig(rig="converging")),
    HeldOut("converging-turns-occluders", 9006,
            LabConfig(rig="converging", head=_TURNS, occluders=_OCCLUDERS)),
    HeldOut("wide-stickers-light", 9007, LabConfig(rig="wide", stickers=_STICKERS, imaging=_LIGHT)),
    HeldOut("random-turns", 9008, LabConfig(rig="random", head=_TURNS, voices="wide")),
    HeldOut("random-paper-minimal-occluders", 9009,
            LabConfig(rig="random", markers="paper-minimal", occluders=_OCCLUDERS,
                      imaging=ImagingConfig(exposure_ms=8.0), voices="wide")),
    HeldOut("random-everything", 9010,
            LabConfig(rig="random", head=_TURNS, occluders=_OCCLUDERS, imaging=_LIGHT,
                      stickers=_STICKERS, voices="wide")),
)

def higher_is_better(name: str) -> bool:
    """Shares of samples reported, PM and boundaries within 20 ms: higher is better; errors,
    counts of wrong samples and missing shares: lower is better."""
    return any(key in name for key in ("samples reported (share)", " PM ", "PM margin",
                                        "within 20 ms", "runs to the evaluation"))


def codebook_figures(study: Path) -> dict[str, float]:
    """Run the user's pipeline on ``study`` up to the evaluation; test PM and its baseline."""
    from pipeline.study.layout import StudyLayout  # deferred: the pipeline, only for this part
    from pipeline.study.workflow import add_visual_truth, align_study, codebook_study  # deferred: as above
    from pipeline.tracking.corpus_builder import build_corpus  # deferred: as above
    from pipeline.tracking.take_tracking import track_takes  # deferred: as above

    layout = StudyLayout(study)
    takes = layout.recordings()
    tracking = track_takes(takes, layout.tracking_dir)
    audio_only = [layout.audio_only_dir] if layout.audio_only_dir.is_dir() else []
    corpus = build_corpus(takes, layout.corpus_dir, tracks_dir=layout.tracking_dir, overwrite=True,
                          audio_only=audio_only)
    add_visual_truth(study, corpus)
    _, align_eval = align_study(study, corpus)
    report, _ = codebook_study(study, corpus)
    pm = report["pm"]["test_smoothed"]
    base = report["baselines"]["phone_mean"]["test_smoothed"]
    out = {"codebook: test PM smoothed": pm,
           "codebook: PM margin over the per-phone baseline": pm - base,
           "pipeline: samples missing after automatic labelling (share)":
               float(np.mean([t.missing_fraction for t in tracking]))}
    if align_eval is not None:
        out["alignment: boundaries within 20 ms, calibrated (share)"] = align_eval.within_20ms
    return out


def measure_config(config: HeldOut, root: Path, *, utterances: int, voices: int) -> dict[str, float]:
    """Build the configuration's study under ``root`` and measure every figure on it."""
    from pipeline.demo.build import build_demo  # deferred: only the suite builds studies
    from pipeline.demo.lab_config import lab_config_toml  # deferred: as above

    study = root / config.name
    built = study / "truth" / "lab.toml"
    same = (built.is_file() and built.read_text(encoding="utf-8") == lab_config_toml(config.lab)
            and f"seed = {config.seed}\n" in (study / "study.toml").read_text(encoding="utf-8")
            and f"utterances = {utterances}\n" in (study / "study.toml").read_text(encoding="utf-8"))
    if not same:                      # a kept study of the same lab, seed and size is reused
        study = build_demo(study, utterances=utterances, voices=voices, seed=config.seed,
                           lab=config.lab, overwrite=True)
    figures: dict[str, float] = {}
    tracking = measure_tracking(study)
    for tracker in ("facelab", "reference"):         # the worst take of each figure
        for name, values in tracking[tracker].items():
            figures[f"{tracker}: {name}"] = _worst(name, values)
    try:
        figures.update(codebook_figures(study))
        figures["pipeline: runs to the evaluation (1 = yes)"] = 1.0
    except FacelabError as error:     # the user's pipeline refused this lab: a figure, not a stop
        print(f"  the pipeline stopped: {error}"[:400], file=sys.stderr, flush=True)
        figures["pipeline: runs to the evaluation (1 = yes)"] = 0.0
    return figures


def _worst(name: str, values: list[float]) -> float:
    return min(values) if higher_is_better(name) else max(values)


def rows(results: dict[str, dict[str, float]]) -> list[Row]:
    """Per configuration, then median and worst over the configurations, with the targets."""
    out: list[Row] = []
    names = sorted({k for figures in results.values() for k in figures})
    for config, figures in results.items():
        for name in names:
            if name in figures:
                out.append(Row(f"held-out {config}: {name}", figures[name], ""))
    for name in names:
        values = [f[name] for f in results.values() if name in f]
        out.append(Row(f"held-out median: {name}", statistics.median(values), ""))
        out.append(Row(f"held-out worst: {name}", _worst(name, values), ""))
    # the targets of issue #15, each on the configurations it speaks of
    def per_config(name):
        return {c: f[name] for c, f in results.items() if name in f}
    head = per_config("facelab: 3-D RMS error, head frame (mm)")
    bumblebee = [v for c, v in head.items() if c.startswith("bumblebee")]
    if bumblebee:
        med = statistics.median(bumblebee)
        out.append(Row("target: head frame RMS, bumblebee configurations (median)", med, "mm",
                       "≤ 0.25 mm", med <= 0.25))
    if head:
        out.append(Row("target: head frame RMS, worst configuration", max(head.values()), "mm",
                       "≤ 0.5 mm", max(head.values()) <= 0.5))
    for figure in ("2-D RMS error, visible samples (px)", "3-D RMS error, rig frame (mm)",
                   "3-D RMS error, head frame (mm)"):
        ours, theirs = per_config(f"facelab: {figure}"), per_config(f"reference: {figure}")
        beaten = [c for c in ours if c in theirs and ours[c] > theirs[c]]
        out.append(Row(f"target: facelab at least as precise as the reference, {figure}: "
                       f"configurations where it is not", len(beaten), "",
                       "0" + (f" ({', '.join(beaten)})" if beaten else ""), not beaten))
    turns = per_config("facelab: visible samples reported (share)")
    turned = [v for c, v in turns.items() if "turns" in c or "everything" in c]
    if turned:
        out.append(Row("target: truth-visible samples reported valid, configurations with ±25° turns "
                       "(worst)", 100 * min(turned), "%", "≥ 98 %", min(turned) >= 0.98))
    wrong = per_config("facelab: samples > 3 mm off reported valid")
    if wrong:
        out.append(Row("target: samples > 3 mm off reported valid (worst configuration)",
                       max(wrong.values()), "", "0", max(wrong.values()) == 0))
    hidden = per_config("facelab: samples hidden in a camera reported valid")
    if hidden:
        out.append(Row("target: samples hidden in a camera reported valid (worst configuration)",
                       max(hidden.values()), "", "0", max(hidden.values()) == 0))
    margin = per_config("codebook: PM margin over the per-phone baseline")
    if margin:
        out.append(Row("target: codebook PM margin over the per-phone baseline (worst)",
                       min(margin.values()), "", "≥ 0.08", min(margin.values()) >= 0.08))
    return out


#: The columns of :func:`markdown`: (heading, figure, scale, format).
_COLUMNS = (("2-D px", "2-D RMS error, visible samples (px)", 1.0, "{:.3f}"),
            ("rig mm", "3-D RMS error, rig frame (mm)", 1.0, "{:.3f}"),
            ("head mm", "3-D RMS error, head frame (mm)", 1.0, "{:.3f}"),
            ("visible reported", "visible samples reported (share)", 100.0, "{:.1f} %"),
            ("> 3 mm valid", "samples > 3 mm off reported valid", 1.0, "{:.0f}"),
            ("hidden valid", "samples hidden in a camera reported valid", 1.0, "{:.0f}"))


def markdown(rows: list[Row]) -> str:
    """The README's table: one line per configuration (facelab, then the reference in
    parentheses; the worst take of each), then the median and the worst configuration."""
    values = {r.name: r.value for r in rows}
    configs = [c.name for c in HELD_OUT if any(n.startswith(f"held-out {c.name}: ") for n in values)]
    head = ["configuration", *(h for h, *_ in _COLUMNS), "PM margin (test PM)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def cell(prefix: str, figure: str, scale: float, fmt: str) -> str:
        ours = values.get(f"{prefix}facelab: {figure}")
        theirs = values.get(f"{prefix}reference: {figure}")
        if ours is None:
            return ""
        text = fmt.format(scale * ours)
        return text + (f" ({fmt.format(scale * theirs)})" if theirs is not None else "")

    for prefix, label in ([(f"held-out {c}: ", c) for c in configs]
                          + [("held-out median: ", "**median**"), ("held-out worst: ", "**worst**")]):
        margin = values.get(f"{prefix}codebook: PM margin over the per-phone baseline")
        pm = values.get(f"{prefix}codebook: test PM smoothed")
        cells = [cell(prefix, figure, scale, fmt) for _, figure, scale, fmt in _COLUMNS]
        cells.append("" if margin is None else f"{margin:+.3f} ({pm:.3f})")
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines)


def run(quick: bool, *, only: tuple[str, ...] = (), keep: Path | None = None,
        json_path: Path | None = None) -> list[Row]:
    configs = [c for c in HELD_OUT if not only or c.name in only]
    if quick and not only:
        configs = configs[:3]
    utterances, voices = (10, 0) if quick else (UTTERANCES, VOICES)
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-heldout-") as tmp:
        root = keep or Path(tmp)
        for config in configs:
            started = time.perf_counter()
            print(f"held-out {config.name} (seed {config.seed}) ...", file=sys.stderr, flush=True)
            results[config.name] = measure_config(config, root, utterances=utterances, voices=voices)
            print(f"  took {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
            if json_path is not None:     # what is measured is kept, whatever comes next
                json_path.write_text(json.dumps([r.__dict__ for r in rows(results)], indent=2))
    return rows(results)


if __name__ == "__main__":
    from benchmarks.__main__ import print_table  # deferred: the table printer of the suite

    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_heldout",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", nargs="*", default=())
    parser.add_argument("--keep", type=Path, default=None,
                        help="build the studies here and keep them (a study kept from a former run "
                             "of the same lab, seed and size is measured again, not rebuilt)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    parser.add_argument("--from-json", type=Path, default=None,
                        help="print the rows a former run wrote with --json instead of measuring")
    parser.add_argument("--markdown", action="store_true", help="print README's table")
    args = parser.parse_args()
    if args.from_json is not None:
        table = [Row(**r) for r in json.loads(args.from_json.read_text())]
    else:
        table = run(args.quick, only=tuple(args.only), keep=args.keep, json_path=args.json)
    if args.markdown:
        print(markdown(table))
    else:
        print_table(table)
    if args.json is not None and args.from_json is None:
        args.json.write_text(json.dumps([r.__dict__ for r in table], indent=2))
