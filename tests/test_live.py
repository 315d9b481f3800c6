"""Streaming synthesis (pipeline.live.streaming) and its inputs and takes (pipeline.live.session)."""
from __future__ import annotations

import time
import tomllib

import numpy as np
import pytest
import soundfile

from pipeline.codebook.synthesis import frame_phones, synthesize_utterance
from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError
from pipeline.evaluation.metrics import CorrelationPool, performance_measure
from pipeline.evaluation.report import load_measured
from pipeline.formats.corpus import read_corpus
from pipeline.formats.fap import read_fap
from pipeline.formats.textgrid import read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.live.features import StreamingMfcc, level_db
from pipeline.live.session import InputStatus, LiveSession, VirtualInput, open_input, save_live_take
from pipeline.live.streaming import (
    LiveSynthesizer,
    causal_context_scores,
    frames_to_arrays,
    synthesize_streaming,
    synthesize_transcript_free,
)
from pipeline.mpeg4.fap_encoder import encode_positions
from pipeline.speech.lsf import preemphasize
from pipeline.speech.phone_recognition import labels_to_alignment
from tests.fixtures.recognition import features_of, small_setup


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return small_setup(tmp_path_factory.mktemp("live"))


def _paths(corpus_dir, uid, speaker="spk01"):
    return read_corpus(corpus_dir).utterance_paths(speaker, uid)


class KnownPhones:
    """A recogniser that 'recognises' the true phones of an alignment, without delay."""
    lag = 0

    def __init__(self, alignment, times_s):
        self.labels = [alignment.phones[i].label for i in frame_phones(alignment, times_s)]
        self.times_s = times_s
        self.n = 0

    def push(self, features):
        out = [(self.n + i, self.labels[self.n + i]) for i in range(features.shape[0])]
        self.n += features.shape[0]
        return out

    def flush(self):
        return []


def test_streaming_mfcc_equals_the_offline_features_for_any_blocks(setup, rng):
    corpus_dir, _, hmm = setup
    audio = load_audio(_paths(corpus_dir, "u003").wav)
    emphasised = preemphasize(audio.samples)
    reference = features_of(audio, cmn=False).values
    stream = StreamingMfcc(hmm.features, cmn=False)
    cuts = np.sort(rng.integers(0, emphasised.shape[0], size=60))
    rows = [stream.push(part) for part in np.split(emphasised, cuts)] + [stream.flush()]
    np.testing.assert_allclose(np.vstack(rows), reference, atol=1e-9)
    running = StreamingMfcc(hmm.features, cmn=True)
    got = np.vstack([running.push(emphasised), running.flush()])
    means = np.cumsum(reference, axis=0) / np.arange(1, reference.shape[0] + 1)[:, None]
    np.testing.assert_allclose(got, reference - means, atol=1e-9)
    prior = np.linspace(-1, 1, 39)
    primed = StreamingMfcc(hmm.features, cmn_prior=prior, cmn_prior_frames=50)
    got = np.vstack([primed.push(emphasised), primed.flush()])
    n = np.arange(1, reference.shape[0] + 1)[:, None]
    means = (np.cumsum(reference, axis=0) + 50 * prior) / (n + 50)
    np.testing.assert_allclose(got, reference - means, atol=1e-9)
    with pytest.raises(FacelabError, match="CMN prior"):
        StreamingMfcc(hmm.features, cmn_prior=np.zeros(13))


def test_with_known_phones_and_no_context_streaming_equals_offline_synthesis(setup):
    """Context 0 needs no right context, so the streaming raw PCs must equal eq. 3-8 offline."""
    corpus_dir, model, hmm = setup
    paths = _paths(corpus_dir, "u010")
    audio = load_audio(paths.wav)
    truth = read_textgrid(paths.textgrid)
    times = features_of(audio).times_s
    known = KnownPhones(truth, times)
    frames = synthesize_streaming(model, hmm, audio, context=0, recogniser=known)
    same = labels_to_alignment(known.labels, times, audio.duration_s)
    offline = synthesize_utterance(model, audio, same, params=model.settings.override(context=0))
    arr = frames_to_arrays(frames)
    assert arr["pcs"].shape == offline.pcs_raw.shape
    np.testing.assert_allclose(arr["times_s"], offline.times_s)
    np.testing.assert_allclose(arr["pcs"], offline.pcs_raw, atol=1e-9)


def test_causal_scores_are_eq3_less_its_right_context_terms(setup, rng):
    from pipeline.codebook.context_codebook import MAX_CONTEXT
    from pipeline.codebook.synthesis import context_scores

    _, model, _ = setup
    cb = model.codebook
    window = rng.integers(0, 31, size=(1, 2 * MAX_CONTEXT + 1))
    full = context_scores(window, cb.contexts, model.similarity, context=3, w=10.0)[0]
    right = sum(10.0 ** -i * model.similarity[window[0, MAX_CONTEXT + i], cb.contexts[:, MAX_CONTEXT + i]]
                for i in (1, 2, 3))
    left = [window[0, MAX_CONTEXT - i] for i in (1, 2, 3)]
    got = causal_context_scores(window[0, MAX_CONTEXT], left, cb.contexts, model.similarity, w=10.0)
    np.testing.assert_allclose(got, full - right, atol=1e-12)


def test_frames_are_the_same_whatever_the_block_size(setup):
    corpus_dir, model, hmm = setup
    samples = load_audio(_paths(corpus_dir, "u011").wav).samples
    a = frames_to_arrays(synthesize_streaming(model, hmm, samples, block_s=0.01))
    b = frames_to_arrays(synthesize_streaming(model, hmm, samples, block_s=0.0371))
    whole = frames_to_arrays(synthesize_streaming(model, hmm, samples, block_s=100.0))
    for other in (b, whole):
        assert list(a["phones"]) == list(other["phones"])
        np.testing.assert_allclose(a["pcs_smoothed"], other["pcs_smoothed"], atol=1e-12)
    n = int(np.floor(samples.shape[0] / 16000 * model.fps + 1e-9)) + 1
    assert a["times_s"].shape == (n,)
    np.testing.assert_allclose(a["times_s"], np.arange(n) / model.fps)


def test_the_algorithmic_latency_is_the_window_deltas_and_lookahead(setup):
    corpus_dir, model, hmm = setup
    samples = load_audio(_paths(corpus_dir, "u011").wav).samples
    synth = LiveSynthesizer(model, hmm, lookahead_s=0.05)
    frames = []
    for first in range(0, samples.shape[0], 160):
        frames += synth.push(samples[first:first + 160])
    arr = frames_to_arrays(frames)
    # frame at t needs MFCC frame j (centre nearest t), 4 more for the deltas and 5 of
    # look-ahead: audio up to (j + 9) · 10 ms + 25 ms, delivered in whole 10 ms blocks
    t = arr["times_s"]
    j = np.maximum(np.floor((t - 0.0125) / 0.01 + 0.5), 0)
    needed = (j + 9) * 0.01 + 0.025
    expected = np.ceil(needed / 0.01 - 1e-9) * 0.01 - t
    np.testing.assert_allclose(arr["latency_s"], expected, atol=1e-9)
    assert np.all(arr["latency_s"] <= 0.12 + 1e-9)


def test_smoothing_is_the_one_pole_recursion_and_silence_falls_to_zero(setup):
    corpus_dir, model, hmm = setup
    synth_kw = dict(smoothing_s=0.02, release_s=0.06)
    arr = frames_to_arrays(synthesize_streaming(model, hmm, _paths(corpus_dir, "u012").wav,
                                                **synth_kw))
    fps = model.fps
    alpha = np.where(arr["phones"] == "sil", 1 - np.exp(-1 / (fps * 0.06)),
                     1 - np.exp(-1 / (fps * 0.02)))
    y, x = arr["pcs_smoothed"], arr["pcs"]
    previous = np.vstack([np.zeros((1, y.shape[1])), y[:-1]])
    np.testing.assert_allclose(y, previous + alpha[:, None] * (x - previous), atol=1e-12)
    assert np.all(x[arr["phones"] == "sil"] == 0.0)
    assert np.abs(y[-1]).max() < 0.5 * np.abs(y).max()     # the face relaxes in the final pause


def test_positions_and_faps_follow_from_the_smoothed_pcs(setup):
    corpus_dir, model, hmm = setup
    paths = _paths(corpus_dir, "u009")
    audio = load_audio(paths.wav)
    known = KnownPhones(read_textgrid(paths.textgrid), features_of(audio).times_s)
    synth = LiveSynthesizer(model, hmm, recogniser=known)
    frames = synth.push(audio.samples) + synth.flush()
    first = frames[0]
    assert first.phone == "sil" and np.all(first.faps == 0.0)   # neutral face, zero FAPs
    np.testing.assert_allclose(first.positions_mm, model.neutral_mm)
    k = len(frames) // 2
    values, mask = encode_positions(frames[k].positions_mm[None], model.neutral_mm,
                                    tuple(model.layout_names), synth.layout, synth.fapu)
    np.testing.assert_allclose(frames[k].faps, values[0])
    assert mask.sum() == 20 and np.array_equal(mask, synth.fap_mask)
    assert np.isfinite(frames[k].level_db) and frames[k].positions_mm.shape == model.neutral_mm.shape


def test_level_db_known_answers():
    assert level_db(np.full(100, 0.5)) == pytest.approx(20 * np.log10(0.5))
    t = np.arange(16000) / 16000
    assert level_db(np.sin(2 * np.pi * 440 * t)) == pytest.approx(-3.0103, abs=1e-3)
    assert level_db(np.zeros(10)) == -200.0


def test_transcript_free_synthesis_against_the_measured_face(setup):
    corpus_dir, model, hmm = setup
    corpus = read_corpus(corpus_dir)
    pools = {"aligned": CorrelationPool(), "recognised": CorrelationPool(),
             "streaming": CorrelationPool()}
    for uid in corpus.test_ids:
        m = load_measured(corpus, "spk01", uid, model)
        n = m.times_s.shape[0]
        rec = synthesize_transcript_free(model, hmm, m.audio_path, n_frames=n)
        assert rec.pcs_smoothed.shape == (n, model.pca.n_components)
        assert rec.alignment.phones[0].start_s == 0.0
        ref = synthesize_utterance(model, m.audio_path, m.alignment, n_frames=n)
        live = frames_to_arrays(synthesize_streaming(model, hmm, m.audio_path))["pcs_smoothed"]
        pools["aligned"].add(ref.pcs_smoothed, m.pcs, mask=m.speech)
        pools["recognised"].add(rec.pcs_smoothed, m.pcs, mask=m.speech)
        pools["streaming"].add(live[:n], m.pcs[:live.shape[0]][:n], mask=m.speech[:live.shape[0]][:n])
    pm = {k: performance_measure(p.mean(), model.pca.eigenvalues) for k, p in pools.items()}
    assert pm["recognised"] > 0.6 and pm["streaming"] > 0.5
    assert pm["recognised"] > pm["aligned"] - 0.25     # the demo-scale figures: bench_live


def test_bad_input_is_refused(setup):
    _, model, hmm = setup
    with pytest.raises(FacelabError, match="16000 Hz"):
        LiveSynthesizer(model, hmm, rate_hz=44100)
    synth = LiveSynthesizer(model, hmm)
    with pytest.raises(FacelabError, match="NaN"):
        synth.push(np.array([0.0, np.nan]))
    assert synth.push(np.zeros(0)) == []
    synth.flush()
    with pytest.raises(FacelabError, match="flushed"):
        synth.push(np.zeros(160))


# --- inputs --------------------------------------------------------------------------------

def test_virtual_input_delivers_the_file_in_blocks(setup):
    corpus_dir, _, _ = setup
    wav = _paths(corpus_dir, "u002").wav
    blocks, statuses = [], []
    source = VirtualInput(wav, realtime=False, block_s=0.01, callback=blocks.append,
                          status_callback=statuses.append)
    source.run()
    assert all(b.dtype == np.float32 and b.shape[0] <= 160 for b in blocks)
    assert all(b.shape[0] == 160 for b in blocks[:-1])
    np.testing.assert_allclose(np.concatenate(blocks), load_audio(wav).samples, atol=1e-7)
    assert [s.kind for s in statuses] == ["ended"]


def test_virtual_input_in_real_time_takes_the_file_duration(tmp_path):
    wav = tmp_path / "short.wav"
    soundfile.write(wav, np.zeros(4800), 16000)
    got = []
    source = VirtualInput(wav, realtime=True, block_s=0.02, callback=got.append)
    started = time.monotonic()
    source.start()
    assert source.wait(timeout=5.0)
    assert time.monotonic() - started >= 0.28 and sum(b.shape[0] for b in got) == 4800


def test_no_microphone_is_a_clear_error(monkeypatch):
    import sounddevice

    monkeypatch.setattr(sounddevice, "query_devices", lambda *a, **k: [])
    with pytest.raises(FacelabError, match="no microphone found"):
        open_input(callback=lambda samples: None)


class _FakeStatus:
    def __init__(self, overflow):
        self.input_overflow = overflow


class _FakeStream:
    """Stands in for sounddevice.InputStream: three blocks, one overflowing, then the device goes."""

    def __init__(self, *, callback, finished_callback, blocksize, **kwargs):
        self.callback, self.finished, self.blocksize = callback, finished_callback, blocksize

    def start(self):
        for k in range(3):
            self.callback(np.full((self.blocksize, 1), 0.1, dtype=np.float32), self.blocksize,
                          None, _FakeStatus(k == 1))
        self.finished()

    def stop(self):
        pass

    def close(self):
        pass


def test_overflow_and_a_lost_device_are_reported_and_the_audio_kept(monkeypatch, setup, tmp_path):
    import sounddevice

    _, model, hmm = setup
    monkeypatch.setattr(sounddevice, "query_devices",
                        lambda *a, **k: [{"name": "fake", "max_input_channels": 1}])
    monkeypatch.setattr(sounddevice, "check_input_settings", lambda **k: None)
    monkeypatch.setattr(sounddevice, "InputStream", _FakeStream)
    session = LiveSession(LiveSynthesizer(model, hmm))
    mic = open_input(callback=session.callback, status_callback=session.status_callback)
    mic.start()
    assert [s.kind for s in session.statuses] == ["overflow", "lost"]
    assert session.ended and mic.lost and mic.overflows == 1
    session.finish()
    assert session.audio.shape == (480,)
    manifest = tomllib.loads(save_live_take(session, tmp_path / "take", model).read_text())
    assert manifest["overflows"] == 1 and manifest["lost"] is True
    mic.stop()


def test_a_saved_take_reads_back(setup, tmp_path):
    corpus_dir, model, hmm = setup
    wav = _paths(corpus_dir, "u004").wav
    session = LiveSession(LiveSynthesizer(model, hmm), max_seconds=1.5)
    VirtualInput(wav, realtime=False, callback=session.callback,
                 status_callback=session.status_callback).run()
    while session.pending:
        session.process()
    session.finish()
    assert session.duration_s == pytest.approx(1.5)
    manifest_path = save_live_take(session, tmp_path / "take", model)
    manifest = tomllib.loads(manifest_path.read_text())
    assert manifest["format"] == "facelab-live-take/1" and manifest["kind"] == "synthesized"
    assert manifest["n_frames"] == len(session.frames) == int(1.5 * model.fps) + 1
    audio, rate = soundfile.read(tmp_path / "take" / manifest["audio"])
    assert rate == 16000
    np.testing.assert_allclose(audio, load_audio(wav).samples[:24000], atol=1e-6)
    seq, _ = read_fap(tmp_path / "take" / manifest["fap"])
    assert seq.values.shape[0] == len(session.frames) and seq.mask.sum() == 20
    expected = np.clip(np.round(frames_to_arrays(session.frames)["faps"]), -1e9, 1e9)
    np.testing.assert_allclose(seq.values[:, seq.mask], expected[:, seq.mask], atol=1.0)
    traj = read_c3d(tmp_path / "take" / manifest["c3d"])
    assert traj.labels == tuple(model.layout_names) and traj.rate_hz == model.fps
    np.testing.assert_allclose(traj.positions_mm, frames_to_arrays(session.frames)["positions_mm"],
                               atol=1e-3)


def test_saving_nothing_is_refused(setup, tmp_path):
    _, model, hmm = setup
    with pytest.raises(FacelabError, match="nothing was captured"):
        save_live_take(LiveSession(LiveSynthesizer(model, hmm)), tmp_path / "take", model)
    assert InputStatus("ended", "x", 0.0).kind == "ended"
