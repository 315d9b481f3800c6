"""Training and the model file: on small synthetic corpora written into tmp_path.

:func:`make_corpus` (also used by ``test_synthesis``) writes a corpus whose phones each have
their own mouth shape (the b/p/m group shares a lip closure) and their own resonances (an
all-pole filter driven by noise), so the visual and acoustic sides are known by construction.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile
from scipy.ndimage import gaussian_filter1d
from scipy.signal import lfilter

from app.cli import main as cli
from pipeline.codebook.model import MODEL_FORMAT, load_model, save_model, train_model
from pipeline.core.errors import FacelabError
from pipeline.formats.corpus import write_corpus_manifest, write_split
from pipeline.formats.markers import read_markers
from pipeline.formats.phoneset import TR29_PHONES
from pipeline.formats.textgrid import Alignment, Interval, write_textgrid
from pipeline.formats.trajectories import Trajectories, read_c3d, write_c3d

MARKERS = Path(__file__).resolve().parents[1] / "resources" / "markers.toml"
RATE = 16000
FPS = 30.0


def _world(rng, layout):
    n_speech = len(layout.speech_indices)
    targets = {p: rng.normal(0.0, 2.0, (n_speech, 3)) for p in TR29_PHONES}
    closure = rng.normal(0.0, 2.0, (n_speech, 3))
    for p in ("b", "p", "m"):
        targets[p] = closure + rng.normal(0.0, 0.15, (n_speech, 3))
    targets["sil"] = np.zeros((n_speech, 3))
    targets["sp"] = np.zeros((n_speech, 3))
    formants = {p: np.sort(rng.uniform(300.0, 3800.0, 3)) for p in TR29_PHONES}
    return targets, formants


def _voice(phones, durations, formants, rng, *, shift: float) -> np.ndarray:
    parts = []
    for p, d in zip(phones, durations):
        n = int(round(d * RATE))
        noise = rng.normal(0.0, 1.0, n)
        if p in ("sil", "sp"):
            parts.append(0.001 * noise)
            continue
        a = np.array([1.0])
        for f in formants[p] * shift:
            r, theta = 0.97, 2 * np.pi * f / RATE
            a = np.convolve(a, [1.0, -2 * r * np.cos(theta), r * r])
        y = lfilter([1.0], a, noise)
        parts.append(0.1 * y / np.max(np.abs(y)))
    return np.concatenate(parts)


def _alignment(phones, durations) -> Alignment:
    edges = np.concatenate([[0.0], np.cumsum([round(d * RATE) / RATE for d in durations])])
    return Alignment(phones=tuple(Interval(float(a), float(b), p)
                                  for a, b, p in zip(edges[:-1], edges[1:], phones)),
                     words=None, duration_s=float(edges[-1]))


def make_corpus(root: Path, *, n_utts: int = 8, n_speakers: int = 2, seed: int = 0,
                with_c3d: bool = True, phone_pool=None) -> Path:
    """Write a synthetic corpus (AV speaker spk01 + audio-only spk02 …) and return its folder."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(MARKERS, root / "markers.toml")
    layout = read_markers(root / "markers.toml")
    targets, formants = _world(rng, layout)
    speech = layout.speech_indices
    neutral = layout.neutral_mm
    pool = list(phone_pool or TR29_PHONES)
    ids = [f"u{k + 1:03d}" for k in range(n_utts)]
    speakers = [f"spk{k + 1:02d}" for k in range(n_speakers)]
    for s in speakers:
        (root / s).mkdir(exist_ok=True)
    write_c3d(Trajectories(layout.names, np.repeat(neutral[None], 3, axis=0), FPS),
              root / "spk01" / "neutral.c3d")
    for uid in ids:
        body = list(rng.choice(pool, size=12))
        phones = ["sil"] + body[:6] + ["sp"] + body[6:] + ["sil"]
        for k, s in enumerate(speakers):
            durations = [rng.uniform(0.25, 0.35) if p == "sil" else rng.uniform(0.06, 0.14)
                         for p in phones]
            alignment = _alignment(phones, durations)
            samples = _voice(phones, durations, formants, rng, shift=1.0 + 0.06 * k)
            samples = samples[:int(round(alignment.duration_s * RATE))]
            soundfile.write(root / s / f"{uid}.wav", samples, RATE, subtype="PCM_16")
            (root / s / f"{uid}.txt").write_text(f"cümle {uid}\n", encoding="utf-8")
            write_textgrid(alignment, root / s / f"{uid}.TextGrid")
            if k == 0 and with_c3d:
                t = np.arange(int(np.floor(alignment.duration_s * FPS)) + 1) / FPS
                owner = np.clip(np.searchsorted([iv.start_s for iv in alignment.phones], t,
                                                side="right") - 1, 0, len(phones) - 1)
                disp = gaussian_filter1d(np.stack([targets[phones[o]] for o in owner]), 1.0, axis=0)
                positions = np.repeat(neutral[None], t.shape[0], axis=0)
                positions[:, speech] += disp
                positions[rng.integers(0, t.shape[0]), speech[0]] = np.nan    # a missing sample
                write_c3d(Trajectories(layout.names, positions, FPS), root / s / f"{uid}.c3d")
    write_corpus_manifest(root, av_speaker="spk01", fps=FPS)
    n_test = max(1, n_utts // 4)
    write_split(root, train_ids=ids[:-n_test], test_ids=ids[-n_test:])
    return root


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
    assert trained.params["utterances"] == [f"u{k:03d}" for k in range(1, 7)]
    assert 0.0 < trained.pca.cumulative_explained(20) <= 1.0 + 1e-12
    neutral = read_c3d(corpus / "spk01" / "neutral.c3d").positions_mm.mean(axis=0)
    np.testing.assert_allclose(trained.neutral_mm, neutral)


def test_single_speaker_codebook_has_only_the_av_voice(corpus):
    model = train_model(corpus, speakers="av", utterance_ids=["u001", "u002"])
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
    assert back.params == json.loads(json.dumps(trained.params))
    assert (back.phones, back.layout_names, back.fps) == (trained.phones, trained.layout_names,
                                                          trained.fps)
    with np.load(tmp_path / "m.npz", allow_pickle=False) as data:   # no object arrays
        assert all(data[k].dtype != object for k in data.files)


def test_model_of_another_version_is_refused(tmp_path, trained):
    path = save_model(trained, tmp_path / "m")
    header = json.loads(path.read_text())
    header["format"] = "facelab-model/2"
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="facelab-model/2.*facelab-model/1"):
        load_model(path)
    header["format"] = MODEL_FORMAT
    header["array_shapes"]["similarity"] = [3, 3]
    path.write_text(json.dumps(header))
    with pytest.raises(FacelabError, match="do not match"):
        load_model(path)
    with pytest.raises(FacelabError, match="does not exist"):
        load_model(tmp_path / "nothing")


def test_av_speaker_without_trajectories_is_a_clear_error(tmp_path):
    root = make_corpus(tmp_path / "c", n_utts=4, n_speakers=1, with_c3d=False)
    with pytest.raises(FacelabError, match="no usable training utterance.*trajectories"):
        train_model(root)


def test_bad_parameters_are_refused(corpus):
    with pytest.raises(FacelabError, match="context level"):
        train_model(corpus, context=5)
    with pytest.raises(FacelabError, match="speakers"):
        train_model(corpus, speakers="some")
    with pytest.raises(FacelabError, match="u999"):
        train_model(corpus, utterance_ids=["u999"])
    with pytest.raises(FacelabError, match="knot_factor_m"):
        train_model(corpus, knot_factor_m=0)


def test_knot_spacing_is_stored_and_used_by_synthesis(corpus):
    """The model's m is the synthesis default: its smoothed PCs are scipy's least-squares
    cubic spline with a knot every m frames over each speech run (silence zero, transitions
    aside), here checked on a speech run far from silence."""
    from scipy.interpolate import make_lsq_spline

    from pipeline.codebook.smoothing import speech_regions
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.formats.corpus import read_corpus
    from pipeline.formats.textgrid import read_textgrid

    model = train_model(corpus, speakers="av", utterance_ids=["u001", "u002"], knot_factor_m=4)
    assert model.params["knot_factor_m"] == 4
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
