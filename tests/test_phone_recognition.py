"""Transcript-free phone recognition: the phone loop, fixed-lag decoding, the bigram file."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.codebook.synthesis import frame_phones
from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError
from pipeline.formats.corpus import read_corpus
from pipeline.formats.phoneset import TR29_LABELS
from pipeline.formats.textgrid import check_alignment, read_textgrid
from pipeline.speech.alignment import viterbi
from pipeline.speech.hmm import state_log_likelihoods
from pipeline.speech.phone_recognition import (
    StreamingRecogniser,
    bigram_from_sequences,
    labels_to_alignment,
    load_bigram,
    loop_network,
    recognise_phones,
    save_bigram,
    train_bigram,
    unit_labels,
)
from tests.fixtures.av_corpus import make_corpus
from tests.fixtures.recognition import features_of, small_setup


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return small_setup(tmp_path_factory.mktemp("phonerec"))


def _features(corpus_dir, speaker, uid):
    paths = read_corpus(corpus_dir).utterance_paths(speaker, uid)
    return features_of(load_audio(paths.wav)), read_textgrid(paths.textgrid)


def _decode(decoder, x, blocks):
    out, first = [], 0
    for size in blocks:
        out += decoder.push(x[first:first + size])
        first += size
    out += decoder.push(x[first:])
    return out + decoder.flush()


def test_block_sizes_never_change_the_decisions(setup, rng):
    corpus_dir, _, hmm = setup
    feats, _ = _features(corpus_dir, "spk01", "u012")
    x = feats.values
    whole = _decode(StreamingRecogniser(hmm), x, [])
    sizes = rng.integers(0, 9, size=x.shape[0] // 3)
    pieces = _decode(StreamingRecogniser(hmm), x, list(sizes))
    assert pieces == whole
    assert [i for i, _ in whole] == list(range(x.shape[0]))


def test_offline_recognition_is_the_streaming_decoder_run_to_the_end(setup):
    corpus_dir, _, hmm = setup
    paths = read_corpus(corpus_dir).utterance_paths("spk02", "u011")
    audio = load_audio(paths.wav)
    offline = recognise_phones(audio, hmm)
    check_alignment(offline)
    feats = features_of(audio)
    streamed = _decode(StreamingRecogniser(hmm), feats.values, [7] * 40)
    expected = labels_to_alignment([lab for _, lab in streamed], feats.times_s, audio.duration_s)
    assert offline == expected


def test_a_long_lookahead_gives_the_exact_viterbi_path_of_the_loop(setup):
    """Against pipeline.speech.alignment.viterbi on the loop network (a start state prepended)."""
    corpus_dir, _, hmm = setup
    feats, _ = _features(corpus_dir, "spk01", "u010")
    x = feats.values
    decoder = StreamingRecogniser(hmm, lookahead_s=0.01 * (x.shape[0] + 1))
    labels = [lab for _, lab in _decode(decoder, x, [50] * 3)]
    net = loop_network(hmm)
    n = net.states.shape[0]
    uniq, inverse = np.unique(net.states, return_inverse=True)
    log_b = np.full((x.shape[0] + 1, n + 1), -np.inf)
    log_b[0, 0] = 0.0
    log_b[1:, 1:] = state_log_likelihoods(hmm, x, uniq)[:, inverse]
    a = np.zeros((n + 1, n + 2))
    a[0, 1:n + 1] = np.exp(net.log_start)
    a[1:, 1:n + 1] = np.exp(net.log_transitions)
    a[:, -1] = 1.0                                   # the path may end anywhere
    path, log_p = viterbi(log_b, a)
    assert np.isfinite(log_p)
    reference = [net.labels[net.position_unit[p - 1]] for p in path[1:]]
    assert labels == reference


def test_each_decision_waits_exactly_the_lookahead(setup):
    corpus_dir, _, hmm = setup
    feats, _ = _features(corpus_dir, "spk01", "u001")
    decoder = StreamingRecogniser(hmm, lookahead_s=0.05)
    assert decoder.lag == 5
    for t in range(20):
        got = decoder.push(feats.values[t:t + 1])
        assert [i for i, _ in got] == ([t - 5] if t >= 5 else [])
    assert [i for i, _ in decoder.flush()] == list(range(15, 20))


def test_recognised_phones_match_the_true_ones_on_unseen_utterances(setup):
    corpus_dir, _, hmm = setup
    corpus = read_corpus(corpus_dir)
    accuracy = []
    for uid in corpus.test_ids:
        feats, truth = _features(corpus_dir, "spk01", uid)
        paths = corpus.utterance_paths("spk01", uid)
        hyp = recognise_phones(load_audio(paths.wav), hmm)
        t = feats.times_s
        lab = lambda al, t=t: np.array([al.phones[i].label for i in frame_phones(al, t)])  # noqa: E731
        same = lambda a: np.where(a == "sp", "sil", a)  # noqa: E731
        accuracy.append(np.mean(same(lab(hyp)) == same(lab(truth))))
    chance = 1.0 / 29
    assert np.mean(accuracy) > 0.6 > 10 * chance


def test_insertion_penalty_trades_segments(setup):
    corpus_dir, _, hmm = setup
    paths = read_corpus(corpus_dir).utterance_paths("spk01", "u012")
    audio = load_audio(paths.wav)
    few = recognise_phones(audio, hmm, insertion_penalty=-60.0)
    many = recognise_phones(audio, hmm, insertion_penalty=20.0)
    assert len(few.phones) < len(many.phones)


def test_bigram_counts_and_probabilities_known_answer():
    labels = ("a", "b", "sil")
    bigram = bigram_from_sequences([["sil", "a", "a", "b", "sil"], ["sil", "b", "sil"]],
                                   labels=labels, smoothing=1.0)
    expected = np.array([[0, 1, 0], [0, 0, 2], [1, 1, 0]])         # repeats merged
    np.testing.assert_array_equal(bigram.counts, expected)
    probs = np.exp(bigram.log_probs)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)
    np.testing.assert_allclose(probs[2], [2 / 5, 2 / 5, 1 / 5])
    assert bigram.utterances == 2


def test_bigram_file_round_trip_and_refusals(tmp_path, setup):
    corpus_dir, _, hmm = setup
    bigram = train_bigram(corpus_dir)
    corpus = read_corpus(corpus_dir)
    assert bigram.labels == TR29_LABELS
    assert bigram.utterances == len(corpus.train_ids) * len(corpus.speakers)
    path = save_bigram(bigram, tmp_path / "phone_bigram")
    assert path.suffix == ".json"
    doc = json.loads(path.read_text())
    assert doc["format"] == "facelab-phone-bigram/1" and len(doc["counts"]) == 31
    back = load_bigram(path)
    np.testing.assert_allclose(back.log_probs, bigram.log_probs)
    paths = [corpus.utterance_paths(s, u).wav for s in corpus.speakers for u in corpus.train_ids]
    raw = [features_of(load_audio(p), cmn=False).values.mean(axis=0) for p in paths]
    np.testing.assert_allclose(back.feature_mean, np.mean(raw, axis=0), rtol=1e-12, atol=1e-12)
    assert back.cmn_prior(hmm.features) is not None              # the same feature settings
    assert back.cmn_prior(dict(hmm.features, n_ceps=12)) is None
    net = loop_network(hmm, bigram=back)
    assert net.labels == unit_labels(hmm)
    doc["format"] = "something/2"
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(FacelabError, match="something/2"):
        load_bigram(tmp_path / "bad.json")
    with pytest.raises(FacelabError, match="does not exist"):
        load_bigram(tmp_path / "missing.json")


def test_train_bigram_counts_only_the_train_split(setup):
    corpus_dir, _, _ = setup
    corpus = read_corpus(corpus_dir)
    train_only = train_bigram(corpus_dir)
    every = train_bigram(corpus_dir, utterance_ids=corpus.train_ids + corpus.test_ids)
    assert every.counts.sum() > train_only.counts.sum()
    seqs = [[iv.label for iv in read_textgrid(corpus.utterance_paths(s, u).textgrid).phones]
            for s in corpus.speakers for u in corpus.train_ids]
    reference = bigram_from_sequences(seqs, labels=TR29_LABELS)
    np.testing.assert_array_equal(train_only.counts, reference.counts)


def test_a_bigram_that_rules_a_phone_out_removes_it(setup):
    corpus_dir, _, hmm = setup
    feats, _ = _features(corpus_dir, "spk01", "u012")
    plain = [lab for _, lab in _decode(StreamingRecogniser(hmm), feats.values, [])]
    speech = [lab for lab in plain if lab not in ("sil", "sp")]
    common = max(set(speech), key=speech.count)
    labels = TR29_LABELS
    counts = np.ones((31, 31))
    counts[:, labels.index(common)] = 0.0                 # nothing is ever followed by it
    bigram = bigram_from_sequences([], labels=labels, smoothing=1e-12)
    bigram = type(bigram)(labels=labels, counts=counts, smoothing=1e-12)
    biased = [lab for _, lab in _decode(StreamingRecogniser(hmm, bigram=bigram, lm_weight=100.0),
                                        feats.values, [])]
    assert common in plain and common not in biased


def test_bad_parameters_are_refused(setup):
    _, _, hmm = setup
    with pytest.raises(FacelabError, match="lookahead_s"):
        StreamingRecogniser(hmm, lookahead_s=-0.1)
    with pytest.raises(FacelabError, match=r"\(F, 39\)"):
        StreamingRecogniser(hmm).push(np.zeros((4, 13)))


def test_workflow_writes_the_train_split_bigram_beside_the_aligner(tmp_path, monkeypatch):
    """pipeline.study.workflow.align_study: results/model/phone_bigram.json loads, carries the HMMs'
    feature settings, and its counts are the label transitions of the train split's new
    TextGrids (counted here by hand), none of the test split's."""
    import functools

    import pipeline.speech.alignment as alignment
    from pipeline.speech.hmm import load_hmm
    from pipeline.speech.phone_recognition import BIGRAM_FILE, bigram_beside
    from pipeline.study.workflow import align_study

    study = tmp_path / "study"
    corpus_dir = make_corpus(study / "corpus", n_utts=6, n_speakers=1, seed=9)
    monkeypatch.setattr(alignment, "align_corpus",     # a short training schedule: fast
                        functools.partial(alignment.align_corpus, schedule=((1, 2),)))
    align_study(study, corpus_dir)
    model_dir = study / "results" / "model"
    bigram = load_bigram(model_dir / BIGRAM_FILE)
    np.testing.assert_array_equal(bigram_beside(model_dir / "codebook").counts, bigram.counts)
    hmm = load_hmm(model_dir / "aligner")
    assert bigram.feature_settings == {k: v for k, v in hmm.features.items()
                                       if k not in ("kind", "cmn")}
    assert bigram.feature_mean.shape == (39,) and np.all(np.isfinite(bigram.feature_mean))
    corpus = read_corpus(corpus_dir)
    index = {lab: i for i, lab in enumerate(bigram.labels)}
    expected = np.zeros((len(index), len(index)))
    for uid in corpus.train_ids:
        labels = [iv.label for iv in read_textgrid(corpus.utterance_paths("spk01", uid).textgrid)
                  .phones]
        merged = [lab for k, lab in enumerate(labels) if k == 0 or lab != labels[k - 1]]
        for a, b in zip(merged, merged[1:]):
            expected[index[a], index[b]] += 1
    assert bigram.utterances == len(corpus.train_ids) < len(corpus.test_ids) + len(corpus.train_ids)
    np.testing.assert_array_equal(bigram.counts, expected)
