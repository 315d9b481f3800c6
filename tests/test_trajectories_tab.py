"""GUI test of the Trajectories tab (Figure 10) on a tiny synthetic study: the three curves of
both lips against synthesis and the C3D, the cursor's entries, extra channels, playback without
a sound card, PNG / SVG export."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt

from app.tabs import trajectories as T
from tests.fixtures.studies import build_tiny_study

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return build_tiny_study(tmp_path_factory.mktemp("trajectories"))


@pytest.fixture
def tab(qtbot, study, tmp_path, tab_context):
    model, errors = tab_context.model, tab_context.errors

    tab = T.TrajectoriesTab(tab_context.context)
    qtbot.addWidget(tab)
    tab.resize(1400, 860)
    tab.show()
    model.open_study(study)
    qtbot.waitUntil(lambda: tab.data is not None, timeout=10_000)
    tab.errors = errors
    return tab


def _truth(study, speaker, uid, model):
    from pipeline.codebook.synthesis import synthesize_utterance
    from pipeline.core.audio import load_audio
    from pipeline.formats.textgrid import read_textgrid
    from pipeline.formats.trajectories import read_c3d

    base = study / "corpus" / speaker / uid
    traj = read_c3d(base.with_suffix(".c3d"))
    synth = synthesize_utterance(model, load_audio(base.with_suffix(".wav")),
                                 read_textgrid(base.with_suffix(".TextGrid")),
                                 n_frames=traj.positions_mm.shape[0])
    return traj, synth


def test_figure10_has_three_curves_for_both_lips(tab, study):
    index = tab.utterance_box.findData("spk01/u003")
    tab.utterance_box.setCurrentIndex(index)
    assert (tab.data.speaker, tab.data.uid) == ("spk01", "u003") and not tab.errors
    model = tab.trained
    traj, synth = _truth(study, "spk01", "u003", model)
    plot = tab.plot
    assert len(plot.plots) == 2 and len(plot.phone_items) == len(tab.data.phones)
    for row, name in enumerate(("lip_upper_mid", "lip_lower_mid")):    # fdp 8.1, 8.2
        i, j = model.layout_names.index(name), traj.labels.index(name)
        neutral = model.neutral_mm[i, 1]
        expected = {"original": traj.positions_mm[:, j, 1] - neutral,
                    "raw": synth.positions_raw_mm[:, i, 1] - neutral,
                    "smoothed": synth.positions_mm[:, i, 1] - neutral}
        for kind, values in expected.items():
            x, y = plot.curves[(row, kind)].getData()
            np.testing.assert_allclose(x, traj.times_s)
            np.testing.assert_allclose(y, values, rtol=1e-6, atol=1e-9)
        assert plot.curves[(row, "original")].opts["symbol"] == "o"
        assert plot.curves[(row, "raw")].opts["symbol"] == "x"
        assert plot.curves[(row, "smoothed")].opts["pen"].style() == Qt.PenStyle.DashLine
        assert plot.plots[row].getViewBox().linkedView(0) is plot.wave_plot.getViewBox()


def test_cursor_lists_entries_whose_weights_sum_to_one(qtbot, tab):
    plot = tab.plot
    vb = plot.plots[1].getViewBox()
    qtbot.wait(50)
    target_s = float(tab.data.times_s[len(tab.data.times_s) // 2])
    y_mid = float(np.mean(vb.viewRange()[1]))
    scene_pos = vb.mapViewToScene(QPointF(target_s, y_mid))
    view_pos = plot.view.mapFromScene(scene_pos)
    qtbot.mouseClick(plot.view.viewport(), Qt.MouseButton.LeftButton, pos=QPoint(view_pos.x(), view_pos.y()))
    qtbot.waitUntil(lambda: abs(plot.cursor_time - target_s) < 0.5 / tab.trained.fps, timeout=3_000)
    frame = tab.frame_at(plot.cursor_time)
    weights = [float(tab.entries.item(r, 4).text()) for r in range(tab.entries.rowCount())]
    assert tab.entries.rowCount() == tab.trained.settings.top_n
    assert sum(weights) == pytest.approx(1.0, abs=0.01)            # shown to 3 decimals
    assert sum(r["weight"] for r in tab.cursor_rows) == pytest.approx(1.0)
    assert [int(tab.entries.item(r, 0).text()) for r in range(tab.entries.rowCount())] == \
        list(tab.data.weights_debug.entries[frame])
    assert f"Frame {frame}" in tab.frame_label.text()


def test_any_channel_on_request_and_export(tab, tmp_path):
    tab.add_channel("PC 1")
    tab.add_channel("lip_corner_left x" if "lip_corner_left" in tab.data.marker_names
                    else f"{tab.data.marker_names[0]} z")
    assert len(tab.plot.plots) == 4
    _, y = tab.plot.curves[(2, "raw")].getData()
    np.testing.assert_allclose(y, tab.data.pcs_raw[:, 0])
    _, y = tab.plot.curves[(2, "original")].getData()
    np.testing.assert_allclose(y, tab.data.pcs_measured[:, 0])
    tab.reset_channels()
    assert len(tab.plot.plots) == 2
    for suffix in ("png", "svg"):
        path = tab.export(tmp_path / f"figure10.{suffix}")
        assert path.is_file() and path.stat().st_size > 1000
    assert tmp_path.joinpath("figure10.svg").read_text(encoding="utf-8").lstrip().startswith("<?xml")


def test_playback_without_a_sound_card_is_disabled_with_a_note(tab, monkeypatch):
    device, note = T.audio_output()
    if device is None:
        assert not tab.play_button.isEnabled() and tab.play_note.text().startswith("Playback off")

    class Broken:
        played = 0

        def stop(self):
            pass

        def play(self, samples, rate):
            Broken.played += 1
            raise RuntimeError("PortAudioError: no device")

    tab.sounddevice = Broken()
    tab.play_button.setEnabled(True)
    tab.play()                                   # never crashes
    assert Broken.played == 1
    assert not tab.play_button.isEnabled() and "no device" in tab.play_note.text()
    tab.play()                                   # now a no-op
    assert Broken.played == 1
