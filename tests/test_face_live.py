"""GUI tests of the Face tab's Live mode: the microphone (or a file played as one) to Mike.

The input is replaced by a small thread that calls the tab's audio callback with known blocks,
as a sound card would (and, where :mod:`pipeline.live.session` is there, the real "no microphone"
path of this machine and the real file input). The synthesizer is either a fake with the
:class:`pipeline.live.streaming.LiveSynthesizer` interface (frames whose FAPs follow the block level) or the
real one on a small trained study.

References: the blocks the input sent (everything captured, in order), the FAP decoder's own
vertices for the newest frame, :func:`pipeline.live.streaming.level_db` of the blocks, and the frames the
real synthesizer gives for the same audio pushed directly.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from app.tabs import face_live
from app.tabs.face import FaceTab
from pipeline.codebook.model import save_model, train_model
from pipeline.core.errors import FacelabError
from pipeline.live.session import InputStatus
from pipeline.live.streaming import LiveFrame
from pipeline.study.layout import create_study
from tests.fixtures.av_corpus import make_corpus

pytestmark = pytest.mark.gui
RATE = 16000
BLOCK = 160


FakeFrame = LiveFrame     # the fake synthesizer emits the real frame type


class FakeSynthesizer:
    """One frame per pushed block: open_jaw (FAP 3) = 2000 × the block's RMS."""

    rate_hz, fps, lookahead_s = RATE, RATE / BLOCK, 0.05

    def __init__(self, *, gate: threading.Event | None = None, fail_after: int | None = None):
        self.gate, self.fail_after, self.pushed, self.flushed = gate, fail_after, 0, False

    def push(self, samples):
        if self.gate is not None:
            self.gate.wait(5)
        self.pushed += 1
        if self.fail_after is not None and self.pushed > self.fail_after:
            raise FacelabError("the recogniser lost its way", field="push")
        rms = float(np.sqrt(np.mean(np.square(samples))))
        faps = np.zeros(68)
        faps[2] = 2000 * rms
        level = 20 * np.log10(max(rms, 1e-10))
        return [FakeFrame(self.pushed * BLOCK / RATE, "a" if rms > 0.05 else "sil", np.zeros(3),
                          np.zeros(3), np.zeros((1, 3)), faps, 0.05, level)]

    def flush(self):
        self.flushed = True
        return []


class FakeInput:
    """Calls ``callback`` with ``signal`` in blocks from a thread, like a sound card."""

    def __init__(self, signal, callback, *, on_status=None, status_at=None, pace_s=0.0):
        self.signal, self.callback, self.on_status = signal, callback, on_status
        self.status_at, self.pace_s = status_at, pace_s
        self.stopped = threading.Event()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        for k, start in enumerate(range(0, len(self.signal), BLOCK)):
            if self.stopped.is_set():
                break
            if self.status_at is not None and k == self.status_at:
                self.on_status(InputStatus("lost", self.status_at_message, k * BLOCK / RATE))
                break
            self.callback(self.signal[start:start + BLOCK].astype(np.float32))
            time.sleep(self.pace_s)
        self.done.set()

    status_at_message = "the default input stopped delivering audio (unplugged?)"

    def stop(self):
        self.stopped.set()
        self.thread.join(2)


def syllables(n_blocks: int, rng) -> np.ndarray:
    """Speech-like: 0.1 s bursts of a 150 Hz tone with noise, 0.1 s pauses, full blocks."""
    t = np.arange(n_blocks * BLOCK) / RATE
    on = (np.floor(t / 0.1) % 2) == 0
    return (on * 0.3 * np.sin(2 * np.pi * 150 * t) + 0.01 * rng.standard_normal(t.size))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A small study with a codebook model and an aligner trained on its voices."""
    from pipeline.speech.alignment import align_corpus
    study = tmp_path_factory.mktemp("live") / "study"
    create_study(study, "live test")
    corpus = make_corpus(study / "corpus", n_utts=8, n_speakers=1, seed=3)
    save_model(train_model(corpus), study / "results" / "model" / "codebook")
    align_corpus(corpus, study / "aligned", train=True, save_model=study / "results" / "model" /
                 "aligner", schedule=((1, 2),))
    return study


@pytest.fixture
def make_tab(qtbot, study, tab_context):
    def make(synthesizer):
        tab = FaceTab(tab_context.context, open_stream=None,
                      synthesizer_factory=lambda model, hmm: synthesizer)
        tab.errors = tab_context.errors
        qtbot.addWidget(tab)
        tab.resize(1100, 650)
        tab_context.model.open_study(study)
        tab.set_mode(2)
        return tab
    return make


def use_input(monkeypatch, signal, **kwargs):
    made = []

    def fake_open(callback, *, on_status=None):
        made.append(FakeInput(signal, callback, on_status=on_status, **kwargs))
        return made[-1]

    monkeypatch.setattr(face_live, "open_microphone", fake_open)
    return made


def test_live_animates_mike_from_the_stream_and_keeps_everything(make_tab, qtbot, monkeypatch,
                                                                 rng):
    signal = syllables(120, rng)
    made = use_input(monkeypatch, signal, pace_s=0.002)
    synth = FakeSynthesizer()
    tab = make_tab(synth)
    live = tab.live
    assert live.view.isVisibleTo(tab) and not tab.playback.isVisibleTo(tab)
    assert live.start_microphone()
    assert live.start_button.text() == "Stop"
    seen = []
    qtbot.waitUntil(lambda: seen.append(live.view.vertices()) or made[0].done.is_set(),
                    timeout=10_000)
    live.stop()
    qtbot.waitUntil(lambda: live.save_button.isEnabled(), timeout=5000)
    session = live.session_runner.session
    np.testing.assert_array_equal(session.audio, signal.astype(np.float32))
    assert synth.flushed and len(session.frames) == 120
    assert 0 < live.frames_drawn <= 120                  # the newest only, never a backlog
    assert len({v.tobytes() for v in seen}) > 2          # Mike moved with the stream
    newest = session.frames[-1]
    np.testing.assert_allclose(live.view.vertices(), tab.decoder.deform(newest.faps), atol=1e-9)
    assert live.meter.level_dbfs == pytest.approx(newest.level_db)
    assert live.phone_label.text() == face_live.phone_text(newest.phone)
    assert [face_live.phone_text(x) for x in ("S1", "C1", "I1", "a", "sil")] == \
        ["ş", "ç", "ı", "a", "(silence)"]
    assert live.latency_label.text().startswith("latency ") and "ms" in live.latency_label.text()
    assert "captured" in tab.status.text()


def test_no_microphone_says_so_and_offers_a_file(make_tab, monkeypatch):
    def no_microphone(callback, *, on_status=None):
        raise FacelabError("no microphone found (sounddevice lists no input device)")

    monkeypatch.setattr(face_live, "open_microphone", no_microphone)
    tab = make_tab(FakeSynthesizer())
    assert not tab.live.start_microphone()
    assert not tab.live.running and tab.live.start_button.text() == "Start microphone"
    assert tab.note.isVisibleTo(tab)
    assert "No microphone" in tab.note.text() and "Play a file as the microphone" in tab.note.text()
    assert tab.live.file_button.isEnabled()


def test_real_machine_without_sound_card_reports_no_microphone(make_tab):
    import sounddevice
    if sounddevice.query_devices():
        pytest.skip("this machine has a sound device")
    tab = make_tab(FakeSynthesizer())
    assert not tab.live.start_microphone()
    assert "No microphone" in tab.note.text()


def test_a_slow_synthesizer_never_blocks_the_audio_callback(make_tab, qtbot, monkeypatch, rng):
    gate = threading.Event()
    signal = syllables(260, rng)                         # 2.6 s at once, while the worker is stuck
    made = use_input(monkeypatch, signal)
    tab = make_tab(FakeSynthesizer(gate=gate))
    started = time.perf_counter()
    assert tab.live.start_microphone()
    assert made[0].done.wait(5)
    fed_s = time.perf_counter() - started
    assert fed_s < 4.0                   # the callback never waited for the worker (stuck 5 s)
    runner = tab.live.runner
    qtbot.waitUntil(lambda: "cannot keep up" in tab.note.text(), timeout=3000)
    assert runner.backlog_s() > face_live.MAX_BACKLOG_S
    gate.set()
    tab.live.stop()
    qtbot.waitUntil(lambda: tab.live.save_button.isEnabled(), timeout=10_000)
    np.testing.assert_array_equal(runner.session.audio, signal.astype(np.float32))  # nothing lost
    assert len(runner.session.frames) == 260


def test_lost_device_stops_and_keeps_what_was_captured(make_tab, qtbot, monkeypatch, rng):
    signal = syllables(50, rng)
    use_input(monkeypatch, signal, status_at=30)
    tab = make_tab(FakeSynthesizer())
    assert tab.live.start_microphone()
    qtbot.waitUntil(lambda: tab.live.save_button.isEnabled(), timeout=5000)
    assert "unplugged" in tab.note.text() and "kept" in tab.note.text()
    np.testing.assert_array_equal(tab.live.session_runner.session.audio,
                                  signal[:30 * BLOCK].astype(np.float32))


def test_synthesizer_error_is_shown_not_raised(make_tab, qtbot, monkeypatch, rng):
    use_input(monkeypatch, syllables(40, rng), pace_s=0.001)
    tab = make_tab(FakeSynthesizer(fail_after=10))
    assert tab.live.start_microphone()
    qtbot.waitUntil(lambda: "lost its way" in tab.note.text(), timeout=5000)
    qtbot.waitUntil(lambda: not tab.live.running, timeout=5000)
    assert tab.live.start_button.text() == "Start microphone"


def test_shutdown_stops_the_input_and_the_worker(make_tab, qtbot, monkeypatch, rng):
    made = use_input(monkeypatch, syllables(2000, rng), pace_s=0.005)     # 20 s of "speech"
    tab = make_tab(FakeSynthesizer())
    assert tab.live.start_microphone()
    qtbot.waitUntil(lambda: tab.live.frames_drawn > 3, timeout=5000)
    runner = tab.live.runner
    started = time.monotonic()
    tab.shutdown()
    assert time.monotonic() - started < 3.0
    assert made[0].stopped.is_set() and not made[0].thread.is_alive()
    assert runner.wait(0) and runner.session.frames


def test_live_needs_a_trained_model_and_aligner(qtbot, tab_context, tmp_path):
    tab = FaceTab(tab_context.context, open_stream=None,
                  synthesizer_factory=lambda m, h: FakeSynthesizer())
    qtbot.addWidget(tab)
    create_study(tmp_path / "empty", "empty")
    tab_context.model.open_study(tmp_path / "empty")
    tab.set_mode(2)
    assert not tab.live.start_microphone()
    assert "trained model" in tab.status.text()


def test_real_synthesizer_in_the_tab_matches_pushing_directly(make_tab, qtbot, monkeypatch,
                                                               study, tmp_path):
    from pipeline.codebook.model import load_model
    from pipeline.core.audio import load_audio
    from pipeline.live.streaming import LiveSynthesizer
    from pipeline.speech.hmm import load_hmm
    from pipeline.speech.tts import speak, write_wav

    speech = speak("Bu bir deneme")
    write_wav(speech.audio, speech.sample_rate, tmp_path / "voice.wav")
    samples = load_audio(tmp_path / "voice.wav").samples.astype(np.float32)
    model = load_model(study / "results" / "model" / "codebook")
    hmm = load_hmm(study / "results" / "model" / "aligner")
    reference = LiveSynthesizer(model, hmm)
    expected = [f for k in range(0, len(samples), BLOCK)
                for f in reference.push(samples[k:k + BLOCK])] + reference.flush()
    made = use_input(monkeypatch, samples)
    tab = make_tab(LiveSynthesizer(model, hmm))
    assert tab.live.start_microphone()
    qtbot.waitUntil(made[0].done.is_set, timeout=10_000)
    tab.live.stop()
    qtbot.waitUntil(lambda: tab.live.save_button.isEnabled(), timeout=20_000)
    frames = tab.live.session_runner.session.frames
    assert [f.phone for f in frames] == [f.phone for f in expected]
    np.testing.assert_allclose(np.stack([f.faps for f in frames]),
                               np.stack([f.faps for f in expected]), atol=1e-6)
    np.testing.assert_allclose(tab.live.view.vertices(), tab.decoder.deform(expected[-1].faps),
                               atol=1e-6)
    assert not tab.errors


def test_save_as_take_writes_the_session(make_tab, qtbot, monkeypatch, study, tmp_path):
    import soundfile

    from pipeline.codebook.model import load_model
    from pipeline.formats.fap import read_fap
    from pipeline.formats.trajectories import read_c3d
    from pipeline.live.streaming import LiveSynthesizer
    from pipeline.speech.hmm import load_hmm

    model = load_model(study / "results" / "model" / "codebook")
    wav = sorted((study / "corpus" / "spk01").glob("u*.wav"))[0]
    samples, _ = soundfile.read(wav, dtype="float32")
    made = use_input(monkeypatch, samples)
    tab = make_tab(LiveSynthesizer(model, load_hmm(study / "results" / "model" / "aligner")))
    tab.live.save(tmp_path / "nothing")
    assert "Nothing captured" in tab.status.text() and not (tmp_path / "nothing").exists()
    assert tab.live.start_microphone()
    qtbot.waitUntil(made[0].done.is_set, timeout=10_000)
    tab.live.stop()
    qtbot.waitUntil(lambda: tab.live.save_button.isEnabled(), timeout=20_000)
    tab.live.save(tmp_path / "take")
    assert not tab.errors, tab.errors
    assert "saved" in tab.status.text()
    audio, rate = soundfile.read(tmp_path / "take" / "live.wav", dtype="float32")
    np.testing.assert_array_equal(audio, samples)
    frames = tab.live.session_runner.session.frames
    seq, _ = read_fap(tmp_path / "take" / "live.fap")
    assert seq.n_frames == len(frames)
    expected = np.clip(np.rint(np.stack([f.faps for f in frames])), -1e9, 1e9)
    np.testing.assert_allclose(seq.values[:, seq.mask], expected[:, seq.mask], atol=1)
    traj = read_c3d(tmp_path / "take" / "live.c3d")
    np.testing.assert_allclose(traj.positions_mm, np.stack([f.positions_mm for f in frames]),
                               atol=1e-3)


def test_play_a_file_as_the_microphone_in_real_time(make_tab, qtbot, study):
    import soundfile
    wav = sorted((study / "corpus" / "spk01").glob("u*.wav"))[0]
    samples, rate = soundfile.read(wav, dtype="float32")
    short = study.parent / "short.wav"
    soundfile.write(short, samples[:int(0.8 * rate)], rate)
    tab = make_tab(FakeSynthesizer())
    started = time.monotonic()
    assert tab.live.play_file(short)
    assert "short.wav" in tab.status.text() and not tab.live.file_button.isEnabled()
    qtbot.waitUntil(lambda: tab.live.save_button.isEnabled(), timeout=10_000)  # stops at the end
    took = time.monotonic() - started
    assert took >= 0.75                                   # paced at real time, not faster
    session = tab.live.session_runner.session
    assert session.audio.shape[0] == int(0.8 * rate) and session.frames
    assert tab.live.frames_drawn > 0 and tab.live.start_button.text() == "Start microphone"
    assert not tab.live.play_file(study / "missing.wav")
    assert "missing.wav" in tab.note.text()


def test_default_synthesizer_uses_the_bigram_beside_the_model(qtbot, tab_context, study,
                                                              monkeypatch):
    """Without a factory the tab builds LiveSynthesizer(model, hmm) itself, with
    results/model/phone_bigram.json when it is there; an unreadable one is reported."""
    import soundfile

    from pipeline.codebook.model import load_model
    from pipeline.live.streaming import LiveSynthesizer
    from pipeline.speech.hmm import load_hmm
    from pipeline.speech.phone_recognition import BIGRAM_FILE, load_bigram, save_bigram, train_bigram

    model = load_model(study / "results" / "model" / "codebook")
    hmm = load_hmm(study / "results" / "model" / "aligner")
    wav = sorted((study / "corpus" / "spk01").glob("u*.wav"))[-1]
    samples, _ = soundfile.read(wav, dtype="float32")

    def run(synthesizer):
        frames = [f for k in range(0, len(samples), BLOCK)
                  for f in synthesizer.push(samples[k:k + BLOCK])] + synthesizer.flush()
        return [f.phone for f in frames], np.stack([f.faps for f in frames])

    tab = FaceTab(tab_context.context, open_stream=None)
    qtbot.addWidget(tab)
    tab_context.model.open_study(study)
    tab.set_mode(2)
    path = study / "results" / "model" / BIGRAM_FILE
    assert not path.exists()
    flat = run(tab.live.synthesizer_factory(model, hmm))
    reference = run(LiveSynthesizer(model, hmm))
    assert flat[0] == reference[0]
    np.testing.assert_array_equal(flat[1], reference[1])
    save_bigram(train_bigram(study / "corpus", features=hmm.features), path)
    try:
        with_bigram = run(tab.live.synthesizer_factory(model, hmm))
        expected = run(LiveSynthesizer(model, hmm, bigram=load_bigram(path)))
        assert with_bigram[0] == expected[0]
        np.testing.assert_array_equal(with_bigram[1], expected[1])
        assert with_bigram[0] != flat[0] or not np.allclose(with_bigram[1], flat[1])
        path.write_text("not a bigram", encoding="utf-8")
        made = use_input(monkeypatch, samples)
        assert not tab.live.start_microphone()
        assert BIGRAM_FILE in tab.status.text() and not made
    finally:
        path.unlink()
