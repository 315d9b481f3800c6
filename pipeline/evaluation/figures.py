"""Data for the paper's figures and tables: Figure 10 for one utterance, Tables 1 and 2, Figure 9.

Consumes a corpus folder (FORMATS.md §6), a trained model (:mod:`pipeline.codebook.model`), the
evaluation report (FORMATS.md §9) and the sweep report (``facelab-sweep/1``); produces plain
numpy arrays and rows for the GUI's plots and tables, and CSV files (written atomically).

Figure 10 (:func:`utterance_trajectories`): per video frame k / fps of an utterance, the
measured head-frame marker positions as displacements from the model's neutral face (the
``.c3d``; NaN where missing or where the speaker has none), the synthesized displacements
from the raw and the smoothed PCs (:func:`pipeline.codebook.synthesis.synthesize_utterance`), the
measured and synthesized PCs, the audio, the phone labels and, per frame, the codebook
entries that made it (``weights_debug``).
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.codebook.context_codebook import MAX_CONTEXT, PHONES, Codebook
from pipeline.codebook.model import TrainedModel, load_model
from pipeline.codebook.synthesis import WeightsDebug, synthesize_utterance
from pipeline.core.atomic import write_text_atomic
from pipeline.core.audio import load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.evaluation.report import load_measured
from pipeline.formats.corpus import read_corpus
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import read_textgrid

AXES = ("x", "y", "z")
#: Table 1 rows: (condition, key of ``pm``), in the paper's order.
TABLE1_ROWS = (("Training data (raw)", "train_raw"), ("Training data (smoothed)", "train_smoothed"),
               ("Test data (raw)", "test_raw"), ("Test data (smoothed)", "test_smoothed"))
#: Table 2 rows: (face point, key of ``face_points``) and columns (header, split key).
TABLE2_ROWS = (("Lower lip (y)", "lower_lip_y"), ("Upper lip (y)", "upper_lip_y"),
               ("Whole lip (z)", "lip_z"), ("Lip corners (x)", "lip_corners_x"))
TABLE2_COLUMNS = (("Raw test", "test_raw"), ("Raw train", "train_raw"),
                  ("Smoothed test", "test_smoothed"), ("Smoothed train", "train_smoothed"))
SWEEP_SPLITS = ("train_raw", "train_smoothed", "test_raw", "test_smoothed")
#: The Figure 10 face points: (title, fdp, axis).
FIGURE10_POINTS = (("Upper lip centre (8.1) y", "8.1", 1), ("Lower lip centre (8.2) y", "8.2", 1))


@dataclass(frozen=True)
class UtteranceTrajectories:
    """One utterance's measured and synthesized trajectories (Figure 10's data).

    Attributes
    ----------
    speaker, uid : who said it and its id.
    times_s : (T,) video frame times k / fps, s.
    measured_mm : (T, M, 3) measured displacement from neutral, head frame, mm (NaN missing;
        all NaN when the utterance has no ``.c3d``).
    raw_mm, smoothed_mm : (T, M, 3) synthesized displacement from neutral, mm.
    pcs_measured : (T, K) the measured speech-marker displacements on the model's PCs (NaN
        without ``.c3d``); pcs_raw, pcs_smoothed : (T, K) the synthesized PCs.
    samples : (n,) audio, full scale ±1; rate_hz : its sample rate, Hz.
    phones : ((label, start_s, end_s), ...) the ``phones`` tier.
    marker_names : (M,) the model's layout order; fdps : (M,) their MPEG-4 ids ("" none).
    weights_debug : :class:`pipeline.codebook.synthesis.WeightsDebug` of the synthesis.
    has_truth : whether a ``.c3d`` was read.
    """
    speaker: str
    uid: str
    times_s: np.ndarray
    measured_mm: np.ndarray
    raw_mm: np.ndarray
    smoothed_mm: np.ndarray
    pcs_measured: np.ndarray
    pcs_raw: np.ndarray
    pcs_smoothed: np.ndarray
    samples: np.ndarray
    rate_hz: int
    phones: tuple
    marker_names: tuple[str, ...]
    fdps: tuple[str, ...]
    weights_debug: WeightsDebug | None
    has_truth: bool


def list_utterances(corpus_dir: str | PathLike) -> list[tuple[str, str, bool]]:
    """``(speaker, uid, has_c3d)`` of every utterance with a TextGrid, AV speaker first."""

    corpus = read_corpus(corpus_dir)
    order = [corpus.av_speaker] + sorted(s for s in corpus.speakers if s != corpus.av_speaker)
    out = []
    for speaker in order:
        for uid in corpus.speakers[speaker]:
            paths = corpus.utterance_paths(speaker, uid)
            if paths.has_textgrid:
                out.append((speaker, uid, paths.has_c3d))
    return out


def utterance_trajectories(corpus_dir: str | PathLike, speaker: str, uid: str,
                           model: TrainedModel | str | PathLike, *, progress: ProgressFn | None = None,
                           cancel: CancelFn | None = None) -> UtteranceTrajectories:
    """Measure and synthesize one utterance of a corpus (the paper's Figure 10).

    Parameters
    ----------
    corpus_dir : a corpus folder with the utterance's ``.wav`` and ``.TextGrid``.
    speaker, uid : the utterance.
    model : a ``TrainedModel`` or a model file path.
    progress, cancel : ``progress(fraction, message)``; ``cancel() -> bool``.

    Raises
    ------
    FacelabError
        An unknown speaker or utterance, or one without a TextGrid.
    """

    report = progress or no_progress
    corpus = read_corpus(corpus_dir)
    if uid not in corpus.speakers.get(speaker, ()):
        raise FacelabError(f"has no utterance {speaker}/{uid}", path=corpus.path, field="utterance")
    if isinstance(model, (str, PathLike)):
        model = load_model(model)
    paths = corpus.utterance_paths(speaker, uid)
    check_cancel(cancel)
    if paths.has_c3d:
        measured = load_measured(corpus, speaker, uid, model)
        alignment, times, pcs_measured = measured.alignment, measured.times_s, measured.pcs
        measured_mm = measured.positions_mm - np.asarray(model.neutral_mm)[None]
    else:
        if not paths.has_textgrid:
            raise FacelabError(f"{speaker}/{uid} has no phone alignment; run `facelab align` first",
                               path=paths.textgrid)
        alignment = read_textgrid(paths.textgrid)
        times = None
    report(0.2, f"synthesizing {speaker}/{uid}")
    audio = load_audio(paths.wav)
    synth = synthesize_utterance(model, audio, alignment,
                                 n_frames=None if times is None else times.shape[0])
    check_cancel(cancel)
    neutral = np.asarray(model.neutral_mm)[None]
    if times is None:
        times = synth.times_s
        measured_mm = np.full(synth.positions_mm.shape, np.nan)
        pcs_measured = np.full(synth.pcs_raw.shape, np.nan)
    fdp_of = {m.name: m.fdp for m in read_markers(corpus.markers_path).markers}
    report(1.0, "done")
    return UtteranceTrajectories(
        speaker=speaker, uid=uid, times_s=times, measured_mm=measured_mm,
        raw_mm=synth.positions_raw_mm - neutral, smoothed_mm=synth.positions_mm - neutral,
        pcs_measured=pcs_measured, pcs_raw=synth.pcs_raw, pcs_smoothed=synth.pcs_smoothed,
        samples=audio.samples, rate_hz=audio.rate_hz,
        phones=tuple((p.label, p.start_s, p.end_s) for p in alignment.phones),
        marker_names=tuple(model.layout_names),
        fdps=tuple(fdp_of.get(n, "") for n in model.layout_names),
        weights_debug=synth.weights_debug, has_truth=paths.has_c3d)


def channel_names(data: UtteranceTrajectories) -> list[str]:
    """Every plottable channel: ``"MARKER x|y|z"`` for each marker, then ``"PC k"`` (1-based)."""
    names = [f"{m} {a}" for m in data.marker_names for a in AXES]
    return names + [f"PC {k + 1}" for k in range(data.pcs_raw.shape[1])]


def channel_series(data: UtteranceTrajectories, channel: str
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(original, raw, smoothed), each (T,), of a channel of :func:`channel_names` (mm or PC units).

    Raises
    ------
    FacelabError
        A channel that is not one of :func:`channel_names`.
    """
    if channel.startswith("PC "):
        k = int(channel[3:]) - 1 if channel[3:].isdigit() else -1
        if 0 <= k < data.pcs_raw.shape[1]:
            return data.pcs_measured[:, k], data.pcs_raw[:, k], data.pcs_smoothed[:, k]
    else:
        name, _, axis = channel.rpartition(" ")
        if name in data.marker_names and axis in AXES:
            i, a = data.marker_names.index(name), AXES.index(axis)
            return data.measured_mm[:, i, a], data.raw_mm[:, i, a], data.smoothed_mm[:, i, a]
    raise FacelabError(f"is {channel!r}; expected 'MARKER x|y|z' or 'PC k'", field="channel")


def figure10_channels(data: UtteranceTrajectories) -> list[tuple[str, str]]:
    """(title, channel) of the centre upper-lip and lower-lip y (fdp 8.1, 8.2) that exist."""
    out = []
    for title, fdp, axis in FIGURE10_POINTS:
        if fdp in data.fdps:
            out.append((title, f"{data.marker_names[data.fdps.index(fdp)]} {AXES[axis]}"))
    return out


def contributing_entries(data: UtteranceTrajectories, frame: int, codebook: Codebook, *,
                         context: int = 1) -> list[dict]:
    """The codebook entries that made frame ``frame`` (eq. 3–8), by decreasing context score.

    Returns
    -------
    list of dict
        ``entry`` (index), ``context`` (``"l | c | r"`` with ``context`` phones each side),
        ``utterance`` and ``start_s`` (where the entry was recorded), ``score`` (eq. 3) and
        ``weight`` (the sum of its acoustic vectors' eq. 6 weights; they sum to 1 over the list);
        empty when the synthesis kept no weights.
    """
    debug = data.weights_debug
    if debug is None:
        return []
    frame = int(np.clip(frame, 0, debug.entries.shape[0] - 1))
    rows = []
    for entry, score, weight in zip(debug.entries[frame], debug.scores[frame],
                                    debug.entry_weights[frame]):
        window = codebook.contexts[entry]
        left = " ".join(PHONES[p] for p in window[MAX_CONTEXT - context:MAX_CONTEXT])
        right = " ".join(PHONES[p] for p in window[MAX_CONTEXT + 1:MAX_CONTEXT + 1 + context])
        rows.append({"entry": int(entry), "context": f"{left} | {PHONES[window[MAX_CONTEXT]]} | {right}",
                     "utterance": str(codebook.entry_utterance[entry]),
                     "start_s": float(codebook.entry_times_s[entry, 0]),
                     "score": float(score), "weight": float(weight)})
    return rows


# ----------------------------------------------------------------------------- tables
def table1_rows(report: dict) -> tuple[list[str], list[list]]:
    """Table 1 of the paper (PM, eq. 10) plus the baselines: (header, rows)."""
    header = ["Test condition", "PM"]
    rows = [[name, report["pm"].get(key)] for name, key in TABLE1_ROWS]
    for name, values in report.get("baselines", {}).items():
        rows += [[f"Baseline {name.replace('_', ' ')} (test, {kind})", values.get(f"test_{kind}")]
                 for kind in ("raw", "smoothed")]
    rows += [[f"Speaker {s} (test, smoothed)", v.get("pm_test_smoothed")]
             for s, v in report.get("speakers", {}).items()]
    return header, rows


def table2_rows(report: dict) -> tuple[list[str], list[list]]:
    """Table 2 of the paper (mean correlation of face point trajectories): (header, rows)."""
    header = ["Average CC"] + [name for name, _ in TABLE2_COLUMNS]
    rows = [[name] + [report["face_points"][key].get(split) for _, split in TABLE2_COLUMNS]
            for name, key in TABLE2_ROWS]
    return header, rows


def figure9_series(sweep_report: dict) -> list[tuple[int, str, np.ndarray, np.ndarray]]:
    """Figure 9's curves: ``(context, split, tops (N,), pm (N,))`` per context level and split
    (``null`` PM → NaN)."""
    tops = np.asarray(sweep_report["tops"], dtype=float)
    out = []
    for split in SWEEP_SPLITS:
        for c, row in zip(sweep_report["contexts"], sweep_report["pm"][split]):
            out.append((int(c), split, tops, np.array([np.nan if v is None else v for v in row])))
    return out


def figure9_rows(sweep_report: dict) -> tuple[list[str], list[list]]:
    """Figure 9 as a table: one row per (split, context), one column per N."""
    header = ["Split", "Context"] + [f"N={n}" for n in sweep_report["tops"]]
    rows = [[split, c] + [None if not np.isfinite(v) else float(v) for v in pm]
            for c, split, _, pm in figure9_series(sweep_report)]
    return header, rows


def csv_text(header: list[str], rows: list[list]) -> str:
    """CSV (comma, ``\\n``) of a table; ``None`` → empty cell; floats in full precision (repr)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow(["" if v is None else repr(float(v)) if isinstance(v, float) else v
                         for v in row])
    return buffer.getvalue()


def write_csv(header: list[str], rows: list[list], path: str | PathLike) -> Path:
    """Write a table as UTF-8 CSV, atomically; return the path."""
    path = Path(path)
    write_text_atomic(path, csv_text(header, rows))
    return path
