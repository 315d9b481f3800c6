"""Codebook construction: contexts, locations, interpolation, multi-speaker matching."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.codebook.context_codebook import (
    MAX_CONTEXT,
    PHONES,
    SILENCE_INDEX,
    assemble_codebook,
    av_entries,
    context_windows,
    interpolate_frames,
    location_times,
    match_phones,
    phone_indices,
    speaker_vectors,
)
from pipeline.core.errors import FacelabError
from pipeline.formats.textgrid import Alignment, Interval


def _alignment(labels, edges):
    return Alignment(tuple(Interval(a, b, p) for a, b, p in zip(edges[:-1], edges[1:], labels)),
                     None, edges[-1])


def test_context_windows_pad_with_silence():
    idx = phone_indices(["a", "b", "c"])
    w = context_windows(idx, context=2)
    assert w.shape == (3, 5)
    assert list(w[0]) == [SILENCE_INDEX, SILENCE_INDEX, idx[0], idx[1], idx[2]]
    assert list(w[2]) == [idx[0], idx[1], idx[2], SILENCE_INDEX, SILENCE_INDEX]
    with pytest.raises(FacelabError, match="'X'"):
        phone_indices(["a", "X"])


def test_locations_and_linear_interpolation(rng):
    t = location_times(np.array([0.0, 1.0]), np.array([1.0, 3.0]), n_locations=5)
    np.testing.assert_allclose(t[1], [1.2, 1.6, 2.0, 2.4, 2.8])
    values = rng.normal(size=(10, 3))
    values[4] = np.nan                                  # a frame with missing markers is skipped
    got = interpolate_frames(values, rate_hz=10.0, times_s=np.array([0.25, 0.45]))
    np.testing.assert_allclose(got[0], 0.5 * (values[2] + values[3]))
    np.testing.assert_allclose(got[1], values[3] + 0.75 * (values[5] - values[3]))


def test_av_entries_zero_silence_and_lsf_at_locations(rng):
    labels = ["sil", "m", "a", "sil"]
    alignment = _alignment(labels, [0.0, 0.3, 0.4, 0.6, 1.0])
    pcs = rng.normal(size=(31, 4))
    asked = []

    def lsf_at(times):
        asked.append(times)
        return np.repeat(times[:, None], 18, axis=1)

    block = av_entries("u1", alignment, pcs, lsf_at, rate_hz=30.0)
    assert block.contexts.shape == (4, 2 * MAX_CONTEXT + 1)
    assert np.all(block.visual_pcs[[0, 3]] == 0)
    np.testing.assert_allclose(block.visual_pcs[1, 2], interpolate_frames(pcs, rate_hz=30.0,
                                                                         times_s=np.array([0.35]))[0])
    np.testing.assert_allclose(block.lsf[2, :, 0], [0.42, 0.46, 0.5, 0.54, 0.58])


def test_other_speakers_matched_by_sequence_alignment():
    ref, other = match_phones(("sil", "a", "sp", "b", "a", "sil"), ("sil", "a", "b", "e", "a", "sil"))
    assert list(zip(ref, other)) == [(0, 0), (1, 1), (3, 2), (4, 4), (5, 5)]
    av = av_entries("u1", _alignment(["sil", "a", "sp", "b", "sil"], [0, .2, .3, .35, .45, .7]),
                    np.zeros((25, 2)), lambda t: np.zeros((t.size, 18)), rate_hz=30.0)
    other_al = _alignment(["sil", "a", "b", "sil"], [0, .3, .5, .6, 1.0])
    entries, lsf = speaker_vectors(av, other_al, lambda t: np.repeat(t[:, None], 18, axis=1))
    assert list(entries) == [0, 1, 3, 4]
    np.testing.assert_allclose(lsf[2, :, 0], location_times(np.array([.5]), np.array([.6]))[0])
    cb = assemble_codebook([av], [(0, 1, entries, lsf)], speakers=("spk01", "spk02"))
    assert cb.n_entries == 5 and cb.audio_lsf.shape == (5 * 5 + 4 * 5, 18)
    assert cb.vectors_per_speaker() == {"spk01": 25, "spk02": 20}
    for j in range(cb.n_entries):                       # rows of each entry are contiguous
        rows = slice(cb.entry_start[j], cb.entry_start[j + 1])
        assert np.all(cb.audio_entry[rows] == j)
    assert cb.entry_start[3] - cb.entry_start[2] == 5   # 'sp' was not matched: only spk01
    assert cb.n_context_phones(0) == 4                  # sil, a, sp, b
    assert cb.n_context_phones(1) == 5
    assert PHONES[cb.centre[3]] == "b"
