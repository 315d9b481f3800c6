"""facelab's main window: menus, one tab per task, the log, and jobs in the status bar.

Consumes user actions; produces calls of pipeline functions run as jobs
(:class:`app.jobs.JobRunner`) and changes of the :class:`app.study_model.StudyModel`.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import QByteArray, QPointF, QRectF, Qt, QTimer
from PySide6.QtGui import QAction, QBrush, QCloseEvent, QColor, QIcon, QKeySequence, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QFileDialog,
    QMainWindow,
    QMenu,
    QMessageBox,
    QTabWidget,
)

import pipeline
from app import dialogs
from app.commands.demo import build_demo_study
from app.job_panel import JobPanel
from app.jobs import JobRunner
from app.log_panel import LogPanel
from app.study_model import StudyModel
from app.tabs.context import TabContext
from app.tabs.evaluation import EvaluationTab
from app.tabs.face import FaceTab
from app.tabs.labeling import LabelingTab
from app.tabs.overview import OverviewTab
from app.tabs.record import RecordTab
from app.tabs.review import ReviewTab
from app.tabs.similarity import SimilarityTab
from app.tabs.training import TrainingTab
from app.tabs.trajectories import TrajectoriesTab
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn
from pipeline.study.validate import validate_path
from widgets.gl_setup import share_gl_contexts

log = logging.getLogger(__name__)

#: seconds to wait for each running job to stop when the window closes
SHUTDOWN_WAIT_S = 60.0
#: The tabs, in tab-bar order.
TABS = (OverviewTab, RecordTab, LabelingTab, ReviewTab, TrainingTab, SimilarityTab, TrajectoriesTab,
        EvaluationTab, FaceTab)


def make_icon() -> QIcon:
    """facelab's icon, drawn here: a face with a few coloured markers."""
    pixmap = QPixmap(64, 64)
    pixmap.fill(Qt.GlobalColor.transparent)
    painter = QPainter(pixmap)
    painter.setRenderHint(QPainter.RenderHint.Antialiasing)
    painter.setPen(QPen(QColor("#5a3d2b"), 2))
    painter.setBrush(QBrush(QColor("#f1c9a5")))
    painter.drawEllipse(QRectF(8, 4, 48, 56))
    painter.setBrush(QBrush(QColor("#333333")))
    for x in (23, 41):
        painter.drawEllipse(QPointF(x, 26), 3, 3)
    painter.setPen(QPen(QColor("#a0303a"), 3))
    painter.setBrush(Qt.BrushStyle.NoBrush)
    painter.drawArc(QRectF(20, 34, 24, 14), 200 * 16, 140 * 16)
    painter.setPen(Qt.PenStyle.NoPen)
    for x, y, colour in ((32, 12, "#1f6fd1"), (17, 40, "#2aa34a"), (47, 40, "#2aa34a"),
                         (32, 52, "#1f6fd1")):
        painter.setBrush(QBrush(QColor(colour)))
        painter.drawEllipse(QPointF(x, y), 2.5, 2.5)
    painter.end()
    return QIcon(pixmap)


def validate_to_messages(path: str, *, progress: ProgressFn | None = None,
                         cancel: CancelFn | None = None) -> list[str]:
    """Run :func:`pipeline.study.validate.validate_path` and give each problem as one line of text."""
    lines = []
    for problem in validate_path(path, progress=progress, cancel=cancel):
        parts = [str(p) for p in (problem.path, problem.field) if p]
        lines.append(": ".join(parts + [problem.message]))
    return lines


class MainWindow(QMainWindow):
    """The main window.

    Parameters
    ----------
    preferences_file
        Where preferences are kept; default in the user config dir (``FACELAB_CONFIG_DIR``).
    synchronous_jobs
        Run every job on the GUI thread before returning (for tests).
    """

    def __init__(self, *, preferences_file: str | os.PathLike | None = None,
                 synchronous_jobs: bool = False) -> None:
        super().__init__()
        self.synchronous_jobs = synchronous_jobs
        self.model = StudyModel(self, preferences_file=preferences_file)
        self._runners: list[JobRunner] = []
        self.setWindowIcon(make_icon())
        self.log_panel = LogPanel(self)
        self.log_panel.attach()
        self.log_dock = QDockWidget("Log", self)
        self.log_dock.setObjectName("log_dock")
        self.log_dock.setWidget(self.log_panel)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, self.log_dock)
        self.job_panel = JobPanel(self)          # before the tabs: they may start jobs
        self.statusBar().addPermanentWidget(self.job_panel)
        self.tabs = QTabWidget(self)
        self.tabs.setDocumentMode(True)
        self.setCentralWidget(self.tabs)
        context = TabContext(model=self.model, run_job=self.run_job)
        for tab_class in TABS:
            self.tabs.addTab(tab_class(context), tab_class.title)
        self._build_menus()
        self.model.studyOpened.connect(self._update_title)
        self.model.studyClosed.connect(self._update_title)
        self.model.summaryChanged.connect(self._update_title)
        self.model.recentChanged.connect(self._fill_recent_menu)
        self._update_title()
        self._restore_layout()

    # --- menus ----------------------------------------------------------------------------
    def _action(self, menu: QMenu, text: str, slot: Callable, shortcut=None, tip: str = "") -> QAction:
        action = QAction(text, self)
        if shortcut is not None:
            action.setShortcut(QKeySequence(shortcut))
        action.setStatusTip(tip)
        action.triggered.connect(lambda _checked=False: slot())
        menu.addAction(action)
        return action

    def _build_menus(self) -> None:
        file_menu = self.menuBar().addMenu("&File")
        self.new_action = self._action(file_menu, "&New study…", self.ask_new_study,
                                       QKeySequence.StandardKey.New, "Create a study in a folder")
        self.open_action = self._action(file_menu, "&Open study…", self.ask_open_study,
                                        QKeySequence.StandardKey.Open, "Open a study folder")
        self.recent_menu = file_menu.addMenu("Open &recent")
        self._fill_recent_menu()
        file_menu.addSeparator()
        self.demo_action = self._action(file_menu, "&Build demo lab…", self.ask_build_demo,
                                        "Ctrl+Shift+D", "Generate a synthetic study with ground truth")
        self.validate_action = self._action(file_menu, "&Validate…", self.ask_validate,
                                            "Ctrl+Shift+V", "Check a study or folder against the formats")
        file_menu.addSeparator()
        self.quit_action = self._action(file_menu, "&Quit", self.close, "Ctrl+Q")
        edit_menu = self.menuBar().addMenu("&Edit")
        self.undo_action = self.model.undo_stack.createUndoAction(self, "&Undo")
        self.undo_action.setShortcuts([QKeySequence("Ctrl+Z")])
        self.redo_action = self.model.undo_stack.createRedoAction(self, "&Redo")
        self.redo_action.setShortcuts([QKeySequence("Ctrl+Shift+Z"), QKeySequence("Ctrl+Y")])
        edit_menu.addAction(self.undo_action)
        edit_menu.addAction(self.redo_action)
        view_menu = self.menuBar().addMenu("&View")
        toggle_log = self.log_dock.toggleViewAction()
        toggle_log.setShortcut(QKeySequence("Ctrl+L"))
        view_menu.addAction(toggle_log)
        help_menu = self.menuBar().addMenu("&Help")
        self._action(help_menu, "&About facelab", self.show_about)

    def _fill_recent_menu(self) -> None:
        self.recent_menu.clear()
        recent = self.model.recent_studies()
        for number, path in enumerate(recent, start=1):
            action = self.recent_menu.addAction(f"&{number % 10}  {path}" if number <= 10 else path)
            action.triggered.connect(lambda _checked=False, p=path: self.open_study(p))
        if not recent:
            self.recent_menu.addAction("No recent studies").setEnabled(False)

    # --- jobs -----------------------------------------------------------------------------
    def run_job(self, fn: Callable, *args: Any, title: str,
                on_success: Callable[[Any], None] | None = None, **kwargs: Any) -> JobRunner:
        """Run ``fn(*args, **kwargs)`` as a job shown in the status bar; errors go to a dialog."""
        runner = JobRunner(self, synchronous=self.synchronous_jobs)
        self.job_panel.watch(runner)
        runner.failed.connect(lambda message: self.show_error(f"{title} failed", message))
        if on_success is not None:
            runner.succeeded.connect(on_success)
        runner.finished.connect(lambda r=runner: self._forget_runner(r))
        self._runners.append(runner)
        runner.start(fn, *args, title=title, **kwargs)
        return runner

    def running_jobs(self) -> list[JobRunner]:
        return [r for r in self._runners if r.is_running()]

    def _forget_runner(self, runner: JobRunner) -> None:
        if runner in self._runners:
            self._runners.remove(runner)
            runner.deleteLater()

    def show_error(self, title: str, message: str) -> None:
        log.warning("%s: %s", title, message)
        dialogs.show_error(self, title, message)

    # --- actions --------------------------------------------------------------------------
    def open_study(self, path: str | os.PathLike) -> bool:
        """Open the study folder ``path``; a problem is shown as an error dialog."""
        try:
            self.model.open_study(path)
        except FacelabError as error:
            if str(Path(path).expanduser().resolve()) in self.model.recent_studies() \
                    and not Path(path).exists():
                self.model.forget_recent(Path(path).expanduser())
            self.show_error("Cannot open study", str(error))
            return False
        self.model.remember_folder("open_study", Path(path).expanduser().resolve().parent)
        return True

    def ask_open_study(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Open study folder",
                                                  self.model.last_folder("open_study"))
        if folder:
            self.open_study(folder)

    def ask_new_study(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Folder for the new study (empty or new)",
                                                  self.model.last_folder("open_study"))
        if not folder:
            return
        try:
            self.model.create_study(folder)
        except FacelabError as error:
            self.show_error("Cannot create study", str(error))

    def ask_build_demo(self) -> None:
        folder = Path(self.model.last_folder("demo")) / "demo-study"
        dialog = dialogs.BuildDemoDialog(self, folder=folder)
        if dialog.exec():
            self.build_demo(dialog.parameters())

    def build_demo(self, parameters: dialogs.DemoParameters) -> JobRunner:
        """Build the demo lab as a job, then open it."""
        self.model.remember_folder("demo", parameters.out.parent)
        return self.run_job(build_demo_study, parameters.out, title="Building demo lab",
                            on_success=self.open_study, utterances=parameters.utterances,
                            voices=parameters.voices, seed=parameters.seed, rig=parameters.rig,
                            lab=parameters.lab)

    def ask_validate(self) -> None:
        start = str(self.model.path) if self.model.path else self.model.last_folder("validate")
        folder = QFileDialog.getExistingDirectory(self, "Folder to validate", start)
        if folder:
            self.model.remember_folder("validate", Path(folder).parent)
            self.validate(folder)

    def validate(self, path: str | os.PathLike) -> JobRunner:
        """Validate ``path`` as a job and list the problems it finds."""
        return self.run_job(validate_to_messages, str(path), title="Validating",
                            on_success=lambda problems: self._show_problems(path, problems))

    def _show_problems(self, path, problems: list[str]) -> None:
        log.info("Validation of %s: %d problem(s)", path, len(problems))
        dialogs.ProblemsDialog(self, path, problems).exec()

    def show_about(self) -> None:
        QMessageBox.about(self, "About facelab",
                          f"<b>facelab {pipeline.__version__}</b><p>Speech-driven 3-D MPEG-4 facial "
                          "animation workbench, Turkish first, after Savran, Arslan and Akarun, "
                          "“Speech Driven MPEG-4 Facial Animation for Turkish”.</p>")

    # --- window ---------------------------------------------------------------------------
    def _update_title(self, *_args) -> None:
        name = self.model.name()
        self.setWindowTitle(f"{name} — facelab" if name else "facelab")

    def _restore_layout(self) -> None:
        preferences = self.model.preferences
        restored = False
        if preferences.window_geometry:
            restored = self.restoreGeometry(QByteArray.fromHex(preferences.window_geometry.encode()))
        if preferences.window_state:
            self.restoreState(QByteArray.fromHex(preferences.window_state.encode()))
        if not restored:
            self.resize(1180, 760)
            self.resizeDocks([self.log_dock], [150], Qt.Orientation.Vertical)

    def closeEvent(self, event: QCloseEvent) -> None:  # noqa: N802 - Qt override
        """Cancel running jobs, wait for them, save the window layout."""
        running = self.running_jobs()
        for runner in running:
            runner.cancel()
        for runner in running:
            if not runner.wait(SHUTDOWN_WAIT_S):
                log.error("%s did not stop within %.0f s", runner.title, SHUTDOWN_WAIT_S)
                runner.wait()
        for index in range(self.tabs.count()):          # tabs with threads or devices stop them
            shutdown = getattr(self.tabs.widget(index), "shutdown", None)
            if callable(shutdown):
                shutdown()
        self.model.set_window_layout(bytes(self.saveGeometry().toHex()).decode(),
                                     bytes(self.saveState().toHex()).decode())
        self.log_panel.detach()
        event.accept()


def run_gui(study: str | None = None, *, argv: list[str] | None = None) -> int:
    """Show the main window (opening ``study`` if given) and run until it closes; exit status."""

    share_gl_contexts()
    app = QApplication.instance() or QApplication(list(argv) if argv is not None else sys.argv[:1])
    app.setApplicationName("facelab")
    app.setApplicationDisplayName("facelab")
    app.setWindowIcon(make_icon())
    window = MainWindow()
    window.show()
    signal.signal(signal.SIGINT, lambda *_: window.close())  # Ctrl+C in the terminal closes
    ticker = QTimer(window)  # lets Python see the signal while Qt's loop runs
    ticker.timeout.connect(lambda: None)
    ticker.start(250)
    if study:
        QTimer.singleShot(0, lambda: window.open_study(study))
    return app.exec()
