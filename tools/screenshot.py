"""Save screenshots of the facelab window on a study (run under Xvfb): docs/screenshots/*.png.

    xvfb-run -a -s "-screen 0 1280x800x24" .venv/bin/python tools/screenshot.py STUDY [OUT_DIR]
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("FACELAB_CONFIG_DIR", tempfile.mkdtemp())  # never touch real preferences


def main() -> int:
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    from app.main_window import MainWindow

    study = Path(sys.argv[1])
    out = Path(sys.argv[2] if len(sys.argv) > 2 else "docs/screenshots")
    out.mkdir(parents=True, exist_ok=True)
    from widgets.gl_setup import share_gl_contexts

    share_gl_contexts()
    app = QApplication(sys.argv[:1])
    window = MainWindow()
    window.resize(1280, 780)
    window.show()
    window.open_study(study)

    def shoot():
        if window.running_jobs():
            QTimer.singleShot(300, shoot)
            return
        window.grab().save(str(out / "overview.png"))
        app.quit()

    QTimer.singleShot(1500, shoot)
    app.exec()
    return 0


if __name__ == "__main__":
    sys.exit(main())
