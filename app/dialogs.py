"""Dialogs of the shell: errors, problems found by validation, and "Build demo lab".

Consumes messages and problem lists; produces the user's answers (:class:`DemoParameters`).
Each dialog is shown with ``exec()``, which tests replace to capture what would be shown.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QMessageBox,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)


class ErrorDialog(QMessageBox):
    """A modal message box for an error the user can act on: the message, never a traceback."""

    def __init__(self, parent: QWidget | None, title: str, message: str) -> None:
        super().__init__(QMessageBox.Icon.Warning, title, message, QMessageBox.StandardButton.Ok,
                         parent)


def show_error(parent: QWidget | None, title: str, message: str) -> None:
    """Show ``message`` in an :class:`ErrorDialog` and wait for the user to close it."""
    ErrorDialog(parent, title, message).exec()


class ProblemsDialog(QDialog):
    """Lists the problems ``validate`` found in a file or folder (or says there are none)."""

    def __init__(self, parent: QWidget | None, target: str | Path, problems: list[str]) -> None:
        super().__init__(parent)
        self.setWindowTitle("Validation")
        self.problems = list(problems)
        if self.problems:
            heading = f"{len(self.problems)} problem(s) in {target}:"
        else:
            heading = f"No problems found in {target}."
        label = QLabel(heading, self)
        label.setWordWrap(True)
        self.list = QListWidget(self)
        self.list.addItems(self.problems)
        self.list.setVisible(bool(self.problems))
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close, self)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(label)
        layout.addWidget(self.list)
        layout.addWidget(buttons)
        self.resize(720, 360 if self.problems else 120)


@dataclass(frozen=True)
class DemoParameters:
    """What to build: the folder, how many utterances, how many voices, the random seed."""
    out: Path
    utterances: int = 40
    voices: int = 4
    seed: int = 0


class BuildDemoDialog(QDialog):
    """Asks for the demo lab's folder, number of utterances and voices, and the seed."""

    def __init__(self, parent: QWidget | None = None, *, folder: str | Path = "",
                 defaults: DemoParameters | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Build demo lab")
        defaults = defaults or DemoParameters(out=Path(folder))
        intro = QLabel("Generates a complete study of a synthetic speaker with markers "
                       "(stereo video, audio, calibration) and its ground truth.", self)
        intro.setWordWrap(True)
        self.folder = QLineEdit(str(folder), self)
        self.folder.setPlaceholderText("an empty or new folder")
        browse = QPushButton("Browse…", self)
        browse.clicked.connect(self._browse)
        row = QHBoxLayout()
        row.addWidget(self.folder, 1)
        row.addWidget(browse)
        self.utterances = _spin(2, 1000, defaults.utterances, "sentences read by every voice")
        self.voices = _spin(1, 13, defaults.voices, "speakers, the one with markers included")
        self.seed = _spin(0, 2**31 - 1, defaults.seed, "same seed, same study")
        form = QFormLayout()
        form.addRow("Folder:", row)
        form.addRow("Utterances:", self.utterances)
        form.addRow("Voices:", self.voices)
        form.addRow("Seed:", self.seed)
        self.buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel, self)
        self.buttons.button(QDialogButtonBox.StandardButton.Ok).setText("Build")
        self.buttons.accepted.connect(self.accept)
        self.buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(intro)
        layout.addLayout(form)
        layout.addWidget(self.buttons)
        self.folder.textChanged.connect(self._update_ok)
        self._update_ok()
        self.resize(560, self.sizeHint().height())

    def parameters(self) -> DemoParameters:
        return DemoParameters(out=Path(self.folder.text().strip()).expanduser(),
                              utterances=self.utterances.value(), voices=self.voices.value(),
                              seed=self.seed.value())

    def _update_ok(self) -> None:
        ok = self.buttons.button(QDialogButtonBox.StandardButton.Ok)
        ok.setEnabled(bool(self.folder.text().strip()))

    def _browse(self) -> None:
        start = self.folder.text().strip() or str(Path.home())
        chosen = QFileDialog.getExistingDirectory(self, "Folder for the demo lab", start)
        if chosen:
            self.folder.setText(chosen)


def _spin(low: int, high: int, value: int, tip: str) -> QSpinBox:
    spin = QSpinBox()
    spin.setRange(low, high)
    spin.setValue(value)
    spin.setToolTip(tip)
    return spin
