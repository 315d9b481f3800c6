"""Status-bar widget for jobs: what runs, a progress bar and a Cancel button.

Consumes :class:`app.jobs.JobRunner` signals; produces ``cancel()`` calls. When several jobs
run, it shows the one started last.
"""
from __future__ import annotations

from PySide6.QtCore import Slot
from PySide6.QtWidgets import QHBoxLayout, QLabel, QProgressBar, QPushButton, QWidget

from app.jobs import JobRunner

STEPS = 1000


class JobPanel(QWidget):
    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.label = QLabel("Ready", self)
        self.bar = QProgressBar(self)
        self.bar.setRange(0, STEPS)
        self.bar.setFixedWidth(220)
        self.bar.setFormat("%p %")
        self.cancel_button = QPushButton("Cancel", self)
        self.cancel_button.setToolTip("Stop the running job")
        self.cancel_button.clicked.connect(self._cancel_current)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(4, 0, 4, 0)
        layout.addWidget(self.label)
        layout.addWidget(self.bar)
        layout.addWidget(self.cancel_button)
        self._running: list[JobRunner] = []
        self._show_idle("Ready")

    def watch(self, runner: JobRunner) -> None:
        """Show ``runner``'s jobs from now on."""
        runner.started.connect(lambda title, r=runner: self._on_started(r, title))
        runner.progressed.connect(lambda f, m, r=runner: self._on_progressed(r, f, m))
        runner.succeeded.connect(lambda _result, r=runner: self._on_ended(r, "done"))
        runner.failed.connect(lambda _message, r=runner: self._on_ended(r, "failed"))
        runner.cancelled.connect(lambda r=runner: self._on_ended(r, "cancelled"))

    def current(self) -> JobRunner | None:
        return self._running[-1] if self._running else None

    def _on_started(self, runner: JobRunner, title: str) -> None:
        if runner in self._running:
            self._running.remove(runner)
        self._running.append(runner)
        self.bar.setValue(0)
        self.label.setText(f"{title}…")
        self.bar.show()
        self.cancel_button.show()
        self.cancel_button.setEnabled(True)

    def _on_progressed(self, runner: JobRunner, fraction: float, message: str) -> None:
        if runner is not self.current():
            return
        self.bar.setValue(round(fraction * STEPS))
        if runner.cancel_requested():
            return
        self.label.setText(f"{runner.title}: {message}" if message else f"{runner.title}…")

    def _on_ended(self, runner: JobRunner, how: str) -> None:
        if runner in self._running:
            self._running.remove(runner)
        if self._running:
            latest = self._running[-1]
            self.label.setText(f"{latest.title}…")
        else:
            self._show_idle(f"{runner.title}: {how}")

    def _show_idle(self, text: str) -> None:
        self.label.setText(text)
        self.bar.hide()
        self.cancel_button.hide()

    @Slot()
    def _cancel_current(self) -> None:
        runner = self.current()
        if runner is not None:
            runner.cancel()
            self.cancel_button.setEnabled(False)
            self.label.setText(f"{runner.title}: cancelling…")
