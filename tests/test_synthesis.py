"""Synthesis, eq. 3–8: known answers by hand, and a synthetic corpus end to end."""
from __future__ import annotations

import numpy as np
import pytest

from app.cli import main as cli
from pipeline.codebook.context_codebook import MAX_CONTEXT, PHONES, phone_indices
from pipeline.codebook.model import load_model, train_model
from pipeline.codebook.params import GAMMAS
from pipeline.codebook.pca import displacements_of, to_pcs
from pipeline.codebook.synthesis import (
    context_scores,
    gamma_search,
    perceptual_weights,
    synthesize_utterance,
    top_entries,
    weighted_distances,
)
from pipeline.formats.textgrid import read_textgrid
from pipeline.formats.trajectories import read_c3d
from tests.fixtures.av_corpus import make_corpus


def _ctx(labels):
    return phone_indices(labels)[None]


def test_eq3_scores_on_a_hand_made_codebook():
    n = len(PHONES)
    s = np.full((n, n), 0.5)
    np.fill_diagonal(s, 1.0)
    pad = ["sil"] * (MAX_CONTEXT - 1)
    query = _ctx(pad + ["a", "b", "c"] + pad)
    book = np.concatenate([_ctx(pad + ["a", "b", "c"] + pad),      # identical
                           _ctx(pad + ["e", "b", "c"] + pad),      # left differs
                           _ctx(pad + ["a", "m", "c"] + pad)])     # centre differs
    sc = context_scores(query, book, s, context=1, w=10.0)
    np.testing.assert_allclose(sc[0], [1 + 0.1 + 0.1, 1 + 0.05 + 0.1, 0.5 + 0.1 + 0.1])
    # context 0 sees the centre only; deeper context adds w^-i terms of the padding
    np.testing.assert_allclose(context_scores(query, book, s, context=0)[0], [1, 1, 0.5])
    assert context_scores(query, book, s, context=3)[0, 0] == pytest.approx(1 + 2 * (.1 + .01 + .001))
    assert list(top_entries(sc, 2)[0]) == [0, 1]
    assert list(top_entries(np.array([[1.0, 2.0, 2.0, 0.0]]), 2)[0]) == [1, 2]   # ties: lower index


def test_eq4_eq5_known_answers():
    w = np.array([[0.5, 0.6, 2.0]])
    h = perceptual_weights(w)
    np.testing.assert_allclose(h[0], [1 / 0.1, 1 / 0.1, 1 / (np.pi - 2.0)])
    cand = np.array([[0.5, 0.6, 2.0], [0.6, 0.6, 2.1]])
    np.testing.assert_allclose(weighted_distances(w, cand)[0], [0.0, 10 * 0.1 + 0.1 / (np.pi - 2)])


def test_gamma_search_picks_the_dense_grid_minimiser(rng):
    lsf = np.sort(rng.uniform(0.1, 3.0, (20, 18)), axis=1)
    cand = np.sort(rng.uniform(0.1, 3.0, (40, 18)), axis=1)
    weights, gamma = gamma_search(lsf, cand)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)            # eq. 8 weights sum to 1
    h = perceptual_weights(lsf)
    d = weighted_distances(lsf, cand)
    dense = np.linspace(0.2, 2.0, 1801)

    def error(f, g):                                                # an independent loop
        v = np.exp(-g * (d[f] - d[f].min()))
        return np.sum(h[f] * np.abs(lsf[f] - (v / v.sum()) @ cand))

    for f in range(lsf.shape[0]):
        coarse = [error(f, g) for g in GAMMAS]
        assert error(f, gamma[f]) == pytest.approx(min(coarse), rel=1e-12)   # ties are exact
        best_dense = min(error(f, g) for g in dense)
        assert error(f, gamma[f]) <= 1.02 * best_dense + 1e-12     # the 0.1 steps lose little
        v = np.exp(-gamma[f] * (d[f] - d[f].min()))
        np.testing.assert_allclose(weights[f], v / v.sum(), rtol=1e-9)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make_corpus(tmp_path_factory.mktemp("synth") / "corpus", n_utts=16, n_speakers=2,
                       seed=3)


@pytest.fixture(scope="module")
def model(corpus):
    return train_model(corpus)


def _truth(model, corpus, uid):
    traj = read_c3d(corpus / "spk01" / f"{uid}.c3d")
    pos = traj.positions_mm[:, model.speech_indices]
    return to_pcs(model.pca, displacements_of(pos, model.neutral_mm[model.speech_indices]))


def test_synthesized_test_utterance_correlates_with_its_truth(model, corpus):
    e = model.pca.eigenvalues
    for uid in ("u013", "u014", "u015", "u016"):             # the test split
        truth = _truth(model, corpus, uid)
        result = synthesize_utterance(model, corpus / "spk01" / f"{uid}.wav",
                                      read_textgrid(corpus / "spk01" / f"{uid}.TextGrid"),
                                      n_frames=truth.shape[0])
        assert result.pcs_raw.shape == truth.shape
        assert result.positions_mm.shape == (truth.shape[0], len(model.layout_names), 3)
        keep = result.speech & np.isfinite(truth).all(axis=1)
        cc = np.array([np.corrcoef(truth[keep, k], result.pcs_smoothed[keep, k])[0, 1]
                       for k in range(truth.shape[1])])
        pm = np.sum(e * cc) / np.sum(e)
        assert pm > 0.7, (uid, pm)                            # eq. 10 on an unseen utterance
        first, ramp = int(np.argmax(result.speech)), round(0.2 * 30)   # the 200 ms transition, frames
        assert first > ramp and np.all(result.pcs_smoothed[:first - ramp] == 0)   # silence before it: zero
        np.testing.assert_allclose(result.weights_debug.entry_weights.sum(axis=1), 1.0)
        rigid = np.setdiff1d(np.arange(len(model.layout_names)), model.speech_indices)
        np.testing.assert_allclose(result.positions_mm[:, rigid],
                                   np.broadcast_to(model.neutral_mm[rigid], (truth.shape[0],
                                                                             len(rigid), 3)))


def test_unknown_context_phones_still_synthesize(model, corpus):
    from dataclasses import replace

    al = read_textgrid(corpus / "spk01" / "u013.TextGrid")
    phones = tuple(replace(iv, label="G1") if iv.label not in ("sil", "sp") and k % 3 == 0 else iv
                   for k, iv in enumerate(al.phones))
    result = synthesize_utterance(model, corpus / "spk01" / "u013.wav", replace(al, phones=phones),
                                  params=model.settings.override(top_n=3, context=1))
    assert np.all(np.isfinite(result.pcs_smoothed))


def test_synthesize_command(model, corpus, tmp_path):
    from pipeline.codebook.model import save_model

    save_model(model, tmp_path / "model")
    wav = corpus / "spk02" / "u014.wav"
    assert cli(["synthesize", str(tmp_path / "model"), str(wav), "--textgrid",
                str(wav.with_suffix(".TextGrid")), "--out", str(tmp_path / "out")]) == 0
    traj = read_c3d(tmp_path / "out.c3d")
    assert traj.labels == load_model(tmp_path / "model").layout_names
    rows = (tmp_path / "out.pcs.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,raw_pc1") and len(rows) == traj.positions_mm.shape[0] + 1
    lonely = tmp_path / "lonely.wav"
    lonely.write_bytes(wav.read_bytes())
    assert cli(["synthesize", str(tmp_path / "model"), str(lonely), "--out",
                str(tmp_path / "x")]) == 2                        # neither TextGrid nor text
