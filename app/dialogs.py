"""Dialogs of the shell: errors, problems found by validation, and "Build demo lab".

Consumes messages and problem lists; produces the user's answers (:class:`DemoParameters`).
Each dialog is shown with ``exec()``, which tests replace to capture what would be shown.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from PySide6.QtWidgets import (
    QComboBox,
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


#: The demo lab's rig presets as the dialog offers them (pipeline.demo.rig.RIG_PRESETS; a test
#: keeps the two equal), with what each is.
DEMO_RIGS = (("bumblebee", "Bumblebee: the paper's parallel 120 mm pair, 640×480"),
             ("converging", "converging: a toed-in 200 mm pair, 640×480"),
             ("wide", "wide: a toed-in 250 mm pair, 1280×720"),
             ("random", "random: drawn from the lab file's ranges"))


@dataclass(frozen=True)
class DemoParameters:
    """What to build: the folder, how many utterances, how many voices, the random seed, the rig
    preset and an optional lab configuration file (docs/demo-lab.md)."""
    out: Path
    utterances: int = 40
    voices: int = 4
    seed: int = 0
    rig: str = "bumblebee"
    lab: Path | None = None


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
        self.rig = QComboBox(self)
        for name, text in DEMO_RIGS:
            self.rig.addItem(text, name)
        self.rig.setCurrentIndex(max(0, self.rig.findData(defaults.rig)))
        self.lab = QLineEdit(str(defaults.lab or ""), self)
        self.lab.setPlaceholderText("optional: a lab configuration (.toml)")
        self.lab.setToolTip("layout, head turns, occluders, light, stickers, voices: "
                            "docs/demo-lab.md, 'Lab configurations'")
        browse_lab = QPushButton("Browse…", self)
        browse_lab.clicked.connect(self._browse_lab)
        lab_row = QHBoxLayout()
        lab_row.addWidget(self.lab, 1)
        lab_row.addWidget(browse_lab)
        form = QFormLayout()
        form.addRow("Folder:", row)
        form.addRow("Utterances:", self.utterances)
        form.addRow("Voices:", self.voices)
        form.addRow("Seed:", self.seed)
        form.addRow("Rig:", self.rig)
        form.addRow("Lab file:", lab_row)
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
        lab = self.lab.text().strip()
        return DemoParameters(out=Path(self.folder.text().strip()).expanduser(),
                              utterances=self.utterances.value(), voices=self.voices.value(),
                              seed=self.seed.value(), rig=str(self.rig.currentData()),
                              lab=Path(lab).expanduser() if lab else None)

    def _browse_lab(self) -> None:
        start = self.lab.text().strip() or str(Path.home())
        chosen, _ = QFileDialog.getOpenFileName(self, "Lab configuration", start,
                                                "Lab configuration (*.toml)")
        if chosen:
            self.lab.setText(chosen)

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
