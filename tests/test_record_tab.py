"""The Record tab on the virtual camera and microphone: preview, a recorded take, no devices."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from PySide6.QtCore import Qt

from app.jobs import JobRunner
from app.study_model import StudyModel
from app.tabs import record as record_tab
from app.tabs.context import TabContext
from pipeline.capture.live_sources import VIRTUAL
from pipeline.capture.sources import DeviceList
from pipeline.formats.markers import read_markers
from pipeline.formats.recording import read_frames_csv, read_recording

pytestmark = pytest.mark.gui
TIMEOUT_MS = 20_000
NO_DEVICES = DeviceList((), ())          # no camera, no microphone (frozen: safe to share)


@pytest.fixture
def study(demo_study, tmp_path):
    """A new study with the demo's rig and layout, no recordings yet."""
    folder = tmp_path / "study"
    (folder / "rig").mkdir(parents=True)
    (folder / "study.toml").write_text('format = "facelab-study/1"\nname = "kayıt"\n', encoding="utf-8")
    shutil.copy(demo_study / "markers.toml", folder / "markers.toml")
    shutil.copy(demo_study / "rig" / "calibration.yaml", folder / "rig" / "calibration.yaml")
    (folder / "sentences.txt").write_text("# test\nŞu çiçeği görüyor musun?\nBen çok üşüdüm.\n",
                                          encoding="utf-8")
    return folder


class Jobs:
    """run_job for the tab: real worker threads, errors collected."""

    def __init__(self) -> None:
        self.errors: list[str] = []
        self.runners: list[JobRunner] = []

    def __call__(self, fn, *args, title, on_success=None, synchronous=False, **kwargs):
        runner = JobRunner(synchronous=synchronous or fn is record_tab.list_devices)
        runner.failed.connect(self.errors.append)
        if on_success is not None:
            runner.succeeded.connect(on_success)
        self.runners.append(runner)
        runner.start(fn, *args, title=title, **kwargs)
        return runner


_OPEN: list = []


@pytest.fixture(autouse=True)
def _stop_threads():
    """Stop the tabs' recordings, preview threads and jobs, even when a test fails."""
    yield
    while _OPEN:
        tab, jobs = _OPEN.pop()
        tab.shutdown()
        for runner in jobs.runners:
            runner.wait(10)


def make_tab(qtbot, model, jobs, monkeypatch, devices=NO_DEVICES, preview=False):
    monkeypatch.setattr(record_tab, "list_devices", lambda: devices)
    tab = record_tab.RecordTab(TabContext(model, jobs), preview=preview)
    _OPEN.append((tab, jobs))
    qtbot.addWidget(tab)
    tab.resize(1400, 900)
    tab.show()
    return tab


def test_records_a_valid_take_from_the_virtual_camera_and_microphone(qtbot, study, demo_study,
                                                                     monkeypatch, tmp_path):
    model = StudyModel(preferences_file=tmp_path / "prefs.toml")
    model.open_study(study)
    jobs = Jobs()
    tab = make_tab(qtbot, model, jobs, monkeypatch)
    take = demo_study / "recordings" / "take01"
    tab.take_edit.setText(str(take))
    tab._choice_changed()
    assert tab.device_problems() == [] and tab.start_button.isEnabled()
    assert tab.prompt.current_text() == "Şu çiçeği görüyor musun?"
    runner = tab.start_recording()
    assert runner.is_running()
    qtbot.waitUntil(lambda: tab.recorder is not None and tab.recorder.status().frames_written >= 20,
                    timeout=TIMEOUT_MS)
    assert float(tab.elapsed.text().split()[0]) > 0
    with qtbot.waitSignal(runner.finished, timeout=TIMEOUT_MS):
        qtbot.mouseClick(tab.start_button, Qt.MouseButton.LeftButton)   # "Stop (F9)"
    assert jobs.errors == []
    folder = study / "recordings" / "s001"
    recording = read_recording(folder)                      # the format reader accepts it
    assert recording.manifest.text == "Şu çiçeği görüyor musun?"
    assert recording.manifest.complete
    assert recording.n_frames >= 20
    assert recording.calibration_path.resolve() == (study / "rig" / "calibration.yaml").resolve()
    # Frame times on the audio clock match the played take's own (its frames.csv), in order.
    times = read_frames_csv(folder / "frames.csv")
    original = read_frames_csv(take / "frames.csv")
    nearest = np.abs(times[:, :1] - original[None, :, 0]).min(axis=1)
    assert np.all(np.diff(times[:, 0]) > 0) and np.max(nearest) < 0.5 / 30
    audio_s = recording.n_audio_samples / recording.audio_rate_hz
    assert abs(audio_s - times[-1, 0]) < 0.2                # audio and video stop together
    assert tab.prompt.current_take() == "s002" and "Saved s001" in tab.message.text()
    assert tab.recorder is None and tab.start_button.text().startswith("Start")


def test_preview_draws_the_markers_and_counts_them_per_camera(qtbot, study, demo_study,
                                                            monkeypatch, tmp_path):
    from pipeline.tracking.detection import detect_candidates

    model = StudyModel(preferences_file=tmp_path / "prefs.toml")
    model.open_study(study)
    tab = make_tab(qtbot, model, Jobs(), monkeypatch, preview=True)
    tab.take_edit.setText(str(demo_study / "recordings" / "take01"))
    frames = []
    monkeypatch.setattr(record_tab.PreviewThread, "taken", lambda self: None)  # one frame, then wait
    tab._choice_changed()
    assert tab._preview is not None
    tab._preview.frameReady.connect(frames.append)
    qtbot.waitUntil(lambda: len(frames) >= 1 and "markers seen" in tab.counts[1].text(),
                    timeout=TIMEOUT_MS)
    frame = frames[0]
    layout = read_markers(study / "markers.toml")
    reference = detect_candidates(frame.left, layout)            # the same detector, independently
    np.testing.assert_allclose(frame.candidates[0].xy_px, reference.xy_px)
    seen = sum(min(int(np.sum(reference.color == c)), sum(m.color == c for m in layout.markers))
               for c in layout.colors)
    assert len(frames) == 1                                      # the label shows this frame
    assert tab.counts[0].text().startswith(f"Left: {seen} of {len(layout.markers)}")
    shown = tab.views[0].points()
    assert len(shown) >= len(frame.candidates[0])
    tab.grab().save(str(tmp_path / "record.png"))
    tab.stop_preview()
    assert tab._preview is None


def test_no_devices_gives_a_clear_state_and_no_start(qtbot, tmp_path, monkeypatch, study):
    model = StudyModel(preferences_file=tmp_path / "prefs.toml")
    model.open_study(study)
    none = DeviceList((), (), "PortAudio library not found")
    tab = make_tab(qtbot, model, Jobs(), monkeypatch, devices=none)
    tab.mode.setCurrentIndex(tab.mode.findData(record_tab.PAIR))
    text = tab.device_state.text()
    assert "No camera found" in text and "No audio input found" in text
    assert "PortAudio library not found" in text and "Virtual take" in text
    assert not tab.start_button.isEnabled()
    tab.mode.setCurrentIndex(tab.mode.findData(VIRTUAL))
    assert "No take is chosen" in tab.device_state.text() and not tab.start_button.isEnabled()


def test_found_devices_fill_the_choices(qtbot, tmp_path, monkeypatch, study):
    model = StudyModel(preferences_file=tmp_path / "prefs.toml")
    model.open_study(study)
    devices = DeviceList(((0, 640, 480), (2, 640, 480)), ((3, "USB mic", 1, 48000.0),))
    tab = make_tab(qtbot, model, Jobs(), monkeypatch, devices=devices)
    tab.mode.setCurrentIndex(tab.mode.findData(record_tab.PAIR))
    assert tab.device_problems() == [] and tab.start_button.isEnabled()
    choice = tab.choice()
    assert (choice.left, choice.right, choice.audio) == (0, 2, 3)
    tab.right_camera.setCurrentIndex(0)
    assert tab.device_problems() == ["Left and right are the same camera."]
    assert not tab.start_button.isEnabled()
