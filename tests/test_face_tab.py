"""GUI tests of the Face tab: a take of a small synthetic corpus (with the model trained on it
beside), typed Turkish text through the built-in voice with its voice / rate / pitch controls,
playback on the timer clock, the exaggeration slider, the three modes, and screenshots (into
the test's folder; docs/screenshots/face*.png are made on the 60-sentence demo study by
tools/screenshot_face.py).

References: the FAP decoder's own vertices for the take's measured FAPs (pipeline.mpeg4.fap_encoder.encode_faps
+ FapDecoder.deform), the clock's timer against the frames shown, and pipeline.mpeg4.text_to_face.say called
directly with the same voice settings.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.tabs.face import FaceTab
from pipeline.codebook.model import save_model, train_model
from pipeline.study.layout import create_study
from tests.fixtures.av_corpus import make_corpus

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    study = tmp_path_factory.mktemp("face") / "study"
    create_study(study, "face test")
    corpus = make_corpus(study / "corpus", n_utts=8, n_speakers=1, seed=7)
    save_model(train_model(corpus), study / "results" / "model" / "codebook")
    return study


@pytest.fixture
def tab(qtbot, study, tab_context):
    model, errors = tab_context.model, tab_context.errors
    tab = FaceTab(tab_context.context, open_stream=None)
    tab.errors = errors
    qtbot.addWidget(tab)
    tab.resize(1300, 700)
    model.open_study(study)
    return tab


def take_of(study: Path) -> Path:
    return sorted((study / "corpus" / "spk01").glob("u*.c3d"))[0]


def test_take_loads_measured_and_synthesized_and_matches_the_decoder(tab, study):
    from pipeline.formats.markers import read_markers
    from pipeline.formats.trajectories import read_c3d
    from pipeline.mpeg4.fap_encoder import encode_faps

    take = take_of(study)
    tab.open_path(take)
    assert not tab.errors, tab.errors
    assert set(tab.views) == {"measured", "synthesized"}
    seq = encode_faps(read_c3d(take), read_c3d(take.parent / "neutral.c3d"),
                      read_markers(study / "corpus" / "markers.toml"), fps=25)
    k = int(np.argmax(np.abs(seq.values).sum(axis=1)))
    expected = tab.decoder.deform(seq.values[k], mask=seq.mask)
    tab.seek(k / 25)
    np.testing.assert_allclose(tab.views["measured"].vertices(), expected, atol=1e-9)
    assert tab.note.text() == "" or "timer" in tab.note.text()


def test_playback_animates_and_exaggeration_scales_displacements(tab, study, qtbot):
    tab.open_path(take_of(study))
    clock = tab.clock
    assert clock.mode == "timer"
    tab.speed_combo.setCurrentIndex(2)                 # 0.5×
    assert clock.speed == 0.5
    seen = []
    tab.play()
    qtbot.waitUntil(lambda: (seen.append(tab.views["measured"].vertices()) or
                             clock.position_s() > 0.25), timeout=5000)
    tab.pause()
    assert len({v.tobytes() for v in seen}) > 1        # the vertices change over time
    seq = tab.animation.tracks["measured"]
    tab.seek(int(np.argmax(np.abs(seq.values).sum(axis=1))) / seq.fps)
    t = clock.position_s()
    neutral = tab.decoder.neutral_mm
    base = tab.views["measured"].vertices() - neutral
    tab.exaggeration_slider.setValue(250)
    scaled = tab.views["measured"].vertices() - neutral
    assert np.abs(base).max() > 0.05
    np.testing.assert_allclose(scaled, 2.5 * base, atol=1e-9)
    assert clock.position_s() == t


def test_typed_text_is_spoken_and_synthesized(tab, qtbot, tmp_path):
    tab.text_edit.setText("Merhaba, bu bir deneme.")
    tab.say_button.click()
    assert not tab.errors, tab.errors
    assert "synthesized" in tab.views and tab.animation.samples is not None
    assert tab.animation.duration_s > 0.8
    frames = [tab.vertices_at("synthesized", t) for t in np.linspace(0, tab.animation.duration_s, 20)]
    assert np.ptp(np.stack(frames), axis=0).max() > 0.1
    tab.loop_start.setValue(0.2)
    tab.loop_end.setValue(0.4)
    tab.loop_check.setChecked(True)
    assert tab.clock.loop == pytest.approx((0.2, 0.4))
    tab.export(tmp_path / "say.mp4", view="front")
    assert (tmp_path / "say.mp4").stat().st_size > 1000


def test_text_mode_voice_rate_and_pitch_reach_the_voice(tab, qtbot):
    from pipeline.mpeg4.text_to_face import say
    assert tab.voice_combo.count() >= 13 and tab.voice_combo.currentData() == "m1"
    tab.voice_combo.setCurrentIndex(tab.voice_combo.findData("f2"))
    durations = {}
    for rate in (110, 250):
        tab.rate_spin.setValue(rate)
        tab.pitch_spin.setValue(70)
        tab.say("Bugün hava çok güzel")
        assert not tab.errors, tab.errors
        assert tab.mode_bar.currentIndex() == 1 and tab.clock.playing      # plays at once
        reference = say("Bugün hava çok güzel", tab.study_model(), voice="f2", rate_wpm=rate,
                        pitch=70)
        assert tab.animation.duration_s == pytest.approx(reference.duration_s, abs=0.01)
        durations[rate] = tab.animation.duration_s
    assert durations[110] > 1.5 * (durations[250] - 0.4) + 0.4
    tab.pause()
    tab.say("   ")
    assert "Type some Turkish text" in tab.status.text()
    tab.say("Bugün quiz var")
    assert tab.errors and "quiz" in tab.errors[-1]


def test_modes_show_their_own_controls(tab, study):
    tab.open_path(take_of(study))
    assert tab.mode_bar.currentIndex() == 0 and tab.playback.isVisibleTo(tab)
    tab.set_mode(2)
    assert tab.live.view.isVisibleTo(tab) and not tab.playback.isVisibleTo(tab)
    assert not any(v.isVisibleTo(tab) for v in tab.views.values())
    tab.set_mode(1)
    assert tab.say_button.isVisibleTo(tab) and tab.playback.isVisibleTo(tab)
    assert not tab.live.view.isVisibleTo(tab)


def save_screenshot(tab, target: Path) -> None:
    assert tab.grab().save(str(target)) and target.stat().st_size > 10_000


def test_screenshot_text_mode(tab, qtbot, tmp_path):
    tab.show()
    tab.text_edit.setText("Merhaba, nasılsın?")
    tab.say(tab.text_edit.text())
    tab.pause()
    seq = tab.animation.tracks["synthesized"]
    tab.seek(int(np.argmax(seq.values[:, 2])) / seq.fps)
    qtbot.wait(200)
    save_screenshot(tab, tmp_path / "face-text.png")


def test_screenshot(tab, study, qtbot, tmp_path):
    tab.open_path(take_of(study))
    tab.exaggeration_slider.setValue(200)
    seq = tab.animation.tracks["measured"]
    tab.seek(int(np.argmax(np.abs(seq.values[:, 2]))) / seq.fps)
    tab.show()
    qtbot.wait(200)
    save_screenshot(tab, tmp_path / "face.png")
