"""``validate_path``: every problem of a study is reported, each naming its file."""
from __future__ import annotations

import numpy as np
import pytest
import soundfile

from pipeline.core.errors import CancelledError
from pipeline.formats.textgrid import Alignment, Interval, write_textgrid
from pipeline.study.validate import Problem, validate_path
from tests.fixtures.formats import raw_calibration_values, sample_calibration, write_raw_calibration, write_video
from tests.fixtures.studies import make_study


def test_a_valid_study_has_no_problems(tmp_path):
    assert validate_path(make_study(tmp_path)) == []


def test_every_problem_is_reported(tmp_path):
    study = make_study(tmp_path)
    # 1: NaN in the rig calibration
    cal = sample_calibration()
    values = raw_calibration_values(cal, T=np.array([[np.nan], [0.0], [0.0]]))
    write_raw_calibration(study / "rig" / "calibration.yaml", **values)
    # 2: a take whose right stream is short; 3: its audio is stereo
    write_video(study / "recordings" / "take01" / "right.mkv", 3)
    soundfile.write(study / "recordings" / "take01" / "audio.wav", np.zeros((100, 2)), 8000)
    # 4: an audio-only wav without transcript
    soundfile.write(study / "audio_only" / "spk02" / "u003.wav", np.zeros(100), 16000)
    # 5: a corpus TextGrid with a label outside tr29
    bad = Alignment((Interval(0.0, 0.04, "sil"), Interval(0.04, 0.1, "zh")), None, 0.1)
    write_textgrid(bad, study / "corpus" / "spk01" / "u002.TextGrid")
    # 6: a broken truth C3D
    (study / "truth" / "u001.c3d").write_bytes(b"\0" * 64)
    # 7: a malformed markers.toml
    (study / "markers.toml").write_text('format = "facelab-markers/1"\n[colors\n', encoding="utf-8")
    problems = validate_path(study)
    text = "\n".join(str(p) for p in problems)
    expected = [("rig/calibration.yaml", "T"), ("take01", "right.mkv has 3"), ("audio.wav", "2 channels"),
                ("u003.wav", "no transcript"), ("u002.TextGrid", "'zh'"), ("truth/u001.c3d", "C3D"),
                ("study/markers.toml", "not valid TOML")]
    assert len(problems) == len(expected), text
    for where, words in expected:
        assert any(where in p.path and words in str(p) for p in problems), (where, words, text)
    assert all(isinstance(p, Problem) and p.message for p in problems)


@pytest.mark.parametrize("name, content, words", [
    ("notes.docx", b"x", "not a file type facelab knows"),
    ("thing.toml", b'name = "x"\n', "no facelab format string"),
    ("board.toml", b'format = "facelab-board/9"\n', "version 9"),
])
def test_single_files(tmp_path, name, content, words):
    path = tmp_path / name
    path.write_bytes(content)
    (problem,) = validate_path(path)
    assert problem.path == str(path) and words in problem.message


def test_single_valid_files_and_folders(tmp_path):
    study = make_study(tmp_path)
    for path in (study / "rig" / "calibration.yaml", study / "markers.toml", study / "recordings" / "take01",
                 study / "corpus", study / "corpus" / "spk01" / "u001.c3d", study / "results" / "evaluation.json",
                 study / "recordings" / "take01" / "frames.csv", study / "truth" / "alignment" / "u001.TextGrid",
                 study / "recordings" / "take01" / "recording.toml"):
        assert validate_path(path) == [], path
    assert "does not exist" in validate_path(tmp_path / "none")[0].message
    (tmp_path / "empty").mkdir()
    assert "not a study, corpus or recording" in validate_path(tmp_path / "empty")[0].message


def test_progress_and_cancel(tmp_path):
    study = make_study(tmp_path)
    seen = []
    validate_path(study, progress=lambda f, m: seen.append(f))
    assert seen[-1] == 1.0 and seen == sorted(seen)
    with pytest.raises(CancelledError):
        validate_path(study, cancel=lambda: True)
