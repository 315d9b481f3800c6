"""The audio-visual context-phone codebook (the paper's section 3.3), single- or multi-speaker.

Consumes, per training utterance of the audio-visual speaker, its phone alignment
(:class:`~pipeline.formats.textgrid.Alignment`), its audio and its PC trajectory at the video
frames (``pipeline.codebook.pca``), and for every other speaker who read the same utterance id (the
same text) that speaker's alignment and audio; produces a :class:`Codebook`.

Entries.  Every phone occurrence of the audio-visual speaker is one entry: a context-phone
``l_C … l_1 c r_1 … r_C`` with up to :data:`MAX_CONTEXT` = 4 phones of context on each side
(positions beyond the utterance are ``sil``), so the context level C (0–4) can be chosen at
synthesis time. An entry holds :data:`N_LOCATIONS` = 5 feature locations uniformly spaced
within the phone, at relative positions ``(k + ½) / 5`` (k = 0 … 4: 10 %, 30 %, 50 %, 70 %,
90 % of its duration). At each location:

* one visual vector: the 20 PCs linearly interpolated between the two nearest video frames
  (frames with missing PCs are skipped; the AV speaker's ``.c3d`` frame j is at j / fps s);
  ``sil`` entries carry zero PCs (the neutral face), as in the paper;
* one acoustic vector (18 LSFs, 25 ms Hamming frame centred on the location, 16 kHz, order 18:
  :func:`pipeline.speech.lsf.lsf_features`) per speaker: the audio-visual speaker's own, and one for
  every other speaker whose phone sequence of the same utterance matches this phone. The
  other speaker's phones are matched to the AV speaker's by sequence alignment
  (:class:`difflib.SequenceMatcher` on the tr29 labels, so an inserted or dropped ``sp`` or a
  different pronunciation only loses the unmatched phones), and its vectors are taken at the
  same relative positions within its own segment of that phone.

Audio vectors are stored flat (``audio_lsf`` (A, 18)) sorted by entry, with ``entry_start``
(L + 1,) offsets, their location and their speaker, so synthesis gathers an entry's vectors
by slicing.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import SILENCE, TR29_LABELS
from pipeline.formats.textgrid import Alignment

#: Context phones stored on each side of an entry; synthesis uses the first C of them.
MAX_CONTEXT = 4
#: Feature locations per phone, at relative positions (k + ½) / N_LOCATIONS.
N_LOCATIONS = 5
#: The phone labels the codebook indexes (tr29 order, then sil, sp).
PHONES: tuple[str, ...] = TR29_LABELS
SILENCE_INDEX = PHONES.index(SILENCE)
_INDEX = {label: i for i, label in enumerate(PHONES)}


@dataclass(frozen=True)
class Codebook:
    """Context-phone entries with their visual and acoustic vectors.

    Attributes
    ----------
    contexts : (L, 2·MAX_CONTEXT + 1) int, indices into :data:`PHONES`; column MAX_CONTEXT is
        the centre phone, MAX_CONTEXT − i its i-th left neighbour, MAX_CONTEXT + i its i-th right.
    visual_pcs : (L, N_LOC, K) PCs at each location (zero for ``sil`` entries).
    audio_lsf : (A, P) LSFs, radians, sorted by entry.
    audio_entry, audio_location, audio_speaker : (A,) int: entry, location and speaker index
        (into ``speakers``) of each acoustic vector.
    entry_start : (L + 1,) int; entry j's vectors are rows ``entry_start[j]:entry_start[j+1]``.
    entry_utterance : (L,) str, the utterance id each entry comes from.
    entry_times_s : (L, 2) start and end of the phone in the AV speaker's utterance, s.
    speakers : speaker names; index 0 is the audio-visual speaker.
    """
    contexts: np.ndarray
    visual_pcs: np.ndarray
    audio_lsf: np.ndarray
    audio_entry: np.ndarray
    audio_location: np.ndarray
    audio_speaker: np.ndarray
    entry_start: np.ndarray
    entry_utterance: np.ndarray
    entry_times_s: np.ndarray
    speakers: tuple[str, ...]

    @property
    def n_entries(self) -> int:
        return int(self.contexts.shape[0])

    @property
    def n_locations(self) -> int:
        return int(self.visual_pcs.shape[1])

    @property
    def centre(self) -> np.ndarray:
        """(L,) centre phone index of each entry."""
        return self.contexts[:, MAX_CONTEXT]

    def n_context_phones(self, context: int = 3) -> int:
        """Number of distinct context-phones at context level ``context`` (the paper: 4057)."""
        c = check_context(context)
        return int(np.unique(self.contexts[:, MAX_CONTEXT - c:MAX_CONTEXT + c + 1], axis=0).shape[0])

    def vectors_per_speaker(self) -> dict[str, int]:
        """Acoustic vectors each speaker contributed."""
        counts = np.bincount(self.audio_speaker, minlength=len(self.speakers))
        return {s: int(n) for s, n in zip(self.speakers, counts)}


@dataclass(frozen=True)
class EntryBlock:
    """The entries made from one utterance of the audio-visual speaker (before assembly)."""
    uid: str
    contexts: np.ndarray          # (n, 2·MAX_CONTEXT + 1)
    visual_pcs: np.ndarray        # (n, N_LOC, K)
    lsf: np.ndarray               # (n, N_LOC, P), the AV speaker's vectors
    times_s: np.ndarray           # (n, 2) phone start and end
    labels: tuple[str, ...]       # (n,) phone labels, for matching other speakers


def check_context(context) -> int:
    if isinstance(context, bool) or not isinstance(context, (int, np.integer)) \
            or not 0 <= context <= MAX_CONTEXT:
        raise FacelabError(f"context level is {context!r}; expected a whole number 0–{MAX_CONTEXT}",
                           field="context")
    return int(context)


def phone_indices(labels, *, where: str | None = None) -> np.ndarray:
    """Indices into :data:`PHONES` of tr29 labels; FacelabError naming any unknown label."""
    unknown = sorted({label for label in labels if label not in _INDEX})
    if unknown:
        raise FacelabError(f"has phone labels outside tr29: {', '.join(map(repr, unknown))}",
                           path=where, field="phones")
    return np.array([_INDEX[label] for label in labels], dtype=np.int64)


def context_windows(phones: np.ndarray, *, context: int = MAX_CONTEXT) -> np.ndarray:
    """(n, 2C + 1) context-phones of a phone index sequence (n,), padded with ``sil``."""
    phones = np.asarray(phones, dtype=np.int64)
    padded = np.concatenate([np.full(context, SILENCE_INDEX), phones, np.full(context, SILENCE_INDEX)])
    offsets = np.arange(2 * context + 1)
    return padded[np.arange(phones.shape[0])[:, None] + offsets[None]]


def location_times(starts_s: np.ndarray, ends_s: np.ndarray, *,
                   n_locations: int = N_LOCATIONS) -> np.ndarray:
    """(n, N_LOC) times (s) at relative positions (k + ½) / N_LOC within each [start, end]."""
    rel = (np.arange(n_locations) + 0.5) / n_locations
    starts_s, ends_s = np.asarray(starts_s, float), np.asarray(ends_s, float)
    return starts_s[:, None] + (ends_s - starts_s)[:, None] * rel[None]


def interpolate_frames(values: np.ndarray, *, rate_hz: float, times_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of per-frame values (T, K) (frame j at j / rate_hz; NaN rows are
    skipped) at ``times_s`` (any shape) → (*times_s.shape, K); held constant beyond the ends."""
    values = np.asarray(values, dtype=np.float64)
    good = np.all(np.isfinite(values), axis=1)
    if not np.any(good):
        raise FacelabError("has no frame with PCs to interpolate (every frame misses markers)",
                           field="trajectories")
    frame_t = np.flatnonzero(good) / rate_hz
    t = np.asarray(times_s, dtype=np.float64).ravel()
    out = np.stack([np.interp(t, frame_t, values[good, k]) for k in range(values.shape[1])], axis=1)
    return out.reshape(*np.shape(times_s), values.shape[1])


def alignment_arrays(alignment: Alignment) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(labels, starts_s (n,), ends_s (n,)) of an alignment's phones tier."""
    labels = tuple(iv.label for iv in alignment.phones)
    starts = np.array([iv.start_s for iv in alignment.phones], dtype=np.float64)
    ends = np.array([iv.end_s for iv in alignment.phones], dtype=np.float64)
    return labels, starts, ends


def av_entries(uid: str, alignment: Alignment, pcs_frames: np.ndarray, lsf_at, *, rate_hz: float,
               n_locations: int = N_LOCATIONS) -> EntryBlock:
    """The entries of one utterance of the audio-visual speaker.

    Parameters
    ----------
    pcs_frames : (T, K)
        PCs at the video frames (frame j at j / rate_hz s), NaN rows where markers are missing.
    lsf_at : callable
        ``lsf_at(times_s (n,)) -> (n, P)`` LSFs of this utterance's audio centred on the times.
    """
    labels, starts, ends = alignment_arrays(alignment)
    phones = phone_indices(labels, where=uid)
    times = location_times(starts, ends, n_locations=n_locations)
    visual = interpolate_frames(pcs_frames, rate_hz=rate_hz, times_s=times)
    visual[phones == SILENCE_INDEX] = 0.0
    lsf = np.asarray(lsf_at(times.ravel())).reshape(times.shape[0], n_locations, -1)
    return EntryBlock(uid=uid, contexts=context_windows(phones), visual_pcs=visual, lsf=lsf,
                      times_s=np.stack([starts, ends], axis=1), labels=labels)


def match_phones(reference: tuple[str, ...], other: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i_reference, i_other) of phones that a sequence alignment matches (equal labels)."""
    matcher = difflib.SequenceMatcher(None, list(reference), list(other), autojunk=False)
    ref: list[int] = []
    oth: list[int] = []
    for block in matcher.get_matching_blocks():
        ref.extend(range(block.a, block.a + block.size))
        oth.extend(range(block.b, block.b + block.size))
    return np.array(ref, dtype=np.int64), np.array(oth, dtype=np.int64)


def speaker_vectors(block: EntryBlock, alignment: Alignment, lsf_at, *,
                    n_locations: int = N_LOCATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Another speaker's acoustic vectors for the entries of ``block`` (the same utterance).

    Returns
    -------
    entries : (m,) indices into the block's entries that were matched
    lsf : (m, N_LOC, P) that speaker's LSFs at the same relative positions in its own segments
    """
    labels, starts, ends = alignment_arrays(alignment)
    ref, oth = match_phones(block.labels, labels)
    if ref.size == 0:
        return ref, np.zeros((0, n_locations, block.lsf.shape[2]))
    times = location_times(starts[oth], ends[oth], n_locations=n_locations)
    lsf = np.asarray(lsf_at(times.ravel())).reshape(ref.shape[0], n_locations, -1)
    return ref, lsf


def assemble_codebook(blocks: list[EntryBlock], extra: list[tuple[int, int, np.ndarray, np.ndarray]],
                      *, speakers: tuple[str, ...]) -> Codebook:
    """Put the blocks and other speakers' vectors together.

    Parameters
    ----------
    blocks
        One :class:`EntryBlock` per AV utterance, in order.
    extra
        ``(block index, speaker index ≥ 1, entries (m,), lsf (m, N_LOC, P))`` per other-speaker
        utterance, from :func:`speaker_vectors`.
    """
    if not blocks:
        raise FacelabError("no utterance of the audio-visual speaker could be used", field="codebook")
    first = np.cumsum([0] + [b.contexts.shape[0] for b in blocks])
    n_loc = blocks[0].visual_pcs.shape[1]
    entry_parts, loc_parts, spk_parts, lsf_parts = [], [], [], []

    def add(entries: np.ndarray, lsf: np.ndarray, speaker: int) -> None:
        entry_parts.append(np.repeat(entries, n_loc))
        loc_parts.append(np.tile(np.arange(n_loc), entries.shape[0]))
        spk_parts.append(np.full(entries.shape[0] * n_loc, speaker))
        lsf_parts.append(lsf.reshape(entries.shape[0] * n_loc, -1))

    for k, b in enumerate(blocks):
        add(first[k] + np.arange(b.contexts.shape[0]), b.lsf, 0)
    for k, speaker, entries, lsf in extra:
        if entries.size:
            add(first[k] + entries, lsf, speaker)
    audio_entry = np.concatenate(entry_parts)
    order = np.argsort(audio_entry, kind="stable")
    n_entries = int(first[-1])
    return Codebook(
        contexts=np.concatenate([b.contexts for b in blocks]),
        visual_pcs=np.concatenate([b.visual_pcs for b in blocks]),
        audio_lsf=np.concatenate(lsf_parts)[order],
        audio_entry=audio_entry[order],
        audio_location=np.concatenate(loc_parts)[order],
        audio_speaker=np.concatenate(spk_parts)[order],
        entry_start=np.searchsorted(audio_entry[order], np.arange(n_entries + 1)),
        entry_utterance=np.array([b.uid for b in blocks for _ in range(b.contexts.shape[0])], dtype=str),
        entry_times_s=np.concatenate([b.times_s for b in blocks]),
        speakers=tuple(speakers))
