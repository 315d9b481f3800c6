"""The visual phoneme similarity matrix (eq. 2), on the demo's articulation model and by hand."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.codebook.context_codebook import PHONES, SILENCE_INDEX, assemble_codebook, av_entries
from pipeline.codebook.pca import fit_pca, to_pcs
from pipeline.codebook.similarity import similarity_matrix, visual_similarity
from pipeline.demo.articulation import phones_from_text, simulate_articulation
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import Alignment, Interval
from pipeline.speech.sentences import load_sentences
from tests.fixtures.av_corpus import MARKERS


@pytest.fixture(scope="module")
def demo_codebook():
    """A codebook of 80 sentences articulated by the demo's face model (no audio needed)."""
    rng = np.random.default_rng(5)
    layout = read_markers(MARKERS)
    blocks, disps, alignments = [], [], []
    for text in load_sentences()[:80]:
        phones = phones_from_text(text, rng=rng)
        times = np.arange(int(phones[-1].end_s * 30) + 1) / 30.0
        motion = simulate_articulation(phones, times_s=times, layout=layout, rng=rng)
        disps.append(motion.displacement_mm[:, layout.speech_indices].reshape(times.size, -1))
        alignments.append(Alignment(tuple(Interval(p.start_s, p.end_s, p.label) for p in phones),
                                    None, phones[-1].end_s))
    pca = fit_pca(np.concatenate(disps), n_components=20, center=False)
    for k, (d, a) in enumerate(zip(disps, alignments)):
        blocks.append(av_entries(f"u{k}", a, to_pcs(pca, d), lambda t: np.zeros((t.size, 18)),
                                 rate_hz=30.0))
    return assemble_codebook(blocks, [], speakers=("spk01",))


def test_matrix_properties(demo_codebook):
    sim = visual_similarity(demo_codebook)
    s = sim.matrix
    assert s.shape == (len(PHONES), len(PHONES))
    np.testing.assert_allclose(s, s.T)
    np.testing.assert_array_equal(np.diag(s), 1.0)
    assert np.all((s > 0) & (s <= 1))
    assert np.all(sim.phone_means[SILENCE_INDEX] == 0)
    off = s[np.triu_indices(len(PHONES), 1)]
    assert np.median(off) == pytest.approx(np.exp(-1), abs=0.02)      # the documented scale
    assert off.min() < 0.1 and off.max() > 0.7                         # a useful dynamic range


def test_lip_closure_and_rounding_are_nearest_on_demo_data(demo_codebook):
    s = visual_similarity(demo_codebook).matrix
    index = {p: i for i, p in enumerate(PHONES)}
    for p in ("b", "p", "m"):
        row = s[index[p]].copy()
        row[index[p]] = -1
        assert PHONES[int(np.argmax(row))] in {"b", "p", "m"}, p
    row = s[index["o"]].copy()
    row[index["o"]] = -1
    assert PHONES[int(np.argmax(row))] in {"O1", "u", "U1"}


def test_eq2_known_answer_and_unobserved_phones():
    means = np.array([[0.0, 0.0], [3.0, 4.0], [np.nan, np.nan]])
    s, scale = similarity_matrix(means, v=10.0, scale=50.0)
    assert scale == 50.0
    assert s[0, 1] == pytest.approx(np.exp(-10 * 5 / 50))
    assert s[2, 2] == 1 and s[2, 0] == 0 and s[0, 2] == 0


def test_every_tr29_phone_is_covered_when_absent_from_the_corpus(demo_codebook):
    keep = ~np.isin(demo_codebook.centre, [PHONES.index("j"), PHONES.index("O1")])
    from dataclasses import replace

    cb = replace(demo_codebook, contexts=demo_codebook.contexts[keep],
                 visual_pcs=demo_codebook.visual_pcs[keep])
    sim = visual_similarity(cb)
    j, o1 = PHONES.index("j"), PHONES.index("O1")
    assert not sim.observed[j] and not sim.observed[o1]
    assert np.all(np.isfinite(sim.matrix)) and np.all(sim.matrix > 0)
    vowels = [PHONES.index(v) for v in ("a", "e", "I1", "i", "o", "u", "U1")]
    np.testing.assert_allclose(sim.phone_means[o1], sim.phone_means[vowels].mean(axis=0))
