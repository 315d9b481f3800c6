"""HMM phone models (pipeline/speech/hmm.py): forward-backward against brute force, topology, training,
mixture splitting and the model file."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.speech.hmm import (
    MODELS,
    TrainingUtterance,
    build_network,
    flat_start,
    forward_backward,
    forward_backward_log,
    load_hmm,
    network_matrix,
    save_hmm,
    split_mixtures,
    train_hmm,
)


def _random_chain(rng, n: int = 4) -> np.ndarray:
    """A left-to-right network with self loops, steps and one skip, exit from the last two."""
    a = np.zeros((n, n + 1))
    for i in range(n):
        allowed = [i, i + 1] + ([i + 2] if i + 2 <= n else [])
        a[i, allowed] = rng.uniform(0.2, 1.0, len(allowed))
        a[i] /= a[i].sum()
    return a


def _brute_force(log_b: np.ndarray, a: np.ndarray):
    t_len, n = log_b.shape
    total, gamma, counts = 0.0, np.zeros((t_len, n)), np.zeros_like(a)
    for path in itertools.product(range(n), repeat=t_len - 1):
        path = (0,) + path
        p = a[path[-1], n] * np.exp(sum(log_b[t, s] for t, s in enumerate(path)))
        for s, r in zip(path[:-1], path[1:]):
            p *= a[s, r]
        if p == 0:
            continue
        total += p
        for t, s in enumerate(path):
            gamma[t, s] += p
        for s, r in zip(path[:-1], path[1:]):
            counts[s, r] += p
        counts[path[-1], n] += p
    return gamma / total, counts / total, np.log(total)


def test_forward_backward_matches_brute_force_on_a_tiny_hmm(rng):
    a = _random_chain(rng)
    log_b = rng.normal(-50, 3, (6, 4))          # far from 0: the scaling must cope
    gamma, counts, log_p = forward_backward(log_b, a)
    g_ref, c_ref, lp_ref = _brute_force(log_b, a)
    np.testing.assert_allclose(gamma, g_ref, atol=1e-12)
    np.testing.assert_allclose(counts, c_ref, atol=1e-12)
    assert log_p == pytest.approx(lp_ref, rel=1e-12)
    np.testing.assert_allclose(gamma.sum(1), 1.0)
    g_log, c_log, lp_log = forward_backward_log(log_b, a)
    np.testing.assert_allclose(g_log, g_ref, atol=1e-12)
    np.testing.assert_allclose(c_log, c_ref, atol=1e-12)
    assert lp_log == pytest.approx(lp_ref, rel=1e-12)


def test_scaled_forward_backward_survives_disagreeing_past_and_future(rng):
    # The first frames insist on the last state, the last frames on the first: the filtered
    # forward mass and the backward mass barely overlap; the result must still be right.
    a = _random_chain(rng, 5)
    log_b = rng.normal(0, 1, (12, 5))
    log_b[:6, 4] += 900.0
    log_b[6:, 0] += 900.0
    gamma, counts, log_p = forward_backward(log_b, a)
    g_ref, c_ref, lp_ref = forward_backward_log(log_b, a)
    assert np.all(np.isfinite(gamma)) and log_p == pytest.approx(lp_ref)
    np.testing.assert_allclose(gamma, g_ref, atol=1e-9)


def test_forward_backward_reports_an_impossible_network():
    a = np.zeros((3, 4))
    a[0, 1] = a[1, 2] = a[2, 3] = 1.0           # strictly 3 frames, no loops
    _, _, log_p = forward_backward(np.zeros((2, 3)), a)
    assert log_p == -np.inf


@pytest.fixture
def tiny_hmm():
    x = np.random.default_rng(5).normal(size=(200, 2))
    return flat_start([TrainingUtterance(x, (("a",),))])


def test_network_topology_sil_skip_back_and_skippable_sp(tiny_hmm):
    net = build_network(tiny_hmm, [("a", "b"), ("e",)])
    assert [i[0] for i in net.instances] == ["sil", "a", "b", "sp", "e", "sil"]
    assert net.n_positions == 3 * 5 + 1 and net.min_frames == 2 + 3 * 3 + 2
    sp_row = tiny_hmm.state("sp", 0)
    assert sp_row == tiny_hmm.state("sil", 1)                # tied to sil's middle state
    assert net.states[9] == sp_row
    a = network_matrix(net, tiny_hmm)
    tee = tiny_hmm.sp_transitions[0, 2]
    b_exit = tiny_hmm.transitions[MODELS.index("b"), 3, 4]
    assert a[8, 10] == pytest.approx(b_exit * tee)           # last of "b" straight to "e"
    assert a[8, 9] == pytest.approx(b_exit * (1 - tee))      # or into sp
    assert a[0, 2] > 0 and a[2, 0] > 0                        # sil: skip 1 → 3 and back 3 → 1
    assert a[-1, -1] > 0 and a[:-1, -1].sum() == 0            # exit only from the final sil
    np.testing.assert_allclose(a.sum(1), 1.0)                 # every position's row is stochastic
    without = build_network(tiny_hmm, [("a",), ("e",)], optional_sp=False)
    assert "sp" not in [i[0] for i in without.instances]


def test_unknown_phone_is_refused(tiny_hmm):
    with pytest.raises(FacelabError, match="'x'"):
        build_network(tiny_hmm, [("a", "x")])


def test_split_mixtures_keeps_weights_and_the_mixture_mean(tiny_hmm):
    split = split_mixtures(tiny_hmm, 2)
    assert split.n_mixtures == 2
    np.testing.assert_allclose(split.weights.sum(1), 1.0)
    mixture_mean = (split.weights[..., None] * split.means).sum(1)
    np.testing.assert_allclose(mixture_mean, tiny_hmm.means[:, 0])
    six = split_mixtures(split_mixtures(split, 4), 6)
    assert six.n_mixtures == 6 and np.all(six.weights > 0)
    np.testing.assert_allclose(six.weights.sum(1), 1.0)


def _synthetic_utterances(rng, n: int = 12):
    """Fake 'speech': each phone's three states emit around their own 3-D means."""
    phones = ["a", "b", "e", "k"]
    centres = {m: rng.normal(0, 4, (3, 3)) for m in phones + ["sil"]}
    utts, truth = [], []
    for _ in range(n):
        words = [tuple(str(p) for p in rng.choice(phones, rng.integers(2, 4))) for _ in range(2)]
        seq = ["sil"] + list(words[0]) + list(words[1]) + ["sil"]
        frames, bounds = [], []
        for label in seq:
            for s in range(3):
                frames += [centres[label][s] + rng.normal(0, 1, 3) for _ in range(rng.integers(2, 6))]
            bounds.append(len(frames))
        utts.append(TrainingUtterance(np.array(frames), tuple(words), np.arange(len(frames)) * 0.01 + 0.005))
        truth.append(bounds[:-1])
    return utts, truth


def test_training_raises_the_likelihood_and_recovers_the_segmentation(rng):
    from pipeline.speech.alignment import align_features
    utts, truth = _synthetic_utterances(rng)
    hmm = train_hmm(utts, schedule=((1, 4), (2, 2)))
    passes = [p["log_likelihood_per_frame"] for p in hmm.report["passes"]]
    assert all(b >= a - 1e-6 for a, b in zip(passes[:3], passes[1:4]))   # EM at one mixture
    assert passes[-1] > passes[0] and hmm.n_mixtures == 2
    errors = []
    for u, bounds in zip(utts, truth):
        al = align_features(u.times_s, u.features, hmm, u.phones_per_word, duration_s=u.times_s[-1] + 0.005,
                            optional_sp=False)
        assert [iv.label for iv in al.phones] == ["sil", *sum(u.phones_per_word, ()), "sil"]
        errors += [round(iv.end_s * 100) - b for iv, b in zip(al.phones[:-1], bounds)]
    errors = np.abs(errors)
    assert np.mean(errors == 0) >= 0.9 and np.mean(errors <= 1) >= 0.95


def test_model_file_round_trips_and_refuses_another_version(tmp_path, tiny_hmm):
    hmm = split_mixtures(tiny_hmm, 2)
    path = save_hmm(hmm, tmp_path / "model")
    assert path.name == "model.json" and (tmp_path / "model.npz").is_file()
    header = json.loads(path.read_text())
    assert header["format"] == "facelab-hmm/1" and header["models"] == list(MODELS)
    back = load_hmm(path)
    for name in ("means", "variances", "weights", "transitions", "sp_transitions", "variance_floor"):
        np.testing.assert_array_equal(getattr(back, name), getattr(hmm, name))
    assert back.models == hmm.models
    header["format"] = "facelab-hmm/2"
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="facelab-hmm/2"):
        load_hmm(path)
    with pytest.raises(FacelabError, match="does not exist"):
        load_hmm(tmp_path / "absent.json")


def test_model_file_from_before_array_shapes_is_read(tmp_path, tiny_hmm):
    """A header as save_hmm wrote it before the arrays' shapes were listed (and a newer minor
    version) still loads, with the same arrays; its shapes are checked all the same."""
    path = save_hmm(tiny_hmm, tmp_path / "m")
    header = json.loads(path.read_text())
    del header["array_shapes"]
    header["format"] = "facelab-hmm/1.1"
    path.write_text(json.dumps(header))
    back = load_hmm(tmp_path / "m.npz")
    for name in ("means", "variances", "weights", "transitions", "sp_transitions", "variance_floor"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tiny_hmm, name))
    np.savez(tmp_path / "m.npz", means=np.zeros((3, 1, 2)))
    with pytest.raises(FacelabError, match="lacks the model's arrays variances") as info:
        load_hmm(path)
    assert info.value.path == str(tmp_path / "m.npz")


def test_model_file_with_wrong_arrays_is_refused(tmp_path, tiny_hmm):
    path = save_hmm(tiny_hmm, tmp_path / "m.json")
    np.savez(tmp_path / "m.npz", means=np.zeros((3, 1, 2)))
    with pytest.raises(FacelabError, match="m.npz"):
        load_hmm(path)
