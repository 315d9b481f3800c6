"""Training and the model file: on small synthetic corpora written into tmp_path.

The corpora come from :func:`tests.fixtures.av_corpus.make_corpus`: each phone has its own mouth
shape (the b/p/m group shares a lip closure) and its own resonances, so the visual and acoustic
sides are known by construction.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main as cli
from pipeline.codebook.model import MODEL_FORMAT, load_model, save_model, train_model
from pipeline.codebook.params import CodebookParams
from pipeline.core.errors import FacelabError
from pipeline.formats.trajectories import read_c3d
from tests.fixtures.av_corpus import make_corpus


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make_corpus(tmp_path_factory.mktemp("model") / "corpus", n_utts=8, n_speakers=3)


@pytest.fixture(scope="module")
def trained(corpus):
    return train_model(corpus)


def test_training_builds_every_part(corpus, trained):
    cb = trained.codebook
    assert trained.pca.components.shape == (20, 87)
    assert trained.similarity.shape == (31, 31)
    assert cb.speakers == ("spk01", "spk02", "spk03")
    # every training phone occurrence of the AV speaker is an entry (6 train utterances × 15)
    assert cb.n_entries == 6 * 15
    per_speaker = cb.vectors_per_speaker()
    assert per_speaker["spk01"] == cb.n_entries * 5
    # the other voices read the same phones: every phone is matched
    assert per_speaker["spk02"] == per_speaker["spk03"] == per_speaker["spk01"]
    assert trained.record.utterances == tuple(f"u{k:03d}" for k in range(1, 7))
    assert trained.settings == CodebookParams()          # the paper's, 20 PCs kept
    assert 0.0 < trained.pca.cumulative_explained(20) <= 1.0 + 1e-12
    neutral = read_c3d(corpus / "spk01" / "neutral.c3d").positions_mm.mean(axis=0)
    np.testing.assert_allclose(trained.neutral_mm, neutral)


def test_single_speaker_codebook_has_only_the_av_voice(corpus):
    model = train_model(corpus, params=CodebookParams(speakers="av"), utterance_ids=["u001", "u002"])
    assert model.codebook.speakers == ("spk01",)
    assert model.codebook.n_entries == 30
    assert set(model.codebook.entry_utterance) == {"u001", "u002"}


def test_model_file_round_trip(tmp_path, trained):
    path = save_model(trained, tmp_path / "m")
    assert path == tmp_path / "m.json" and (tmp_path / "m.npz").is_file()
    back = load_model(tmp_path / "m")
    for name in ("similarity", "neutral_mm", "speech_indices"):
        np.testing.assert_array_equal(getattr(back, name), getattr(trained, name))
    for name in ("contexts", "visual_pcs", "audio_lsf", "audio_entry", "entry_start",
                 "entry_utterance", "entry_times_s", "audio_speaker", "audio_location"):
        np.testing.assert_array_equal(getattr(back.codebook, name), getattr(trained.codebook, name))
    np.testing.assert_array_equal(back.pca.components, trained.pca.components)
    assert back.settings == trained.settings and back.record == trained.record
    assert (back.phones, back.layout_names, back.fps) == (trained.phones, trained.layout_names,
                                                          trained.fps)
    with np.load(tmp_path / "m.npz", allow_pickle=False) as data:   # no object arrays
        assert all(data[k].dtype != object for k in data.files)
    header = json.loads(path.read_text(encoding="utf-8"))   # the keys models were always saved with
    assert header["format"] == "facelab-model/1"
    assert set(header["params"]) == {
        "context", "top_n", "n_pcs", "w", "v", "gamma_range", "gamma_step", "locations",
        "knot_factor_m", "transition_s", "speakers", "speaker_mode", "similarity_scale",
        "phones_observed", "utterances", "notes"}
    assert header["params"]["speakers"] == ["spk01", "spk02", "spk03"]
    assert header["params"]["speaker_mode"] == "all"


def test_model_of_another_version_is_refused(tmp_path, trained):
    path = save_model(trained, tmp_path / "m")
    header = json.loads(path.read_text())
    header["format"] = "facelab-model/2"
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="facelab-model/2.*version 1"):
        load_model(path)
    header["format"] = MODEL_FORMAT
    header["array_shapes"]["similarity"] = [3, 3]
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="do not match"):
        load_model(path)
    with pytest.raises(FacelabError, match="does not exist"):
        load_model(tmp_path / "nothing")
    header["array_shapes"]["similarity"] = [31, 31]
    header["params"]["top_n"] = 0
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="top_n is 0") as info:
        load_model(path)
    assert (info.value.path, info.value.field) == (str(path), "params.top_n")
    del header["params"]["transition_s"]
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="missing transition_s"):
        load_model(path)


def test_av_speaker_without_trajectories_is_a_clear_error(tmp_path):
    root = make_corpus(tmp_path / "c", n_utts=4, n_speakers=1, with_c3d=False)
    with pytest.raises(FacelabError, match="no usable training utterance.*trajectories"):
        train_model(root)


def test_bad_parameters_are_refused(corpus):
    with pytest.raises(FacelabError, match="spk09"):
        train_model(corpus, params=CodebookParams(speakers=["spk01", "spk09"]))
    with pytest.raises(FacelabError, match="u999"):
        train_model(corpus, utterance_ids=["u999"])


def test_knot_spacing_is_stored_and_used_by_synthesis(corpus):
    """The model's m is the synthesis default: its smoothed PCs are scipy's least-squares
    cubic spline with a knot every m frames over each speech run (silence zero, transitions
    aside), here checked on a speech run far from silence."""
    from scipy.interpolate import make_lsq_spline

    from pipeline.codebook.smoothing import speech_regions
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.textgrid import read_textgrid

    model = train_model(corpus, params=CodebookParams(speakers="av", knot_factor_m=4),
                        utterance_ids=["u001", "u002"])
    assert model.settings.knot_factor_m == 4
    paths = read_corpus(corpus).utterance_paths("spk01", "u008")
    result = synthesize_utterance(model, paths.wav, read_textgrid(paths.textgrid))
    a, b = max(speech_regions(result.speech), key=lambda r: r[1] - r[0])
    x = np.arange(b - a, dtype=float)
    knots = np.concatenate([np.zeros(4), np.arange(4, b - a - 1, 4.0), np.full(4, b - a - 1.0)])
    expected = make_lsq_spline(x, result.pcs_raw[a:b], knots, k=3)(x)
    np.testing.assert_allclose(result.pcs_smoothed[a:b], expected, atol=1e-9)


def test_train_command(corpus, tmp_path, capsys):
    assert cli(["train", str(corpus), "--out", str(tmp_path / "model"), "--speakers", "av",
                "--pcs", "10"]) == 0
    out = capsys.readouterr().out
    assert "context-phones" in out and "spk01" in out and "20 PCs" not in out
    assert load_model(tmp_path / "model").pca.n_components == 10
