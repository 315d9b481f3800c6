"""Study folders: create_study, is_study, summarize_study against soundfile and the files written."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest
import soundfile

from pipeline.core.errors import FacelabError
from pipeline.study.layout import create_study, is_study
from pipeline.study.summary import StudySummary, summarize_study
from tests.fixtures.studies import make_study


def test_create_study(tmp_path):
    path = create_study(tmp_path / "new", "Ağız hareketleri")
    raw = tomllib.loads((path / "study.toml").read_text(encoding="utf-8"))
    assert raw["format"] == "facelab-study/1" and raw["name"] == "Ağız hareketleri" and "created" in raw
    assert is_study(path) and (path / "recordings").is_dir()
    before = (path / "study.toml").read_bytes()
    assert create_study(path, "other") == path and (path / "study.toml").read_bytes() == before


def test_create_study_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "thesis.pdf").write_bytes(b"%PDF")
    with pytest.raises(FacelabError, match="not empty and is not a study") as info:
        create_study(tmp_path / "stuff", "x")
    assert info.value.path == str(tmp_path / "stuff")
    assert not (tmp_path / "stuff" / "study.toml").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(FacelabError, match="is a file"):
        create_study(tmp_path / "file", "x")


def test_is_study(tmp_path):
    assert not is_study(tmp_path)
    (tmp_path / "study.toml").write_text('format = "facelab-corpus/1"\n', encoding="utf-8")
    assert not is_study(tmp_path)
    (tmp_path / "study.toml").write_text('format = "facelab-study/1"\nname = "x"\n', encoding="utf-8")
    assert is_study(tmp_path)


def test_summarize_study(tmp_path):
    study = make_study(tmp_path)
    summary = summarize_study(study)
    assert isinstance(summary, StudySummary) and summary.name == "Test study" and summary.problems == ()
    assert [r.name for r in summary.recordings] == ["take01", "take02"]
    take01, take02 = summary.recordings
    assert (take01.n_frames, take02.n_frames) == (5, 4) and take01.fps == 30.0
    assert take01.n_utterances == 2 and take02.n_utterances == 1 and take01.complete
    wav_s = {p: soundfile.info(p).duration for p in study.rglob("*.wav") if "corpus" not in p.parts}
    assert take01.duration_s == pytest.approx(wav_s[study / "recordings" / "take01" / "audio.wav"])
    kinds = {(s.speaker, s.kind): s for s in summary.speakers}
    assert set(kinds) == {("spk01", "audio-visual"), ("spk02", "audio-only")}
    assert kinds[("spk01", "audio-visual")].n_utterances == 3
    assert kinds[("spk02", "audio-only")].duration_s == pytest.approx(
        sum(d for p, d in wav_s.items() if "audio_only" in p.parts))
    assert summary.total_audio_s == pytest.approx(sum(wav_s.values()))
    assert summary.n_utterances == len({"u001", "u002", "take02"})
    assert summary.computed == {"calibration": True, "tracking": False, "corpus": True, "alignment": False,
                                "model": False, "evaluation": True}
    assert summary.has_truth and "created" in summary.extra


def test_summary_of_a_broken_study_lists_its_problems(tmp_path):
    study = make_study(tmp_path)
    soundfile.write(study / "recordings" / "take02" / "audio.wav", np.zeros((10, 2)), 8000)
    (study / "recordings" / "take01" / "frames.csv").unlink()
    summary = summarize_study(study)
    take01, take02 = summary.recordings
    assert not take01.complete and take01.n_frames == 0 and take01.speaker == "spk01"
    assert not take02.complete and take02.n_frames == 4
    assert any("take02/audio.wav" in p and "2 channels" in p for p in summary.problems)
    assert any("frames.csv" in p and "does not exist" in p for p in summary.problems)
    with pytest.raises(FacelabError, match="not a study"):
        summarize_study(tmp_path)
