"""Training corpus folders (FORMATS.md §6).

Consumes a folder with ``corpus.toml``, one sub-folder per speaker holding ``<id>.wav`` +
``<id>.txt`` (+ optional ``<id>.TextGrid`` and ``<id>.c3d``), ``neutral.c3d`` for the
audio-visual speaker, and optional ``train.txt`` / ``test.txt``; produces :class:`Corpus`.
Writes the manifest and the split files. Audio contents and TextGrids are not read here
(``pipeline.study.validate`` does that); this module checks the structure.

Names become paths, so they are contained: speaker folders, ``av_speaker``, utterance ids (the
stems of the ``.wav`` files) and the ids of the split files follow
:data:`pipeline.formats.common.ID_RULE`, and ``markers`` must lead to a file inside the corpus.
Hidden files and folders (a leading ``.``, e.g. an atomic write's ``.NAME.XXXX.tmp.wav``) are
not part of the corpus and are ignored.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import tomli_w

from pipeline.core.atomic import write_text_atomic
from pipeline.core.errors import FacelabError
from pipeline.formats.common import (
    ID_RULE,
    check_id,
    format_string,
    get_field,
    is_valid_id,
    load_toml,
    read_text_file,
    resolve_manifest_path,
)

KIND = "corpus"
MANIFEST = "corpus.toml"
NEUTRAL = "neutral"
TEST_FRACTION = 0.25
PHONE_SETS = ("tr29",)


@dataclass(frozen=True)
class UtterancePaths:
    """Where one utterance's files are (or would be); TextGrid and C3D are optional."""
    wav: Path
    txt: Path
    textgrid: Path
    c3d: Path

    @property
    def has_textgrid(self) -> bool:
        return self.textgrid.is_file()

    @property
    def has_c3d(self) -> bool:
        return self.c3d.is_file()


@dataclass(frozen=True)
class Corpus:
    """A checked corpus folder.

    Attributes
    ----------
    speakers : speaker -> sorted utterance ids (stems of its ``.wav`` files).
    train_ids, test_ids : the split of the audio-visual speaker's ids (``train.txt`` /
        ``test.txt``, or the last 25 % of the sorted ids as test when they are absent).
    markers_path : the layout of the ``.c3d`` files, resolved.
    fps : frame rate of every ``.c3d``, Hz.
    """
    path: Path
    language: str
    phone_set: str
    av_speaker: str
    markers_path: Path
    fps: float
    speakers: dict[str, tuple[str, ...]]
    train_ids: tuple[str, ...]
    test_ids: tuple[str, ...]

    def utterance_paths(self, speaker: str, uid: str) -> UtterancePaths:
        """The wav / txt / TextGrid / c3d paths of utterance ``uid`` of ``speaker``.

        Raises
        ------
        FacelabError
            ``speaker`` or ``uid`` is not a valid name (it would lead outside the corpus).
        """
        check_id(speaker, what="speaker", path=self.path)
        check_id(uid, what="utterance id", path=self.path / speaker)
        base = self.path / speaker / uid
        return UtterancePaths(wav=base.with_suffix(".wav"), txt=base.with_suffix(".txt"),
                              textgrid=base.with_suffix(".TextGrid"), c3d=base.with_suffix(".c3d"))

    def transcript(self, uid: str, *, speaker: str | None = None) -> str:
        """The transcript of ``uid`` (UTF-8, one line), from ``speaker`` (default: the AV speaker)."""
        path = self.utterance_paths(speaker or self.av_speaker, uid).txt
        return read_text_file(path).strip()


def default_split(ids: tuple[str, ...] | list[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(train, test): the last 25 % of the sorted ids (rounded half up) are the test set."""
    ids = sorted(ids)
    n_test = int(len(ids) * TEST_FRACTION + 0.5)
    return tuple(ids[:len(ids) - n_test]), tuple(ids[len(ids) - n_test:])


def read_split_file(path: Path) -> tuple[str, ...]:
    """Utterance ids of a split file, one per line (blank lines ignored; each a valid id)."""
    ids = [line.strip() for line in read_text_file(path).splitlines() if line.strip()]
    for number, uid in enumerate(ids, start=1):
        check_id(uid, what="utterance id", path=path, field=f"id {number}")
    if len(set(ids)) != len(ids):
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        raise FacelabError(f"lists {', '.join(repeated)} more than once", path=path)
    return tuple(ids)


def _speaker_ids(folder: Path) -> tuple[tuple[str, ...], list[FacelabError]]:
    """Sorted stems of the ``.wav`` files that have their ``.txt``; one error per one that has
    not or whose stem is not a valid id. Hidden files (temporary files of atomic writes) are skipped."""
    ids, errors = [], []
    for wav in sorted(folder.glob("*.wav")):
        if wav.name.startswith("."):
            continue
        if not is_valid_id(wav.stem):
            errors.append(FacelabError(f"utterance id {wav.stem!r} is not a valid name: use {ID_RULE}",
                                       path=wav))
        elif wav.with_suffix(".txt").is_file():
            ids.append(wav.stem)
        else:
            errors.append(FacelabError(f"has no transcript {wav.stem}.txt", path=wav))
    return tuple(ids), errors


def check_corpus(folder: str | PathLike) -> tuple[Corpus | None, list[FacelabError]]:
    """Check a corpus folder's structure, collecting every problem (see :func:`read_corpus`)."""
    folder = Path(folder)
    manifest = folder / MANIFEST
    errors: list[FacelabError] = []
    try:
        data = load_toml(manifest, kind=KIND)
        language = get_field(data, "language", str, path=manifest)
        phone_set = get_field(data, "phone_set", str, path=manifest)
        if phone_set not in PHONE_SETS:
            raise FacelabError(f"is {phone_set!r}; this facelab knows {', '.join(PHONE_SETS)}",
                               path=manifest, field="phone_set")
        av = check_id(get_field(data, "av_speaker", str, path=manifest), what="speaker",
                      path=manifest, field="av_speaker")
        markers = get_field(data, "markers", str, path=manifest)
        markers_path = resolve_manifest_path(folder, markers, path=manifest, field="markers",
                                             suffixes=(".toml",), inside=folder)
        fps = get_field(data, "fps", float, path=manifest)
        if fps <= 0:
            raise FacelabError(f"is {fps}; expected a rate > 0 Hz", path=manifest, field="fps")
    except FacelabError as exc:
        return None, [exc]
    if not markers_path.is_file():
        errors.append(FacelabError(f"refers to {markers!r}, which does not exist", path=manifest,
                                   field="markers"))
    if not (folder / av).is_dir():
        errors.append(FacelabError(f"names {av!r}, but there is no folder {av}/", path=manifest,
                                   field="av_speaker"))
    elif not (folder / av / f"{NEUTRAL}.c3d").is_file():
        errors.append(FacelabError(f"the audio-visual speaker {av!r} has no {NEUTRAL}.c3d",
                                   path=folder / av))
    speakers: dict[str, tuple[str, ...]] = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if not is_valid_id(sub.name):
            errors.append(FacelabError(f"speaker folder {sub.name!r} is not a valid name: use {ID_RULE}",
                                       path=sub))
            continue
        speakers[sub.name], missing = _speaker_ids(sub)
        errors += missing
    errors += _check_transcripts(folder, speakers)
    av_ids = speakers.get(av, ())
    splits = {}
    for name in ("train", "test"):
        split_path = folder / f"{name}.txt"
        if split_path.is_file():
            try:
                splits[name] = read_split_file(split_path)
            except FacelabError as exc:
                errors.append(exc)
                continue
            unknown = [i for i in splits[name] if i not in av_ids]
            if unknown:
                errors.append(FacelabError(f"lists ids the audio-visual speaker {av!r} does not have: "
                                           f"{', '.join(unknown)}", path=split_path))
    if "train" in splits and "test" in splits and set(splits["train"]) & set(splits["test"]):
        both = sorted(set(splits["train"]) & set(splits["test"]))
        errors.append(FacelabError(f"ids in both train.txt and test.txt: {', '.join(both)}", path=folder))
    if errors:
        return None, errors
    train, test = default_split(av_ids)
    if "train" in splits or "test" in splits:
        test = splits.get("test", tuple(i for i in av_ids if i not in splits.get("train", ())))
        train = splits.get("train", tuple(i for i in av_ids if i not in test))
    return Corpus(path=folder, language=language, phone_set=phone_set, av_speaker=av,
                  markers_path=markers_path, fps=fps, speakers=speakers, train_ids=train,
                  test_ids=test), []


def _check_transcripts(folder: Path, speakers: dict[str, tuple[str, ...]]) -> list[FacelabError]:
    """The same utterance id must mean the same text for every speaker."""
    errors: list[FacelabError] = []
    first: dict[str, tuple[str, str]] = {}  # utterance id -> (speaker, transcript) first seen
    for speaker, ids in speakers.items():
        for uid in ids:
            txt = folder / speaker / f"{uid}.txt"
            try:
                text = " ".join(read_text_file(txt).split())
            except FacelabError as exc:
                errors.append(exc)
                continue
            if not text:
                errors.append(FacelabError("is empty; expected the transcript", path=txt))
            elif uid in first and first[uid][1] != text:
                errors.append(FacelabError(f"says {text!r} but {first[uid][0]}/{uid}.txt says "
                                           f"{first[uid][1]!r} (the same id must be the same sentence)",
                                           path=txt))
            first.setdefault(uid, (speaker, text))
    return errors


def read_corpus(folder: str | PathLike) -> Corpus:
    """Read and check a corpus folder; raise the first problem.

    Raises
    ------
    FacelabError
        Missing or bad ``corpus.toml``; no folder or no ``neutral.c3d`` for ``av_speaker``; a
        ``.wav`` without its ``.txt``; transcripts that differ between speakers; split ids that
        the audio-visual speaker does not have.
    """
    corpus, errors = check_corpus(folder)
    if corpus is None:  # check_corpus returns no corpus exactly when it found errors
        raise errors[0]
    return corpus


def write_corpus_manifest(folder: str | PathLike, *, av_speaker: str, fps: float,
                          markers: str = "markers.toml", language: str = "tr",
                          phone_set: str = "tr29") -> Path:
    """Write ``corpus.toml`` into ``folder`` (atomically); return its path."""
    path = Path(folder) / MANIFEST
    check_id(av_speaker, what="speaker", path=path, field="av_speaker")
    if not fps > 0:
        raise FacelabError(f"is {fps}; expected a rate > 0 Hz", path=path, field="fps")
    data = {"format": format_string(KIND), "language": language, "phone_set": phone_set,
            "av_speaker": av_speaker, "markers": markers, "fps": float(fps)}
    write_text_atomic(path, tomli_w.dumps(data))
    return path


def write_split(folder: str | PathLike, *, train_ids, test_ids) -> None:
    """Write ``train.txt`` and ``test.txt`` (one id per line) into ``folder``, atomically."""
    train_ids, test_ids = tuple(train_ids), tuple(test_ids)
    for uid in (*train_ids, *test_ids):
        check_id(uid, what="utterance id", path=folder)
    overlap = sorted(set(train_ids) & set(test_ids))
    if overlap:
        raise FacelabError(f"ids in both train and test: {', '.join(overlap)}", path=folder)
    for name, ids in (("train", train_ids), ("test", test_ids)):
        write_text_atomic(Path(folder) / f"{name}.txt", "".join(f"{i}\n" for i in ids))
