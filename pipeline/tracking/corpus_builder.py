"""Cut tracked takes into utterances and write a training corpus (FORMATS.md §6).

Consumes recording folders (FORMATS.md §3), their head-frame trajectories ``NAME.c3d`` written
by :mod:`pipeline.tracking.take_tracking`, and optionally folders of audio-only speakers; produces a
corpus folder: ``corpus.toml``, ``markers.toml``, the audio-visual speaker's ``uNNN.wav``,
``.txt`` and ``.c3d`` (frame k at k / fps of the utterance's audio) and ``neutral.c3d``, each
audio-only speaker's ``.wav`` and ``.txt``, and ``train.txt`` / ``test.txt`` (the default rule
of FORMATS.md §6: the last 25 % of the sorted ids are the test set).
"""
from __future__ import annotations

import shutil
from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np
import soundfile as sf

from pipeline.core.atomic import atomic_folder, atomic_path, write_text_atomic
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel, no_progress
from pipeline.formats.corpus import default_split, read_corpus, write_corpus_manifest, write_split
from pipeline.formats.recording import read_recording
from pipeline.formats.trajectories import Trajectories, read_c3d, write_c3d


def sample_at(positions_mm: np.ndarray, rate_hz: float, times_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of (K, M, 3) trajectories (frame k at k / rate) at ``times_s``.

    A time whose two neighbouring frames are not both present is NaN (gaps are never bridged).
    """
    pos = np.asarray(positions_mm, dtype=float)
    x = np.asarray(times_s, dtype=float) * rate_hz
    x = np.where(np.abs(x - np.rint(x)) < 1e-6, np.rint(x), x)     # on a frame: take it exactly
    i0 = np.clip(np.floor(x).astype(int), 0, len(pos) - 1)
    i1 = np.clip(i0 + 1, 0, len(pos) - 1)
    frac = (x - i0)[:, None, None]
    out = np.where(frac == 0, pos[i0], (1 - frac) * pos[i0] + frac * pos[i1])
    out[(x < 0) | (x > len(pos) - 1)] = np.nan
    return out


def _write_wav(path: Path, audio: np.ndarray, rate: int) -> None:
    with atomic_path(path) as tmp:
        sf.write(str(tmp), audio, rate, subtype="PCM_16")


def _cut_take(folder: Path, rec, tracks: Path, out: Path, seen: dict, report) -> tuple[str, float]:
    name = Path(rec.folder).name
    c3d_path = tracks / f"{name}.c3d"
    if not c3d_path.is_file():
        raise FacelabError("no head-frame trajectories for this take; run `facelab track` "
                           f"first (looked for {c3d_path})", path=rec.folder)
    traj = read_c3d(c3d_path)
    audio, rate = sf.read(str(rec.audio_path), dtype="float32", always_2d=False)
    speaker = rec.manifest.speaker
    (out / speaker).mkdir(parents=True, exist_ok=True)
    for u in rec.utterances:
        if u.id in seen:
            raise FacelabError(f"utterance id '{u.id}' appears in two takes ({seen[u.id]} and "
                               f"{name})", path=rec.folder / "utterances.csv")
        seen[u.id] = name
        a, b = int(round(u.start_s * rate)), int(round(u.end_s * rate))
        _write_wav(out / speaker / f"{u.id}.wav", audio[a:b], rate)
        write_text_atomic(out / speaker / f"{u.id}.txt", u.text.strip() + "\n")
        n = int(np.ceil((b - a) / rate * traj.rate_hz))
        times = u.start_s + np.arange(n) / traj.rate_hz
        write_c3d(Trajectories(traj.labels, sample_at(traj.positions_mm, traj.rate_hz, times),
                               traj.rate_hz), out / speaker / f"{u.id}.c3d")
    return speaker, traj.rate_hz


def _audio_only_speakers(folders) -> list[Path]:
    speakers = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            raise FacelabError("is not a folder", path=folder)
        if any(folder.glob("*.wav")):
            speakers.append(folder)
        else:
            speakers.extend(sorted(p for p in folder.iterdir() if p.is_dir() and any(p.glob("*.wav"))))
    return speakers


def _tracks_dirs(recording_dirs: Sequence[str | PathLike],
                 tracks_dir: str | PathLike | Sequence[str | PathLike] | None) -> list[Path]:
    """The folder holding ``NAME.c3d`` of each take: ``tracks_dir`` for all of them, one folder
    per take, or (None) each take's recording folder itself."""
    if tracks_dir is None:
        return [Path(d) for d in recording_dirs]
    if isinstance(tracks_dir, (str, PathLike)):
        return [Path(tracks_dir)] * len(recording_dirs)
    tracks = [Path(d) for d in tracks_dir]
    if len(tracks) != len(recording_dirs):
        raise FacelabError(f"{len(tracks)} tracks folders for {len(recording_dirs)} recording "
                           "folders; give one, or one per take", field="tracks_dir")
    return tracks


def build_corpus(recording_dirs: Sequence[str | PathLike], out: str | PathLike, *,
                 tracks_dir: str | PathLike | Sequence[str | PathLike] | None = None,
                 audio_only=(), overwrite: bool = False,
                 progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Path:
    """Write a corpus from tracked takes (see the module docstring); return its path.

    Parameters
    ----------
    recording_dirs
        Recording folders of the audio-visual speaker, each with ``utterances.csv``.
    out
        Corpus folder to create (refused when it exists, unless ``overwrite``).
    tracks_dir
        Where ``facelab track`` wrote each take's ``NAME.c3d``: one folder for every take, or a
        sequence of one folder per take (a study's caller gives its ``results/tracking``);
        None: each take's recording folder itself.
    audio_only
        Speaker folders (``uNNN.wav`` + ``uNNN.txt``) or folders of speaker folders.
    """
    report = progress or no_progress
    out = Path(out).resolve()
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FacelabError("the corpus folder exists and is not empty (use --force to replace it)",
                           path=out)
    if not recording_dirs:
        raise FacelabError("no recording folders given")
    tracks_dirs = _tracks_dirs(recording_dirs, tracks_dir)
    with atomic_folder(out) as work:
        recs = [read_recording(d) for d in recording_dirs]
        speakers = {r.manifest.speaker for r in recs}
        if len(speakers) != 1:
            raise FacelabError(f"the takes have several speakers ({', '.join(sorted(speakers))}); "
                               "a corpus has one audio-visual speaker")
        seen: dict = {}
        fps = 30.0
        for i, (folder, rec, tracks) in enumerate(zip(recording_dirs, recs, tracks_dirs)):
            check_cancel(cancel)
            av, fps = _cut_take(Path(folder), rec, tracks, work, seen, report)
            report(0.8 * (i + 1) / len(recs), f"cutting {Path(rec.folder).name}")
        _write_neutral(recs[0], tracks_dirs[0], work / av)
        shutil.copyfile(recs[0].markers_path, work / "markers.toml")
        for spk in _audio_only_speakers(audio_only):
            check_cancel(cancel)
            if spk.name == av:
                raise FacelabError("an audio-only speaker has the audio-visual speaker's name",
                                   path=spk)
            shutil.copytree(spk, work / spk.name,
                            ignore=lambda d, names: [n for n in names if not n.endswith(
                                (".wav", ".txt", ".TextGrid"))])
        write_corpus_manifest(work, av_speaker=av, fps=fps, markers="markers.toml")
        train, test = default_split(sorted(seen))
        write_split(work, train_ids=train, test_ids=test)
        report(0.99, "checking")
        read_corpus(work)
    report(1.0, "done")
    return out


def _write_neutral(rec, tracks: Path, folder: Path) -> None:
    """neutral.c3d: the head-frame positions at the first take's neutral frame."""
    traj = read_c3d(tracks / f"{Path(rec.folder).name}.c3d")
    t = float(rec.frame_times_s[int(rec.manifest.neutral_frame)].mean())
    frame = sample_at(traj.positions_mm, traj.rate_hz, np.array([t]))
    if not np.isfinite(frame).all():
        k = int(np.argmax(np.isfinite(traj.positions_mm).all(axis=(1, 2))))
        frame = traj.positions_mm[k:k + 1]
    write_c3d(Trajectories(traj.labels, frame, traj.rate_hz), folder / "neutral.c3d")
