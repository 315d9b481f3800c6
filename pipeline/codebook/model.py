"""Training the speech-to-face model, and its model file (the paper's sections 3.1, 3.3 and 3.4).

Consumes a corpus folder (FORMATS.md §6): the audio-visual speaker's ``neutral.c3d``, its
training utterances' ``.wav`` + ``.TextGrid`` + head-frame ``.c3d``, and the other speakers'
``.wav`` + ``.TextGrid`` of the same utterance ids (audio only: their ``.c3d``, where one exists,
is evaluation truth and never read here), and the parameters
(:class:`pipeline.codebook.params.CodebookParams`). Produces a :class:`TrainedModel`: the PCA of
the speech markers' displacements from the neutral face, the context-phone codebook
(:mod:`pipeline.codebook.context_codebook`), the visual phoneme similarity matrix
(:mod:`pipeline.codebook.similarity`) and the parameters it was trained with.

The PCA is fitted about the neutral face (``center=False``: zero PCs are the neutral face,
which the codebook's silence entries need), on every frame of the training utterances in which
all 29 speech markers were seen. The neutral face is the per-marker mean of ``neutral.c3d``.

Model file (:mod:`pipeline.formats.versioned`, kind ``model``): ``NAME.json`` (``format =
"facelab-model/1"``, the ``params`` object: the settings of
:meth:`pipeline.codebook.params.CodebookParams.to_json` with what training found, see
:class:`TrainingRecord`; phone and marker names, speakers, the arrays' names and shapes) and
``NAME.npz`` (the arrays, no pickled objects), written atomically; :func:`load_model` refuses
another kind or a newer major version with a message naming the file and the field.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.codebook.context_codebook import (
    MAX_CONTEXT,
    N_LOCATIONS,
    PHONES,
    Codebook,
    EntryBlock,
    assemble_codebook,
    av_entries,
    speaker_vectors,
)
from pipeline.codebook.params import CodebookParams
from pipeline.codebook.pca import PCAModel, displacements_of, fit_pca, to_pcs
from pipeline.codebook.similarity import visual_similarity
from pipeline.core.audio import Audio, load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.formats.common import format_string
from pipeline.formats.corpus import NEUTRAL, Corpus, read_corpus
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import Alignment, read_textgrid
from pipeline.formats.trajectories import Trajectories, read_c3d
from pipeline.formats.versioned import pair_paths, read_json_with_arrays, write_json_with_arrays
from pipeline.speech.lsf import lsf_features

MODEL_KIND = "model"
MODEL_FORMAT = format_string(MODEL_KIND)
_CODEBOOK_ARRAYS = ("contexts", "visual_pcs", "audio_lsf", "audio_entry", "audio_location",
                    "audio_speaker", "entry_start", "entry_utterance", "entry_times_s")
_PCA_ARRAYS = ("mean", "components", "eigenvalues", "explained_ratio")


@dataclass(frozen=True)
class TrainingRecord:
    """What training found, kept in the model file's ``params`` beside the settings.

    Attributes
    ----------
    utterances : the audio-visual speaker's utterances whose phones are codebook entries.
    notes : utterances left out, and why.
    similarity_scale : the distance scale D of the similarity matrix (eq. 2, PC units; see
        :mod:`pipeline.codebook.similarity`).
    phones_observed : the phones that have codebook entries.
    """
    utterances: tuple[str, ...]
    notes: tuple[str, ...]
    similarity_scale: float
    phones_observed: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {"similarity_scale": self.similarity_scale,
                "phones_observed": list(self.phones_observed),
                "utterances": list(self.utterances), "notes": list(self.notes)}

    @classmethod
    def from_json(cls, data: dict[str, Any], *, path: Path) -> TrainingRecord:
        """The record of a model file's ``params``; FacelabError naming a missing or bad key."""
        for key in ("utterances", "notes", "phones_observed"):
            if key not in data or not isinstance(data[key], list) \
                    or not all(isinstance(v, str) for v in data[key]):
                raise FacelabError("is missing or not a list of strings", path=path,
                                   field=f"params.{key}")
        scale = data["similarity_scale"] if "similarity_scale" in data else None
        if isinstance(scale, bool) or not isinstance(scale, (int, float)):
            raise FacelabError(f"is {scale!r}; expected a number", path=path,
                               field="params.similarity_scale")
        return cls(utterances=tuple(data["utterances"]), notes=tuple(data["notes"]),
                   similarity_scale=float(scale), phones_observed=tuple(data["phones_observed"]))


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
    settings : the parameters it was trained with, which are also its synthesis defaults
        (``n_pcs`` the number kept; ``speakers`` the names used when a list was given).
    record : what training found (utterances used, notes, similarity scale).
    fps : the video frame rate of the training trajectories, Hz.
    """
    pca: PCAModel
    codebook: Codebook
    similarity: np.ndarray
    phones: tuple[str, ...]
    layout_names: tuple[str, ...]
    speech_indices: np.ndarray
    neutral_mm: np.ndarray
    settings: CodebookParams
    record: TrainingRecord
    fps: float = 30.0


def _layout_positions(traj: Trajectories, layout_names: tuple[str, ...], path: Path) -> np.ndarray:
    """(T, M, 3) positions in layout order; FacelabError naming markers the file lacks."""
    index = {name: i for i, name in enumerate(traj.labels)}
    missing = [n for n in layout_names if n not in index]
    if missing:
        raise FacelabError(f"lacks the layout's markers {', '.join(missing)}", path=path,
                           field="POINT:LABELS")
    return traj.positions_mm[:, [index[n] for n in layout_names]]


def _neutral(corpus: Corpus, layout_names: tuple[str, ...]) -> np.ndarray:
    path = corpus.utterance_paths(corpus.av_speaker, NEUTRAL).c3d
    positions = _layout_positions(read_c3d(path), layout_names, path)
    seen = np.isfinite(positions).all(axis=2).any(axis=0)
    if not np.all(seen):
        names = [layout_names[i] for i in np.flatnonzero(~seen)]
        raise FacelabError(f"has no sample of markers {', '.join(names)}", path=path)
    return np.nanmean(positions, axis=0)


def _speakers(corpus: Corpus, speakers: str | tuple[str, ...]) -> tuple[str, ...]:
    others = tuple(s for s in corpus.speakers if s != corpus.av_speaker)
    if speakers == "all":
        return (corpus.av_speaker,) + others
    if speakers == "av":
        return (corpus.av_speaker,)
    if not isinstance(speakers, str) and all(s in corpus.speakers for s in speakers):
        return (corpus.av_speaker,) + tuple(s for s in speakers if s != corpus.av_speaker)
    raise FacelabError(f"is {speakers!r}; expected 'all', 'av' or a list of the corpus's speakers "
                       f"({', '.join(corpus.speakers)})", field="speakers")


def _read_av(corpus: Corpus, uid: str, layout_names: tuple[str, ...], speech_indices: np.ndarray,
             neutral_mm: np.ndarray) -> tuple[Alignment, Audio, np.ndarray]:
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


def _lsf_at(audio: Audio):
    return lambda times: lsf_features(audio, frame_times_s=times).values


def train_model(corpus_dir: str | PathLike, *, params: CodebookParams | None = None,
                utterance_ids: tuple[str, ...] | list[str] | None = None,
                progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> TrainedModel:
    """Train the PCA, the codebook and the similarity matrix on a corpus.

    Parameters
    ----------
    corpus_dir
        A corpus folder (FORMATS.md §6) with TextGrids (``facelab align``).
    params
        The parameters (None: the paper's, ``CodebookParams()``). Training uses ``n_pcs``,
        ``v`` and ``speakers`` (``"all"``: every speaker of the corpus adds acoustic vectors,
        the multi-speaker codebook; ``"av"``: only the audio-visual speaker; or a list of
        speaker names); the synthesis settings (``context``, ``top_n``, ``knot_factor_m``, …)
        are stored in the model as its defaults (the codebook keeps 4 phones of context
        either way).
    utterance_ids
        The training utterances; None: the corpus's train split.
    progress, cancel
        ``progress(fraction, message)``; ``cancel() -> bool``.

    Returns
    -------
    TrainedModel
        Its ``settings`` are ``params`` with ``n_pcs`` the number of PCs kept and, for a list
        of speakers, the names used (the audio-visual speaker first).

    Raises
    ------
    FacelabError
        Speakers the corpus lacks; the AV speaker without ``neutral.c3d`` or without any usable
        trajectories; ids the AV speaker does not have.
    """
    report = progress or no_progress
    params = CodebookParams() if params is None else params
    corpus = read_corpus(corpus_dir)
    layout = read_markers(corpus.markers_path)
    names, speech = layout.names, layout.speech_indices
    used_speakers = _speakers(corpus, params.speakers)
    ids = tuple(corpus.train_ids if utterance_ids is None else utterance_ids)
    unknown = [u for u in ids if u not in corpus.speakers.get(corpus.av_speaker, ())]
    if unknown or not ids:
        raise FacelabError(f"the audio-visual speaker {corpus.av_speaker!r} has no utterances "
                           f"{', '.join(unknown) or '(none given)'}", path=corpus.path, field="utterance_ids")
    neutral = _neutral(corpus, names)
    notes: list[str] = []
    loaded: list[tuple[str, Alignment, Audio, np.ndarray]] = []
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
        params.n_pcs, 3 * len(speech)), center=False)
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
    similarity = visual_similarity(codebook, v=params.v)
    report(1.0, "done")
    settings = replace(params, n_pcs=pca.n_components,
                       speakers=params.speakers if isinstance(params.speakers, str) else used_speakers)
    record = TrainingRecord(utterances=tuple(b.uid for b in blocks), notes=tuple(notes),
                            similarity_scale=similarity.scale,
                            phones_observed=tuple(p for p, o in zip(PHONES, similarity.observed) if o))
    return TrainedModel(pca=pca, codebook=codebook, similarity=similarity.matrix, phones=PHONES,
                        layout_names=names, speech_indices=speech, neutral_mm=neutral,
                        settings=settings, record=record, fps=float(corpus.fps))


# --- the model file ------------------------------------------------------------------------

def save_model(model: TrainedModel, path: str | PathLike) -> Path:
    """Write ``PATH.json`` and ``PATH.npz`` (a ``.json`` / ``.npz`` suffix is dropped first);
    return the json path."""
    arrays = {f"codebook_{n}": np.asarray(getattr(model.codebook, n)) for n in _CODEBOOK_ARRAYS}
    arrays |= {f"pca_{n}": np.asarray(getattr(model.pca, n)) for n in _PCA_ARRAYS}
    arrays |= {"similarity": model.similarity, "speech_indices": np.asarray(model.speech_indices),
               "neutral_mm": model.neutral_mm}
    params = model.settings.to_json() | {"locations": N_LOCATIONS,
                                         "speakers": list(model.codebook.speakers)}
    header = {"fps": model.fps, "phones": list(model.phones), "layout_names": list(model.layout_names),
              "speakers": list(model.codebook.speakers), "max_context": MAX_CONTEXT,
              "pca_total_variance": model.pca.total_variance,
              "params": params | model.record.to_json()}
    return write_json_with_arrays(path, MODEL_KIND, header, arrays)


def load_model(path: str | PathLike) -> TrainedModel:
    """Read a model written by :func:`save_model` (give PATH, PATH.json or PATH.npz).

    Raises
    ------
    FacelabError
        Missing or unreadable files, another format kind or a newer major version, arrays that
        do not match the header, a missing or bad key (named as the field).
    """
    header, arrays = read_json_with_arrays(path, MODEL_KIND, what="model file")
    header_path, _ = pair_paths(path)
    if not isinstance(header["params"] if "params" in header else None, dict):
        raise FacelabError("is missing or not an object", path=header_path, field="params")
    settings = CodebookParams.from_json(header["params"], path=header_path)
    record = TrainingRecord.from_json(header["params"], path=header_path)
    try:
        codebook = Codebook(**{n: arrays[f"codebook_{n}"] for n in _CODEBOOK_ARRAYS},
                            speakers=tuple(header["speakers"]))
        pca = PCAModel(**{n: arrays[f"pca_{n}"] for n in _PCA_ARRAYS},
                       total_variance=float(header["pca_total_variance"]))
        fps = float(header["fps"])
        phones, names = tuple(header["phones"]), tuple(header["layout_names"])
        similarity, speech, neutral = arrays["similarity"], arrays["speech_indices"], arrays["neutral_mm"]
    except (KeyError, TypeError, ValueError) as exc:
        raise FacelabError(f"is incomplete: {exc} is missing or malformed", path=header_path) from None
    return TrainedModel(pca=pca, codebook=codebook, similarity=similarity, phones=phones,
                        layout_names=names, speech_indices=speech, neutral_mm=neutral,
                        settings=settings, record=record, fps=fps)
