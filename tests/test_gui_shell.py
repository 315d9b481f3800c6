"""GUI tests of the shell: open a study, run a job, cancel it, error dialogs, shutdown, preferences.

The pipeline functions the shell calls (``summarize_study``, ``build_demo``, ``validate_path``)
are replaced by small fakes that read the test's own folder, report progress and honour cancel.
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time
import tomllib
import types
from pathlib import Path

import pytest

import pipeline.demo.build
import pipeline.study.summary
from app import dialogs, main_window
from app import preferences as prefs
from app.jobs import JobRunner
from app.main_window import MainWindow
from pipeline.core.errors import FacelabError, check_cancel
from pipeline.study.summary import RecordingSummary, SpeakerSummary, StudySummary

pytestmark = pytest.mark.gui
TIMEOUT_MS = 10_000


# --- a tiny study folder and a fake summarize_study that reads it -----------------------------
def write_study(folder: Path, rng, *, name: str = "Küçük çalışma", takes: int = 3) -> dict:
    """A study folder with ``takes`` recordings whose manifests hold random sizes."""
    (folder / "recordings").mkdir(parents=True)
    (folder / "study.toml").write_text(f'format = "facelab-study/1"\nname = "{name}"\n',
                                       encoding="utf-8")
    expected = {}
    for index in range(takes):
        take = f"take{index + 1:02d}"
        frames, utterances = int(rng.integers(30, 3000)), int(rng.integers(1, 12))
        (folder / "recordings" / take).mkdir()
        (folder / "recordings" / take / "recording.toml").write_text(
            f'format = "facelab-recording/1"\nspeaker = "spk01"\nfps = 30.0\n'
            f"n_frames = {frames}\nn_utterances = {utterances}\ncomplete = {str(index != 1).lower()}\n",
            encoding="utf-8")
        expected[take] = (frames, utterances, index != 1)
    return expected


def fake_summarize_study(path, **_) -> StudySummary:
    path = Path(path)
    try:
        study = tomllib.loads((path / "study.toml").read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise FacelabError(str(error), path=path / "study.toml") from error
    recordings = []
    for folder in sorted((path / "recordings").iterdir()):
        manifest = tomllib.loads((folder / "recording.toml").read_text(encoding="utf-8"))
        recordings.append(RecordingSummary(
            name=folder.name, speaker=manifest["speaker"], n_frames=manifest["n_frames"],
            fps=manifest["fps"], duration_s=manifest["n_frames"] / manifest["fps"],
            n_utterances=manifest["n_utterances"], complete=manifest["complete"]))
    total = sum(r.duration_s for r in recordings)
    speakers = (SpeakerSummary("spk01", "audio-visual", sum(r.n_utterances for r in recordings), total),)
    return StudySummary(path=path, name=study["name"], recordings=tuple(recordings),
                        speakers=speakers, n_utterances=sum(r.n_utterances for r in recordings),
                        total_audio_s=total, computed={"calibration": True, "tracking": False},
                        problems=tuple(f"recordings/{r.name}: recording stopped early"
                                       for r in recordings if not r.complete))


@pytest.fixture
def fake_summary(monkeypatch):
    monkeypatch.setattr(pipeline.study.summary, "summarize_study", fake_summarize_study, raising=False)


@pytest.fixture
def window(qtbot, fake_summary):
    win = MainWindow()
    qtbot.addWidget(win)
    win.show()
    return win


@pytest.fixture
def captured_errors(monkeypatch):
    """Texts of the error dialogs that would have been shown."""
    texts: list[str] = []
    monkeypatch.setattr(dialogs.ErrorDialog, "exec", lambda self: texts.append(self.text()) or 0)
    return texts


def counting_job(steps: int, *, pause_s: float = 0.0, progress=None, cancel=None) -> int:
    """A pipeline-like function: sums 0..steps-1, reporting progress and honouring cancel."""
    total = 0
    for step in range(steps):
        check_cancel(cancel)
        total += step
        if pause_s:
            time.sleep(pause_s)
        if progress is not None:
            progress((step + 1) / steps, f"step {step + 1} of {steps}")
    return total


def wait_for_cancel(started: threading.Event, saw_cancel: threading.Event, *, progress=None,
                    cancel=None) -> str:
    """Runs until cancelled (at most 20 s), then raises CancelledError."""
    started.set()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if cancel():
            saw_cancel.set()
        check_cancel(cancel)
        progress(0.5, "waiting")
        time.sleep(0.005)
    return "never cancelled"


# --- opening a study ----------------------------------------------------------------------------
def test_open_study_shows_its_recordings(qtbot, window, tmp_path, rng):
    expected = write_study(tmp_path / "study", rng)
    with qtbot.waitSignal(window.model.summaryChanged, timeout=TIMEOUT_MS):
        assert window.open_study(tmp_path / "study")
    overview = window.tabs.widget(0)
    table = overview.recordings
    shown = {table.item(row, 0).text(): (int(table.item(row, 2).text()),
                                         int(table.item(row, 5).text()),
                                         table.item(row, 6).text() == "✓")
             for row in range(table.rowCount())}
    assert shown == expected
    durations = sorted(float(table.item(row, 4).text()) for row in range(table.rowCount()))
    assert durations == pytest.approx(sorted(f / 30.0 for f, _, _ in expected.values()), abs=0.01)
    assert "Küçük çalışma" in window.windowTitle()
    assert overview.speakers.item(0, 0).text() == "spk01"
    assert overview.computed_labels["calibration"].text() == "✓"
    assert overview.computed_labels["evaluation"].text() == "—"
    assert [overview.problems.item(i).text() for i in range(overview.problems.count())] == \
        ["recordings/take02: recording stopped early"]


def test_refresh_rereads_the_study(qtbot, window, tmp_path, rng):
    write_study(tmp_path / "study", rng, takes=2)
    with qtbot.waitSignal(window.model.summaryChanged, timeout=TIMEOUT_MS):
        window.open_study(tmp_path / "study")
    overview = window.tabs.widget(0)
    extra = tmp_path / "study" / "recordings" / "take09"
    extra.mkdir()
    (extra / "recording.toml").write_text((tmp_path / "study" / "recordings" / "take01" /
                                           "recording.toml").read_text(), encoding="utf-8")
    with qtbot.waitSignal(window.model.summaryChanged, timeout=TIMEOUT_MS):
        qtbot.mouseClick(overview.refresh_button, qtbot_button())
    assert overview.recordings.rowCount() == 3


def qtbot_button():
    from PySide6.QtCore import Qt
    return Qt.MouseButton.LeftButton


def test_a_folder_that_is_no_study_gives_an_error_dialog(window, tmp_path, captured_errors):
    (tmp_path / "not-a-study").mkdir()
    assert not window.open_study(tmp_path / "not-a-study")
    assert len(captured_errors) == 1
    assert "not-a-study" in captured_errors[0] and "study.toml" in captured_errors[0]
    assert window.model.path is None


def test_a_broken_study_file_gives_an_error_dialog_with_its_message(qtbot, window, tmp_path, rng,
                                                                    captured_errors):
    write_study(tmp_path / "study", rng)
    broken = 'format = "facelab-study/1"\nname = [unclosed\n'
    (tmp_path / "study" / "study.toml").write_text(broken, encoding="utf-8")
    with pytest.raises(tomllib.TOMLDecodeError) as reference:
        tomllib.loads(broken)
    window.open_study(tmp_path / "study")
    qtbot.waitUntil(lambda: len(captured_errors) == 1, timeout=TIMEOUT_MS)
    assert str(tmp_path / "study" / "study.toml") in captured_errors[0]
    assert str(reference.value) in captured_errors[0]
    assert "Traceback" not in captured_errors[0]


def test_an_unexpected_exception_shows_a_message_and_logs_the_traceback(qtbot, window,
                                                                        captured_errors):
    def broken_stage(*, progress=None, cancel=None):
        return 1 / 0

    runner = window.run_job(broken_stage, title="Broken stage")
    with qtbot.waitSignal(runner.finished, timeout=TIMEOUT_MS):
        pass
    assert len(captured_errors) == 1
    assert "Broken stage" in captured_errors[0] and "ZeroDivisionError" in captured_errors[0]
    assert "Traceback" not in captured_errors[0]
    qtbot.waitUntil(lambda: "Traceback" in window.log_panel.text(), timeout=TIMEOUT_MS)
    assert "ZeroDivisionError" in window.log_panel.text()


# --- jobs -----------------------------------------------------------------------------------------
def test_a_job_runs_on_a_worker_thread_and_delivers_its_result(qtbot):
    runner = JobRunner()
    fractions: list[float] = []
    threads: list[int] = []
    runner.progressed.connect(lambda fraction, _message: fractions.append(fraction))

    def job(steps, *, progress=None, cancel=None):
        threads.append(threading.get_ident())
        return counting_job(steps, pause_s=0.002, progress=progress, cancel=cancel)

    with qtbot.waitSignal(runner.succeeded, timeout=TIMEOUT_MS) as blocker:
        runner.start(job, 200, title="Counting")
    assert blocker.args == [sum(range(200))]
    assert threads and threads[0] != threading.get_ident()
    assert fractions[-1] == 1.0
    assert fractions == sorted(fractions)
    assert not runner.is_running()


def test_progress_signals_are_rate_limited(qtbot):
    runner = JobRunner(min_interval_s=0.05)
    fractions: list[float] = []
    runner.progressed.connect(lambda fraction, _message: fractions.append(fraction))
    started = time.monotonic()
    with qtbot.waitSignal(runner.succeeded, timeout=TIMEOUT_MS):
        runner.start(counting_job, 20_000, title="Fast counting")
    elapsed = time.monotonic() - started
    assert fractions[-1] == 1.0
    assert len(fractions) <= elapsed / 0.05 + 2 < 20_000


def test_synchronous_mode_runs_the_job_before_start_returns():
    runner = JobRunner(synchronous=True)
    results, fractions, threads = [], [], []
    runner.succeeded.connect(results.append)
    runner.progressed.connect(lambda fraction, _message: fractions.append(fraction))

    def job(steps, *, progress=None, cancel=None):
        threads.append(threading.get_ident())
        return counting_job(steps, progress=progress, cancel=cancel)

    runner.start(job, 10, title="Counting")
    assert results == [45]
    assert threads == [threading.get_ident()]
    assert fractions[-1] == 1.0


def test_a_function_without_progress_or_cancel_runs_too():
    runner = JobRunner(synchronous=True)
    results = []
    runner.succeeded.connect(results.append)
    runner.start(sorted, [3, 1, 2], title="Sorting")
    assert results == [[1, 2, 3]]


def test_a_busy_runner_refuses_a_second_job(qtbot):
    runner = JobRunner()
    started, saw_cancel = threading.Event(), threading.Event()
    runner.start(wait_for_cancel, started, saw_cancel, title="Waiting")
    assert started.wait(5)
    with pytest.raises(RuntimeError, match="busy"):
        runner.start(counting_job, 3)
    with qtbot.waitSignal(runner.cancelled, timeout=TIMEOUT_MS):
        runner.cancel()


def test_the_cancel_button_cancels_a_running_job(qtbot, window):
    started, saw_cancel = threading.Event(), threading.Event()
    results = []
    runner = window.run_job(wait_for_cancel, started, saw_cancel, title="Long stage",
                            on_success=results.append)
    assert started.wait(5)
    qtbot.waitUntil(lambda: window.job_panel.cancel_button.isVisible(), timeout=TIMEOUT_MS)
    with qtbot.waitSignal(runner.cancelled, timeout=TIMEOUT_MS):
        qtbot.mouseClick(window.job_panel.cancel_button, qtbot_button())
    assert saw_cancel.is_set()
    assert results == []
    assert window.running_jobs() == []
    assert "cancelled" in window.job_panel.label.text()


def test_closing_the_window_cancels_running_jobs_and_waits(qtbot, fake_summary):
    win = MainWindow()
    qtbot.addWidget(win)
    win.show()
    started, saw_cancel = threading.Event(), threading.Event()
    runner = win.run_job(wait_for_cancel, started, saw_cancel, title="Long stage")
    assert started.wait(5)
    cancelled = []
    runner.cancelled.connect(lambda: cancelled.append(True))
    win.close()
    assert saw_cancel.is_set()
    assert cancelled == [True]
    assert not runner.is_running()


# --- demo build and validation as jobs ------------------------------------------------------------
def test_build_demo_runs_as_a_job_and_opens_the_study(qtbot, window, tmp_path, rng, monkeypatch):
    calls = []

    def fake_build_demo(out, *, utterances=40, voices=4, seed=0, rig=None, lab=None,
                        progress=None, cancel=None):
        calls.append((utterances, voices, seed, rig, lab))
        counting_job(5, progress=progress, cancel=cancel)
        write_study(Path(out), rng, name="Demo lab", takes=1)
        return Path(out)

    monkeypatch.setattr(pipeline.demo.build, "build_demo", fake_build_demo)
    out = tmp_path / "demo"
    fractions = []
    with qtbot.waitSignal(window.model.summaryChanged, timeout=TIMEOUT_MS):
        runner = window.build_demo(dialogs.DemoParameters(out=out, utterances=7, voices=2, seed=5,
                                                          rig="wide", lab=tmp_path / "lab.toml"))
        runner.progressed.connect(lambda fraction, _message: fractions.append(fraction))
    assert calls == [(7, 2, 5, "wide", tmp_path / "lab.toml")]
    assert window.model.path == out.resolve()
    assert "Demo lab" in window.windowTitle()
    assert window.tabs.widget(0).recordings.rowCount() == 1


def test_validate_runs_as_a_job_and_lists_the_problems(qtbot, window, tmp_path, monkeypatch):
    problem = types.SimpleNamespace
    fake = lambda path, **_: [problem(path=f"{path}/markers.toml", field="marker 'x'",  # noqa: E731
                                      message="uses colour 'red'"),
                              problem(path=f"{path}/a.wav", field=None, message="is empty")]
    monkeypatch.setattr(main_window, "validate_path", fake)
    shown = []
    monkeypatch.setattr(dialogs.ProblemsDialog, "exec", lambda self: shown.append(self.problems) or 0)
    runner = window.validate(tmp_path)
    with qtbot.waitSignal(runner.finished, timeout=TIMEOUT_MS):
        pass
    assert shown == [[f"{tmp_path}/markers.toml: marker 'x': uses colour 'red'",
                      f"{tmp_path}/a.wav: is empty"]]


def test_build_demo_dialog_asks_for_folder_utterances_voices_and_seed(qtbot, tmp_path):
    dialog = dialogs.BuildDemoDialog(folder="")
    qtbot.addWidget(dialog)
    ok = dialog.buttons.button(dialog.buttons.StandardButton.Ok)
    assert not ok.isEnabled()
    dialog.folder.setText(str(tmp_path / "lab"))
    dialog.utterances.setValue(12)
    dialog.voices.setValue(3)
    dialog.seed.setValue(99)
    assert ok.isEnabled()
    assert dialog.parameters() == dialogs.DemoParameters(out=tmp_path / "lab", utterances=12,
                                                         voices=3, seed=99, rig="bumblebee")
    dialog.rig.setCurrentIndex(dialog.rig.findData("random"))
    dialog.lab.setText(str(tmp_path / "turns.toml"))
    assert dialog.parameters() == dialogs.DemoParameters(out=tmp_path / "lab", utterances=12,
                                                         voices=3, seed=99, rig="random",
                                                         lab=tmp_path / "turns.toml")


def test_the_dialog_offers_every_rig_preset_of_the_demo_lab():
    from pipeline.demo.rig import RIG_PRESETS  # deferred: the demo lab, for this check only

    assert tuple(name for name, _ in dialogs.DEMO_RIGS) == RIG_PRESETS


# --- preferences -----------------------------------------------------------------------------------
def test_preferences_go_to_the_config_dir_only(qtbot, fake_summary, tmp_path, rng, monkeypatch,
                                               config_dir):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(home / ".config"))
    write_study(tmp_path / "study", rng)
    win = MainWindow()
    qtbot.addWidget(win)
    with qtbot.waitSignal(win.model.summaryChanged, timeout=TIMEOUT_MS):
        win.open_study(tmp_path / "study")
    win.close()
    saved = json.loads((config_dir / prefs.FILE_NAME).read_text(encoding="utf-8"))
    assert saved["version"] == prefs.VERSION
    assert saved["recent_studies"] == [str((tmp_path / "study").resolve())]
    assert list(home.rglob("*")) == []
    assert sorted(p.name for p in config_dir.iterdir()) == [prefs.FILE_NAME]
    assert not (tmp_path / "study" / prefs.FILE_NAME).exists()

    again = MainWindow()
    qtbot.addWidget(again)
    entries = [a.text() for a in again.recent_menu.actions()]
    assert any(str((tmp_path / "study").resolve()) in text for text in entries)


def test_preferences_round_trip_and_recent_list(tmp_path):
    path = tmp_path / "p.json"
    value = prefs.Preferences()
    for index in range(prefs.MAX_RECENT + 3):
        value = prefs.with_recent_study(value, tmp_path / f"s{index}")
    value = prefs.with_recent_study(value, tmp_path / "s5")
    value = prefs.with_last_folder(value, "demo", "/data/labs")
    assert prefs.save_preferences(value, path)
    back = prefs.load_preferences(path)
    assert back == value
    assert len(back.recent_studies) == prefs.MAX_RECENT
    assert back.recent_studies[0] == str((tmp_path / "s5").resolve())
    assert len(set(back.recent_studies)) == len(back.recent_studies)


def test_preferences_migrate_from_version_0_and_keep_newer_files(tmp_path):
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"recent": ["/a", "/b"]}), encoding="utf-8")
    assert prefs.load_preferences(old).recent_studies == ("/a", "/b")
    newer = tmp_path / "newer.json"
    content = json.dumps({"version": prefs.VERSION + 1, "recent_studies": ["/x"]})
    newer.write_text(content, encoding="utf-8")
    assert prefs.load_preferences(newer) == prefs.Preferences()
    assert not prefs.save_preferences(prefs.Preferences(recent_studies=("/y",)), newer)
    assert newer.read_text(encoding="utf-8") == content
    broken = tmp_path / "broken.json"
    broken.write_text("{not json", encoding="utf-8")
    assert prefs.load_preferences(broken) == prefs.Preferences()


def test_config_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("FACELAB_CONFIG_DIR", str(tmp_path / "cfg"))
    assert prefs.preferences_path() == tmp_path / "cfg" / prefs.FILE_NAME
    monkeypatch.delenv("FACELAB_CONFIG_DIR")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    if os.name != "nt":
        assert prefs.preferences_path() == tmp_path / "xdg" / "facelab" / prefs.FILE_NAME


# --- the real pipeline behind the overview, the recent list, the entry point ----------------------
def test_the_overview_uses_the_real_summarize_study(qtbot, tmp_path):
    folder = tmp_path / "empty-study"
    folder.mkdir()
    (folder / "study.toml").write_text('format = "facelab-study/1"\nname = "Boş çalışma"\n',
                                       encoding="utf-8")
    reference = pipeline.study.summary.summarize_study(folder)
    win = MainWindow()
    qtbot.addWidget(win)
    with qtbot.waitSignal(win.model.summaryChanged, timeout=TIMEOUT_MS):
        win.open_study(folder)
    overview = win.tabs.widget(0)
    assert overview.heading.text() == reference.name
    assert overview.recordings.rowCount() == len(reference.recordings)
    assert overview.problem_texts() == list(reference.problems)


def test_a_vanished_recent_study_is_dropped_from_the_list(qtbot, fake_summary, tmp_path, rng,
                                                          captured_errors):
    write_study(tmp_path / "study", rng, takes=1)
    win = MainWindow()
    qtbot.addWidget(win)
    with qtbot.waitSignal(win.model.summaryChanged, timeout=TIMEOUT_MS):
        win.open_study(tmp_path / "study")
    (tmp_path / "study").rename(tmp_path / "moved")
    assert win.model.recent_studies() == (str((tmp_path / "study").resolve()),)
    assert not win.open_study(tmp_path / "study")
    assert win.model.recent_studies() == ()
    assert len(captured_errors) == 1 and "is not a folder" in captured_errors[0]


def test_closing_the_study_empties_the_overview(qtbot, window, tmp_path, rng):
    write_study(tmp_path / "study", rng, takes=1)
    with qtbot.waitSignal(window.model.summaryChanged, timeout=TIMEOUT_MS):
        window.open_study(tmp_path / "study")
    overview = window.tabs.widget(0)
    assert overview.stack.currentIndex() == 1
    with qtbot.waitSignal(window.model.studyClosed, timeout=TIMEOUT_MS):
        window.model.close_study()
    assert overview.stack.currentIndex() == 0
    assert window.windowTitle() == "facelab"


def test_python_m_app_has_a_command_line():
    import subprocess
    done = subprocess.run([sys.executable, "-m", "app", "--help"], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1], timeout=60,
                          env={**os.environ, "QT_QPA_PLATFORM": "offscreen"})
    assert done.returncode == 0, done.stderr
    assert "STUDY" in done.stdout.upper()
