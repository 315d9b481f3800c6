"""Print the demo study's measured results as Markdown tables (for the README).

    .venv/bin/python tools/results_tables.py STUDY [SPEAKER_STUDY.json]

Reads what `facelab demo` wrote: results/evaluation.json (Tables 1 and 2), results/sweep.json
(Figure 9), results/alignment_eval.json, and compares results/tracking with the demo truth.
With a second argument it also prints the held-out-voice table of ``tools/speaker_study.py``.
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
    from pipeline.evaluation.sweep import read_sweep
    from pipeline.formats.evaluation import read_evaluation
    from pipeline.study.layout import StudyLayout

    study = Path(sys.argv[1])
    layout = StudyLayout(study)
    meta = layout.study_file.read_text(encoding="utf-8")
    print(f"Measured on the demo lab `{study.name}` ({' '.join(meta.split('[demo]')[-1].split())})\n")

    print("**Capture** (`facelab track`, against the demo truth)\n")
    print("| take | 3-D RMS rig frame (mm) | 3-D RMS head frame (mm) | head rotation RMS (°) | "
          "visible samples reported | hidden samples reported valid |")
    print("|---|---|---|---|---|---|")
    for take in (p.name for p in layout.recordings()):
        e = compare_take(study, layout.tracking_dir, take)
        print(f"| {take} | {e.rig_rms_mm:.3f} | {e.head_rms_mm:.3f} | {e.rotation_rms_deg:.3f} | "
              f"{100 * e.valid_fraction:.1f} % | {e.hidden_reported_valid} |")

    align = json.loads(layout.alignment_eval.read_text(encoding="utf-8"))
    n_cal = len(align.get("calibration_utterances", []))
    print("\n**Forced alignment** (aligner trained on the study's voices, transcripts through "
          "grapheme-to-phoneme, against the speech engine's phone timings; boundaries calibrated "
          f"on the truth of {n_cal} utterances, left out here)\n")
    print("| boundaries | within 10 ms | within 20 ms | within 40 ms | median error |")
    print("|---|---|---|---|---|")
    print(f"| {align['n_boundaries']} | {100 * align['within_10ms']:.1f} % | "
          f"{100 * align['within_20ms']:.1f} % | {100 * align['within_40ms']:.1f} % | "
          f"{align['median_abs_ms']:.1f} ms |")

    report = read_evaluation(layout.evaluation_report)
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
        print(f"| other voice {speaker} (its train sentences in the codebook), test smoothed | "
              f"{_f(s['pm_test_smoothed'])} |")

    print("\n**Table 2** (average correlation of face-point trajectories)\n")
    print("| | test raw | train raw | test smoothed | train smoothed |")
    print("|---|---|---|---|---|")
    names = {"lower_lip_y": "Lower lip (y)", "upper_lip_y": "Upper lip (y)",
             "lip_z": "Whole lip (z)", "lip_corners_x": "Lip corners (x)"}
    for key, label in names.items():
        f = report["face_points"][key]
        print(f"| {label} | {_f(f['test_raw'])} | {_f(f['train_raw'])} | "
              f"{_f(f['test_smoothed'])} | {_f(f['train_smoothed'])} |")

    motion = report.get("face_point_motion")
    if motion:
        print("\n**Why the upper lip's y scores low** (test speech frames: how much each measured "
              "coordinate moves, its frame-to-frame jitter bound, the phone-mean baseline's "
              "correlation; and, from the demo truth, the true motion against the tracking error)\n")
        print("| | measured std (mm) | jitter bound (mm) | phone-mean baseline CC | codebook CC (test, sm.) "
              "| true std (mm) | tracking error std (mm) |")
        print("|---|---|---|---|---|---|---|")
        truth = truth_vs_tracking(study)
        for key, label in names.items():
            m, t = motion[key], truth.get(key, (None, None))
            print(f"| {label} | {_f(m['std_mm'])} | {_f(m['jitter_mm'])} | "
                  f"{_f(m['phone_mean_test_smoothed'])} | {_f(report['face_points'][key]['test_smoothed'])} "
                  f"| {_f(t[0])} | {_f(t[1])} |")
    knots = report.get("smoothing_knots")
    if knots:
        print(f"\n**Smoothing knot spacing** (a knot every m frames at {30} fps; the report's "
              f"m = {report.get('knot_factor_m', 3)}): test PM of the raw synthesis re-smoothed, and "
              "PM of the measured test PCs smoothed the same way against themselves\n")
        print("| m | " + " | ".join(str(m) for m in knots["knot_factor_m"]) + " |")
        print("|---" * (len(knots["knot_factor_m"]) + 1) + "|")
        for key, label in (("test_smoothed", "synthesis, test"), ("train_smoothed", "synthesis, train"),
                           ("measured_test", "measured, test")):
            if key in knots:
                print(f"| {label} | " + " | ".join(_f(v) for v in knots[key]) + " |")

    sweep = read_sweep(layout.sweep_report)
    tops = sweep["tops"]
    print("\n**Figure 9** (PM, smoothed, against the number N of most similar context-phones)\n")
    print("| split, context | " + " | ".join(f"N={n}" for n in tops) + " |")
    print("|---" * (len(tops) + 1) + "|")
    for split in ("train_smoothed", "test_smoothed"):
        for c, row in zip(sweep["contexts"], sweep["pm"][split]):
            print(f"| {split.split('_')[0]}, C={c} | " + " | ".join(_f(v) for v in row) + " |")
    if len(sys.argv) > 2:
        speakers = json.loads(Path(sys.argv[2]).read_text())
        print(f"\n**Held-out voices** (`tools/speaker_study.py`; {speakers['data']}): test PM "
              "smoothed of each audio-only voice's own audio against its visual truth\n")
        print("| corpus | held-out voice | multi-speaker codebook | single-speaker codebook | gain |")
        print("|---|---|---|---|---|")
        for st in speakers["studies"]:
            name = Path(st["corpus"]).name
            for voice, r in st["held_out"].items():
                m, g = r["multi"]["pm_test_smoothed"], r["single"]["pm_test_smoothed"]
                print(f"| {name} | {voice} | {_f(m)} | {_f(g)} | {m - g:+.3f} |")
        sm = speakers["summary"]
        print(f"| all | mean | {_f(sm['mean_multi'])} | {_f(sm['mean_single'])} | "
              f"{sm['mean_gain']:+.3f} (seed-to-seed range of the gain {sm['spread_gain']:.3f}) |")
    return 0


def truth_vs_tracking(study: Path) -> dict:
    """Per Table 2 coordinate: (std of the true coordinate over speech frames, each utterance
    about its mean; std of tracked − true), over the audio-visual speaker's utterances, mm."""
    import numpy as np

    from pipeline.evaluation.metrics import FACE_POINTS, face_point_columns, speech_mask
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.markers import read_markers
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.formats.trajectories import read_c3d
    from pipeline.study.layout import StudyLayout

    layout = StudyLayout(study)
    corpus = read_corpus(layout.corpus_dir)
    truth_dir = layout.truth_speakers_dir / corpus.av_speaker
    if not truth_dir.is_dir():
        return {}
    layout = read_markers(corpus.markers_path)
    columns = face_point_columns(layout.names, {m.name: m.fdp for m in layout.markers})
    true_parts, errors = {k: [] for k in FACE_POINTS}, {k: [] for k in FACE_POINTS}
    for uid in corpus.train_ids + corpus.test_ids:
        paths = corpus.utterance_paths(corpus.av_speaker, uid)
        if not (paths.has_c3d and (truth_dir / f"{uid}.c3d").is_file()):
            continue
        true, tracked = read_c3d(truth_dir / f"{uid}.c3d"), read_c3d(paths.c3d)
        n = min(true.positions_mm.shape[0], tracked.positions_mm.shape[0])
        speech = speech_mask(read_textgrid(paths.textgrid).phones, np.arange(n) / corpus.fps)
        for key, cols in columns.items():
            idx = np.array(cols)
            t = true.positions_mm[:n][:, [list(true.labels).index(layout.names[i]) for i in idx[:, 0]], idx[:, 1]]
            m = tracked.positions_mm[:n][:, [list(tracked.labels).index(layout.names[i]) for i in idx[:, 0]], idx[:, 1]]
            true_parts[key].append(t[speech] - t[speech].mean(axis=0))
            errors[key].append((m - t)[speech])
    out = {}
    for key in FACE_POINTS:
        if true_parts[key]:
            e = np.concatenate(errors[key])
            out[key] = (float(np.sqrt(np.mean(np.concatenate(true_parts[key]) ** 2))),
                        float(np.nanstd(e)))
    return out


if __name__ == "__main__":
    sys.exit(main())
