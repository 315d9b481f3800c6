"""One OpenGL set-up that must happen before the ``QApplication`` exists.

pyqtgraph's 3-D views compile their shader programs once per process and reuse them in every
view; without shared OpenGL contexts, a view opened after another was destroyed uses programs
of a dead context (GL error 1281, and a crash on some drivers). Sharing the contexts makes
those programs valid in every view.
"""
from __future__ import annotations

from PySide6.QtCore import QCoreApplication, Qt


def share_gl_contexts() -> None:
    """Ask Qt to share OpenGL contexts between widgets; call before creating the application."""
    if QCoreApplication.instance() is None:
        QCoreApplication.setAttribute(Qt.ApplicationAttribute.AA_ShareOpenGLContexts, True)
