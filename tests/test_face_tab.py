"""GUI tests of the Face tab: a take of a small synthetic corpus (with the model trained on it
beside), typed Turkish text through the built-in voice, playback on the timer clock, the
exaggeration slider, and a screenshot (docs/screenshots/face.png when run under Xvfb).

References: the FAP decoder's own vertices for the take's measured FAPs (pipeline.fap.encode_faps
+ FapDecoder.deform), and the clock's timer against the frames shown.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from app.tabs.face import FaceTab  # noqa: E402
from pipeline.model import save_model, train_model  # noqa: E402
from pipeline.study import create_study  # noqa: E402
from tests.test_model import make_corpus  # noqa: E402

pytestmark = pytest.mark.gui
SCREENSHOT = Path(__file__).resolve().parents[1] / "docs" / "screenshots" / "face.png"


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
    from pipeline.fap import encode_faps
    from pipeline.formats.markers import read_markers
    from pipeline.formats.trajectories import read_c3d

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
    pytest.importorskip("espeakng_loader")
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


def test_screenshot(tab, study, qtbot):
    tab.open_path(take_of(study))
    tab.exaggeration_slider.setValue(200)
    seq = tab.animation.tracks["measured"]
    tab.seek(int(np.argmax(np.abs(seq.values[:, 2]))) / seq.fps)
    tab.show()
    qtbot.wait(200)
    image = tab.grab()
    target = SCREENSHOT if tab.views["measured"].available else SCREENSHOT.with_name("face-offscreen.png")
    target.parent.mkdir(parents=True, exist_ok=True)
    assert image.save(str(target)) and target.stat().st_size > 10_000
