"""Training the speech-to-face model, and its model file (the paper's sections 3.1, 3.3 and 3.4).

Consumes a corpus folder (FORMATS.md §6): the audio-visual speaker's ``neutral.c3d``, its
training utterances' ``.wav`` + ``.TextGrid`` + head-frame ``.c3d``, and the other speakers'
``.wav`` + ``.TextGrid`` of the same utterance ids (audio only: their ``.c3d``, where one exists,
is evaluation truth and never read here). Produces a :class:`TrainedModel`: the PCA of the
speech markers' displacements from the neutral face, the context-phone codebook
(:mod:`pipeline.codebook.context_codebook`) and the visual phoneme similarity matrix (:mod:`pipeline.codebook.similarity`).

The PCA is fitted about the neutral face (``center=False``: zero PCs are the neutral face,
which the codebook's silence entries need), on every frame of the training utterances in which
all 29 speech markers were seen. The neutral face is the per-marker mean of ``neutral.c3d``.

Model file: ``NAME.json`` (``format = "facelab-model/1"``, parameters, phone and marker names,
speakers, the array names) and ``NAME.npz`` (the arrays, no pickled objects), written
atomically; :func:`load_model` refuses another kind or version with a message naming both.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from pipeline.codebook.context_codebook import (
    MAX_CONTEXT,
    N_LOCATIONS,
    PHONES,
    Codebook,
    EntryBlock,
    assemble_codebook,
    av_entries,
    check_context,
    speaker_vectors,
)
from pipeline.codebook.pca import PCAModel, displacements_of, fit_pca, to_pcs
from pipeline.codebook.similarity import V_DEFAULT, visual_similarity
from pipeline.codebook.smoothing import KNOT_FACTOR_M, TRANSITION_S
from pipeline.codebook.synthesis import GAMMAS, W_DEFAULT
from pipeline.core.atomic import atomic_write, write_text_atomic
from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError, check_cancel
from pipeline.formats.corpus import read_corpus
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.speech.lsf import lsf_features

MODEL_FORMAT = "facelab-model/1"
_CODEBOOK_ARRAYS = ("contexts", "visual_pcs", "audio_lsf", "audio_entry", "audio_location",
                    "audio_speaker", "entry_start", "entry_utterance", "entry_times_s")
_PCA_ARRAYS = ("mean", "components", "eigenvalues", "explained_ratio")


@dataclass(frozen=True)
class TrainedModel:
    """Everything synthesis needs.

    Attributes
    ----------
    pca : PCA of the speech markers' displacements (D = 3 × speech markers).
    codebook : the context-phone codebook.
    similarity : (P, P) visual phoneme similarity over ``phones``.
    phones : (P,) labels (tr29 phonemes, sil, sp).
    layout_names : (M,) marker names of the layout, the order of ``neutral_mm``.
    speech_indices : (29,) indices of the speech markers in the layout.
    neutral_mm : (M, 3) neutral face, head frame, mm.
    params : context, top_n, n_pcs, w, v, gamma_range, locations, knot_factor_m,
        transition_s, speakers (the names used), speaker_mode, similarity_scale, notes.
    fps : the video frame rate of the training trajectories, Hz.
    """
    pca: PCAModel
    codebook: Codebook
    similarity: np.ndarray
    phones: tuple[str, ...]
    layout_names: tuple[str, ...]
    speech_indices: np.ndarray
    neutral_mm: np.ndarray
    params: dict = field(default_factory=dict)
    fps: float = 30.0


def _check_int(value, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo \
            or (hi is not None and value > hi):
        span = f"{lo}–{hi}" if hi is not None else f"≥ {lo}"
        raise FacelabError(f"{name} is {value!r}; expected a whole number {span}", field=name)
    return int(value)


def _layout_positions(traj, layout_names: tuple[str, ...], path: Path) -> np.ndarray:
    """(T, M, 3) positions in layout order; FacelabError naming markers the file lacks."""
    index = {name: i for i, name in enumerate(traj.labels)}
    missing = [n for n in layout_names if n not in index]
    if missing:
        raise FacelabError(f"lacks the layout's markers {', '.join(missing)}", path=path,
                           field="POINT:LABELS")
    return traj.positions_mm[:, [index[n] for n in layout_names]]


def _neutral(corpus, layout_names) -> np.ndarray:

    path = corpus.path / corpus.av_speaker / "neutral.c3d"
    positions = _layout_positions(read_c3d(path), layout_names, path)
    seen = np.isfinite(positions).all(axis=2).any(axis=0)
    if not np.all(seen):
        names = [layout_names[i] for i in np.flatnonzero(~seen)]
        raise FacelabError(f"has no sample of markers {', '.join(names)}", path=path)
    return np.nanmean(positions, axis=0)


def _speakers(corpus, speakers) -> tuple[str, ...]:
    others = tuple(s for s in corpus.speakers if s != corpus.av_speaker)
    if speakers == "all":
        return (corpus.av_speaker,) + others
    if speakers == "av":
        return (corpus.av_speaker,)
    if isinstance(speakers, (list, tuple)) and all(s in corpus.speakers for s in speakers):
        return (corpus.av_speaker,) + tuple(s for s in speakers if s != corpus.av_speaker)
    raise FacelabError(f"is {speakers!r}; expected 'all', 'av' or a list of the corpus's speakers "
                       f"({', '.join(corpus.speakers)})", field="speakers")


def _read_av(corpus, uid: str, layout_names, speech_indices, neutral_mm):
    """(alignment, audio, displacements (T, D)) of one AV utterance."""

    paths = corpus.utterance_paths(corpus.av_speaker, uid)
    if not paths.has_c3d:
        raise FacelabError("has no trajectories (.c3d) for the audio-visual speaker", path=paths.c3d)
    if not paths.has_textgrid:
        raise FacelabError("has no phone alignment; run `facelab align` first", path=paths.textgrid)
    traj = read_c3d(paths.c3d)
    if abs(traj.rate_hz - corpus.fps) > 1e-6:
        raise FacelabError(f"is {traj.rate_hz} Hz but corpus.toml says fps = {corpus.fps}",
                           path=paths.c3d, field="POINT:RATE")
    positions = _layout_positions(traj, layout_names, paths.c3d)[:, speech_indices]
    disp = displacements_of(positions, neutral_mm[speech_indices])
    return read_textgrid(paths.textgrid), load_audio(paths.wav), disp


def _lsf_at(audio):

    return lambda times: lsf_features(audio, frame_times_s=times).values


def train_model(corpus_dir: str | PathLike, *, context: int = 3, top_n: int = 6, n_pcs: int = 20,
                speakers="all", utterance_ids=None, knot_factor_m: int = KNOT_FACTOR_M,
                progress=None, cancel=None) -> TrainedModel:
    """Train the PCA, the codebook and the similarity matrix on a corpus.

    Parameters
    ----------
    corpus_dir
        A corpus folder (FORMATS.md §6) with TextGrids (``facelab align``).
    context, top_n
        The synthesis defaults stored in the model: context level C (0–4; the codebook keeps
        4 either way) and N of the top-N entries (the paper's 3 and 6).
    n_pcs
        PCs kept (the paper's 20).
    speakers
        ``"all"``: every speaker of the corpus adds acoustic vectors (multi-speaker codebook);
        ``"av"``: only the audio-visual speaker; or a list of speaker names.
    utterance_ids
        The training utterances; None: the corpus's train split.
    knot_factor_m
        The smoothing's knot spacing m (frames) stored as the synthesis default (the paper's 3).
    progress, cancel
        ``progress(fraction, message)``; ``cancel() -> bool``.

    Raises
    ------
    FacelabError
        A bad parameter; the AV speaker without ``neutral.c3d`` or without any usable
        trajectories; ids the AV speaker does not have.
    """

    report = progress or (lambda fraction, message="": None)
    context, top_n = check_context(context), _check_int(top_n, "top_n", 1)
    n_pcs = _check_int(n_pcs, "n_pcs", 1)
    knot_factor_m = _check_int(knot_factor_m, "knot_factor_m", 1)
    corpus = read_corpus(corpus_dir)
    layout = read_markers(corpus.markers_path)
    names, speech = layout.names, layout.speech_indices
    used_speakers = _speakers(corpus, speakers)
    ids = tuple(corpus.train_ids if utterance_ids is None else utterance_ids)
    unknown = [u for u in ids if u not in corpus.speakers.get(corpus.av_speaker, ())]
    if unknown or not ids:
        raise FacelabError(f"the audio-visual speaker {corpus.av_speaker!r} has no utterances "
                           f"{', '.join(unknown) or '(none given)'}", path=corpus.path, field="utterance_ids")
    neutral = _neutral(corpus, names)
    notes, loaded = [], []
    for k, uid in enumerate(ids):
        check_cancel(cancel)
        try:
            loaded.append((uid, *_read_av(corpus, uid, names, speech, neutral)))
        except FacelabError as exc:
            notes.append(f"{corpus.av_speaker}/{uid} skipped: {exc}")
        report(0.3 * (k + 1) / len(ids), f"reading {corpus.av_speaker}/{uid}")
    if not loaded:
        raise FacelabError(f"the audio-visual speaker {corpus.av_speaker!r} has no usable training "
                           f"utterance (trajectories .c3d and alignments .TextGrid): {notes[0]}",
                           path=corpus.path / corpus.av_speaker)
    pca = fit_pca(np.concatenate([d for *_, d in loaded]), n_components=min(
        n_pcs, 3 * len(speech)), center=False)
    blocks: list[EntryBlock] = []
    for uid, alignment, audio, disp in loaded:
        check_cancel(cancel)
        try:
            blocks.append(av_entries(uid, alignment, to_pcs(pca, disp), _lsf_at(audio),
                                     rate_hz=corpus.fps))
        except FacelabError as exc:
            notes.append(f"{corpus.av_speaker}/{uid} skipped: {exc}")
    report(0.4, "codebook")
    extra, others = [], used_speakers[1:]
    jobs = [(s, k, b) for s in others for k, b in enumerate(blocks)]
    for j, (speaker, k, block) in enumerate(jobs):
        check_cancel(cancel)
        paths = corpus.utterance_paths(speaker, block.uid)
        if not (paths.wav.is_file() and paths.has_textgrid):
            continue
        try:
            entries, lsf = speaker_vectors(block, read_textgrid(paths.textgrid),
                                           _lsf_at(load_audio(paths.wav)))
        except FacelabError as exc:
            notes.append(f"{speaker}/{block.uid} skipped: {exc}")
            continue
        extra.append((k, used_speakers.index(speaker), entries, lsf))
        report(0.4 + 0.55 * (j + 1) / len(jobs), f"audio of {speaker}/{block.uid}")
    codebook = assemble_codebook(blocks, extra, speakers=used_speakers)
    similarity = visual_similarity(codebook, v=V_DEFAULT)
    report(1.0, "done")
    params = {"context": context, "top_n": top_n, "n_pcs": pca.n_components, "w": W_DEFAULT,
              "v": V_DEFAULT, "gamma_range": [float(GAMMAS[0]), float(GAMMAS[-1])],
              "gamma_step": 0.1, "locations": N_LOCATIONS, "knot_factor_m": knot_factor_m,
              "transition_s": TRANSITION_S, "speakers": list(used_speakers),
              "speaker_mode": speakers if isinstance(speakers, str) else "list",
              "similarity_scale": similarity.scale,
              "phones_observed": [p for p, o in zip(PHONES, similarity.observed) if o],
              "utterances": [b.uid for b in blocks], "notes": notes}
    return TrainedModel(pca=pca, codebook=codebook, similarity=similarity.matrix, phones=PHONES,
                        layout_names=names, speech_indices=speech, neutral_mm=neutral,
                        params=params, fps=float(corpus.fps))


# --- the model file ------------------------------------------------------------------------

def _paths(path: str | PathLike) -> tuple[Path, Path]:
    path = Path(path)
    if path.suffix in (".json", ".npz"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".json"), path.with_name(path.name + ".npz")


def save_model(model: TrainedModel, path: str | PathLike) -> Path:
    """Write ``PATH.json`` and ``PATH.npz`` (a ``.json`` / ``.npz`` suffix is dropped first);
    return the json path."""
    header_path, arrays_path = _paths(path)
    arrays = {f"codebook_{n}": np.asarray(getattr(model.codebook, n)) for n in _CODEBOOK_ARRAYS}
    arrays |= {f"pca_{n}": np.asarray(getattr(model.pca, n)) for n in _PCA_ARRAYS}
    arrays |= {"similarity": model.similarity, "speech_indices": np.asarray(model.speech_indices),
               "neutral_mm": model.neutral_mm}
    with atomic_write(arrays_path, "wb") as handle:
        np.savez(handle, **arrays)
    header = {"format": MODEL_FORMAT, "arrays": arrays_path.name,
              "array_shapes": {k: list(v.shape) for k, v in arrays.items()},
              "fps": model.fps, "phones": list(model.phones), "layout_names": list(model.layout_names),
              "speakers": list(model.codebook.speakers), "max_context": MAX_CONTEXT,
              "pca_total_variance": model.pca.total_variance, "params": model.params}
    write_text_atomic(header_path, json.dumps(header, indent=2, ensure_ascii=False) + "\n")
    return header_path


def load_model(path: str | PathLike) -> TrainedModel:
    """Read a model written by :func:`save_model` (give PATH, PATH.json or PATH.npz).

    Raises
    ------
    FacelabError
        Missing or unreadable files, another format kind or version, arrays that do not match
        the header.
    """
    header_path, arrays_path = _paths(path)
    try:
        header = json.loads(header_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FacelabError("model file does not exist", path=header_path) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FacelabError(f"is not a facelab model file (not JSON: {exc})", path=header_path) from None
    found = header.get("format") if isinstance(header, dict) else None
    if found != MODEL_FORMAT:
        raise FacelabError(f"is format {found!r}; this facelab reads {MODEL_FORMAT!r} "
                           f"(retrain with `facelab train`)", path=header_path, field="format")
    arrays_path = header_path.with_name(header.get("arrays", arrays_path.name))
    try:
        with np.load(arrays_path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise FacelabError("the model's arrays file does not exist", path=arrays_path) from None
    except (ValueError, OSError) as exc:
        raise FacelabError(f"cannot be read as the model's arrays: {exc}", path=arrays_path) from None
    shapes = {k: list(v.shape) for k, v in arrays.items()}
    expected = header.get("array_shapes", {})
    if any(shapes.get(k) != s for k, s in expected.items()) or len(shapes) != len(expected):
        raise FacelabError("arrays do not match the model's header (the .json and .npz come from "
                           "different models?)", path=arrays_path)
    try:
        codebook = Codebook(**{n: arrays[f"codebook_{n}"] for n in _CODEBOOK_ARRAYS},
                            speakers=tuple(header["speakers"]))
        pca = PCAModel(**{n: arrays[f"pca_{n}"] for n in _PCA_ARRAYS},
                       total_variance=float(header["pca_total_variance"]))
        fps, params = float(header["fps"]), dict(header["params"])
        phones, names = tuple(header["phones"]), tuple(header["layout_names"])
        similarity, speech, neutral = arrays["similarity"], arrays["speech_indices"], arrays["neutral_mm"]
    except (KeyError, TypeError, ValueError) as exc:
        raise FacelabError(f"is incomplete: {exc} is missing or malformed", path=header_path) from None
    return TrainedModel(pca=pca, codebook=codebook, similarity=similarity, phones=phones,
                        layout_names=names, speech_indices=speech, neutral_mm=neutral,
                        params=params, fps=fps)
