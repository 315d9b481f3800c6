"""Screenshots of the Face tab's three modes on a study with a model and an aligner (under Xvfb).

    xvfb-run -a -s "-screen 0 1400x900x24" .venv/bin/python tools/screenshot_face.py STUDY [OUT_DIR]

Writes OUT_DIR (default docs/screenshots)/face.png (a test take, measured and synthesized side
by side, at its widest jaw opening), face-text.png (typed text spoken by the built-in voice) and
face-live.png (a test recording played as the microphone into the live synthesizer).
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("FACELAB_CONFIG_DIR", tempfile.mkdtemp())  # never touch real preferences


def main() -> int:
    import numpy as np
    from PySide6.QtWidgets import QApplication

    from app.jobs import JobRunner
    from app.study_model import StudyModel
    from app.tabs.context import TabContext
    from app.tabs.face import FaceTab

    study = Path(sys.argv[1])
    out = Path(sys.argv[2] if len(sys.argv) > 2 else "docs/screenshots")
    out.mkdir(parents=True, exist_ok=True)
    from widgets.gl_setup import share_gl_contexts

    share_gl_contexts()
    app = QApplication(sys.argv[:1])
    errors: list[str] = []

    def run_job(fn, *args, title, on_success=None, **kwargs):
        runner = JobRunner(synchronous=True)
        runner.failed.connect(errors.append)
        if on_success is not None:
            runner.succeeded.connect(on_success)
        runner.start(fn, *args, title=title, **kwargs)
        return runner

    model = StudyModel(preferences_file=Path(os.environ["FACELAB_CONFIG_DIR"]) / "prefs.toml")
    tab = FaceTab(TabContext(model, run_job), open_stream=None)
    tab.resize(1300, 720)
    tab.show()
    model.open_study(study)
    corpus = study / "corpus"
    test_ids = (corpus / "test.txt").read_text().split()
    take = corpus / "spk01" / f"{test_ids[0]}.c3d"

    def settle(seconds: float = 0.3) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            app.processEvents()
            time.sleep(0.01)

    tab.open_path(take)
    seq = tab.animation.tracks["measured"]
    tab.seek(int(np.argmax(seq.values[:, 2])) / seq.fps)
    settle()
    tab.grab().save(str(out / "face.png"))

    tab.set_mode(1)
    tab.text_edit.setText("Merhaba, bugün nasılsın?")
    tab.voice_combo.setCurrentIndex(tab.voice_combo.findData("f2"))
    tab.rate_spin.setValue(140)
    tab.say(tab.text_edit.text())
    tab.pause()
    seq = tab.animation.tracks["synthesized"]
    tab.seek(int(np.argmax(seq.values[:, 2])) / seq.fps)
    settle()
    tab.grab().save(str(out / "face-text.png"))

    tab.set_mode(2)
    settle()
    wav = corpus / "spk01" / f"{test_ids[0]}.wav"
    tab.live.play_file(wav)
    best, image = -np.inf, None
    while tab.live.running:                 # grab the tab as drawn when the jaw opens widest
        settle(0.02)
        runner = tab.live.runner
        frames = runner.session.frames if runner is not None else []
        if frames and tab.live.frames_drawn and frames[-1].faps[2] > best:
            best, image = frames[-1].faps[2], tab.grab()
    (image or tab.grab()).save(str(out / "face-live.png"))
    tab.close()
    for message in errors:
        print("error:", message, file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
