"""Save screenshots of the facelab window on a study (run under Xvfb): docs/screenshots/*.png.

    xvfb-run -a -s "-screen 0 1280x800x24" .venv/bin/python tools/screenshot.py STUDY [OUT_DIR] [--tabs]

Writes OUT_DIR/overview.png; with ``--tabs`` also one image per tab, named after it
(``review.png``, ``labeling.png``, ...), each as the tab shows the study when first opened.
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

    every_tab = "--tabs" in sys.argv
    args = [a for a in sys.argv[1:] if a != "--tabs"]
    study = Path(args[0])
    out = Path(args[1] if len(args) > 1 else "docs/screenshots")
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
        if every_tab:
            for index in range(window.tabs.count()):
                window.tabs.setCurrentIndex(index)
                for _ in range(20):
                    app.processEvents()
                name = window.tabs.tabText(index).lower().replace(" ", "_").replace("&", "")
                window.grab().save(str(out / f"{name}.png"))
        app.quit()

    QTimer.singleShot(1500, shoot)
    app.exec()
    return 0


if __name__ == "__main__":
    sys.exit(main())
