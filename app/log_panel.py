"""A read-only view of facelab's log, fed from Python logging (any thread).

Consumes log records of the ``app`` and ``pipeline`` loggers; produces lines in a text view.
"""
from __future__ import annotations

import logging

from PySide6.QtCore import QObject, Signal, Slot
from PySide6.QtGui import QFontDatabase
from PySide6.QtWidgets import QPlainTextEdit, QVBoxLayout, QWidget

LOGGERS = ("app", "pipeline")
MAX_LINES = 5000


class _Bridge(QObject):
    recorded = Signal(str, int)


class QtLogHandler(logging.Handler):
    """A logging handler that hands formatted records to the GUI thread through a signal."""

    def __init__(self, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.bridge = _Bridge()
        self.setFormatter(logging.Formatter("%(asctime)s  %(levelname)-7s  %(message)s",
                                            datefmt="%H:%M:%S"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.bridge.recorded.emit(self.format(record), record.levelno)
        except RuntimeError:  # the view is gone (window closed)
            pass


class LogPanel(QWidget):
    """Shows log lines; call :meth:`attach` to start, :meth:`detach` when closing."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.view = QPlainTextEdit(self)
        self.view.setReadOnly(True)
        self.view.setMaximumBlockCount(MAX_LINES)
        self.view.setFont(QFontDatabase.systemFont(QFontDatabase.SystemFont.FixedFont))
        self.view.setPlaceholderText("Messages from facelab appear here.")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.view)
        self.handler = QtLogHandler()
        self.handler.bridge.recorded.connect(self.append)
        self._attached: list[logging.Logger] = []

    def attach(self, names: tuple[str, ...] = LOGGERS) -> None:
        """Receive the records of the loggers ``names`` (INFO and above)."""
        for name in names:
            logger = logging.getLogger(name)
            if logger.level == logging.NOTSET or logger.level > logging.INFO:
                logger.setLevel(logging.INFO)
            logger.addHandler(self.handler)
            self._attached.append(logger)

    def detach(self) -> None:
        for logger in self._attached:
            logger.removeHandler(self.handler)
        self._attached.clear()

    @Slot(str, int)
    def append(self, line: str, level: int = logging.INFO) -> None:
        if level >= logging.ERROR:
            self.view.appendHtml(f'<span style="color:#b00020">{_escape(line)}</span>')
        elif level >= logging.WARNING:
            self.view.appendHtml(f'<span style="color:#8a5a00">{_escape(line)}</span>')
        else:
            self.view.appendPlainText(line)

    def text(self) -> str:
        return self.view.toPlainText()


def _escape(text: str) -> str:
    return (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace("  ", "&nbsp; "))
