"""A prompt panel: the sentence to read now, in large type, and what comes next.

Consumes a list of sentences (strings, Turkish spelling) and the names of the takes already
recorded; produces ``sentenceChanged(index)`` when the current sentence changes. The take of
sentence ``i`` (0-based) is named :func:`take_name` ``(i)`` = ``s001`` …, so each take's
recording folder is named after its sentence. Page Down / Page Up go to the next / previous
sentence (the owner adds the shortcuts). Run ``python -m widgets.sentence_prompt`` for a demo.
"""
from __future__ import annotations

import sys

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import QApplication, QLabel, QVBoxLayout, QWidget


def take_name(index: int) -> str:
    """Recording-folder name of the take of sentence ``index`` (0-based): ``s001``, ``s002`` …"""
    return f"s{index + 1:03d}"


class SentencePrompt(QWidget):
    """Shows sentence ``current`` of ``sentences`` big, the next one small, and the position."""

    sentenceChanged = Signal(int)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._sentences: list[str] = []
        self._done: set[str] = set()
        self._index = 0
        self.position = QLabel(self)
        self.text = QLabel(self)
        self.text.setWordWrap(True)
        self.text.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.text.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        font = QFont(self.text.font())
        font.setPointSizeF(font.pointSizeF() * 1.8)
        font.setBold(True)
        self.text.setFont(font)
        self.next_text = QLabel(self)
        self.next_text.setWordWrap(True)
        self.next_text.setStyleSheet("color: #777")
        layout = QVBoxLayout(self)
        layout.addWidget(self.position)
        layout.addWidget(self.text, 1)
        layout.addWidget(self.next_text)
        self._show()

    # --- data -----------------------------------------------------------------------------
    def set_sentences(self, sentences, *, done=()) -> None:
        """Show ``sentences``; ``done`` names the takes already recorded (skipped to first)."""
        self._sentences = [str(s) for s in sentences]
        self._done = set(done)
        first = next((i for i in range(len(self._sentences)) if take_name(i) not in self._done), 0)
        self.set_current(first)

    def mark_done(self, index: int) -> None:
        self._done.add(take_name(index))
        self._show()

    def sentences(self) -> list[str]:
        return list(self._sentences)

    def current(self) -> int:
        return self._index

    def current_text(self) -> str:
        return self._sentences[self._index] if self._sentences else ""

    def current_take(self) -> str:
        return take_name(self._index)

    def set_current(self, index: int) -> None:
        if self._sentences:
            index = min(max(int(index), 0), len(self._sentences) - 1)
        else:
            index = 0
        changed = index != self._index
        self._index = index
        self._show()
        if changed:
            self.sentenceChanged.emit(index)

    def next(self) -> None:
        self.set_current(self._index + 1)

    def previous(self) -> None:
        self.set_current(self._index - 1)

    def _show(self) -> None:
        if not self._sentences:
            self.position.setText("No sentence list")
            self.text.setText("—")
            self.next_text.setText("")
            return
        i, n = self._index, len(self._sentences)
        done = " · recorded" if take_name(i) in self._done else ""
        self.position.setText(f"Sentence {i + 1} of {n} — take {take_name(i)}{done}")
        self.text.setText(self._sentences[i])
        self.next_text.setText(f"Next: {self._sentences[i + 1]}" if i + 1 < n else "Last sentence")


def _demo() -> None:  # python -m widgets.sentence_prompt [--grab out.png]


    app = QApplication.instance() or QApplication(sys.argv)
    prompt = SentencePrompt()
    prompt.set_sentences(["Bugün hava çok güzel görünüyor.", "Babam sabah erkenden pazara gitti.",
                          "Şoförün ılık çayı üşüdü mü?"], done={"s001"})
    prompt.resize(500, 200)
    prompt.show()
    if "--grab" in sys.argv:
        app.processEvents()
        prompt.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
