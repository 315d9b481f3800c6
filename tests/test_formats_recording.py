"""Recording folders (FORMATS.md §3): a tiny FFV1 take written with OpenCV, read back and refused."""
from __future__ import annotations

import csv
import tomllib

import cv2
import numpy as np
import pytest
import soundfile
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import FacelabError
from pipeline.formats.recording import (
    RecordingManifest,
    Utterance,
    check_recording,
    read_frames_csv,
    read_recording,
    video_frame_count,
    write_frames_csv,
    write_manifest,
    write_utterances_csv,
)
from tests.fixtures.formats import make_recording, write_video


def test_round_trip(tmp_path):
    folder = tmp_path / "take01"
    times = make_recording(folder)
    rec = read_recording(folder)
    np.testing.assert_array_equal(rec.frame_times_s, times)           # repr() floats: exact
    np.testing.assert_array_equal(rec.frame_times, times)
    assert rec.n_frames == 5 and rec.manifest.speaker == "spk01" and rec.manifest.fps == 30.0
    assert rec.manifest.complete and rec.manifest.text == "Çiğ köfte yiyoruz."
    assert [u.id for u in rec.utterances] == ["u001", "u002"]
    assert rec.utterances[0].text == "Şoför ığdırlı güzel bir öğün yedi." and rec.utterances[1].end_s == 0.95
    assert rec.calibration_path == (folder / "calibration.yaml").resolve()
    assert rec.duration_s == pytest.approx(soundfile.info(folder / "audio.wav").duration)
    # independent readers of the files written
    with open(folder / "frames.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["frame", "t_left", "t_right"] and len(rows) == 6 and float(rows[3][2]) == times[2, 1]
    raw = tomllib.loads((folder / "recording.toml").read_text(encoding="utf-8"))
    assert raw["format"] == "facelab-recording/1" and raw["neutral_frame"] == 0


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-6, 10.0), st.floats(1e-6, 10.0)), min_size=1, max_size=20),
       st.floats(0.0, 100.0))
def test_frames_csv_round_trip_is_exact(tmp_path_factory, steps, start):
    """Any increasing float times survive the CSV exactly (written with repr)."""
    times = start + np.cumsum(np.array(steps), axis=0)
    path = tmp_path_factory.mktemp("frames") / "frames.csv"
    write_frames_csv(path, times)
    np.testing.assert_array_equal(read_frames_csv(path), times)


def test_without_utterances_csv_the_take_is_one_utterance(tmp_path):
    folder = tmp_path / "take02"
    make_recording(folder, utterances=False)
    (u,) = read_recording(folder).utterances
    assert (u.id, u.start_s, u.text) == ("take02", 0.0, "Çiğ köfte yiyoruz.")
    assert u.end_s == pytest.approx(soundfile.info(folder / "audio.wav").duration)


def test_incomplete_take_keeps_note(tmp_path):
    folder = tmp_path / "take03"
    make_recording(folder)
    write_manifest(RecordingManifest(speaker="spk01", fps=30.0, complete=False, note="disk full"), folder)
    rec = read_recording(folder)
    assert not rec.manifest.complete and rec.manifest.note == "disk full"


def test_video_frame_count_matches_grabbing(tmp_path):
    path = tmp_path / "v.mkv"
    write_video(path, 7)
    capture = cv2.VideoCapture(str(path))
    grabbed = 0
    while capture.grab():
        grabbed += 1
    capture.release()
    assert video_frame_count(path) == grabbed == 7
    assert video_frame_count(path, expected=3) == 7


def test_left_right_frame_count_mismatch(tmp_path):
    folder = tmp_path / "take"
    make_recording(folder, n_frames=5, n_right=4)
    with pytest.raises(FacelabError, match="left.mkv has 5 frames but right.mkv has 4") as info:
        read_recording(folder)
    assert info.value.path == str(folder)


def test_frames_csv_rows_must_match_videos(tmp_path):
    folder = tmp_path / "take"
    times = make_recording(folder, n_frames=5)
    write_frames_csv(folder / "frames.csv", times[:4])
    with pytest.raises(FacelabError, match="has 4 rows but the videos have 5 frames") as info:
        read_recording(folder)
    assert info.value.path.endswith("frames.csv")


def test_frames_csv_out_of_order_names_the_row(tmp_path):
    folder = tmp_path / "take"
    times = make_recording(folder)
    times[3, 0] = times[1, 0]
    write_frames_csv(folder / "frames.csv", times)
    with pytest.raises(FacelabError, match="t_left .* is out of order") as info:
        read_frames_csv(folder / "frames.csv")
    assert info.value.field == "row 4 (line 5)" and info.value.path.endswith("frames.csv")
    with pytest.raises(FacelabError, match="out of order"):
        read_recording(folder)


def test_frames_csv_header_and_numbering(tmp_path):
    path = tmp_path / "frames.csv"
    path.write_text("frame,tl,tr\n0,0.0,0.0\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="header") as info:
        read_frames_csv(path)
    assert info.value.field == "line 1"
    path.write_text("frame,t_left,t_right\n0,0.0,0.0\n2,0.1,0.1\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="expected 1"):
        read_frames_csv(path)


@pytest.mark.parametrize("channels, audio_s, words", [(2, 1.0, "2 channels"), (1, 0.0, "empty")])
def test_audio_must_be_mono_and_not_empty(tmp_path, channels, audio_s, words):
    folder = tmp_path / "take"
    make_recording(folder, channels=channels, audio_s=audio_s, utterances=False)
    with pytest.raises(FacelabError, match=words) as info:
        read_recording(folder)
    assert info.value.path.endswith("audio.wav")


def test_manifest_problems(tmp_path):
    folder = tmp_path / "take"
    make_recording(folder)
    text = (folder / "recording.toml").read_text(encoding="utf-8")
    (folder / "recording.toml").write_text(text.replace('speaker = "spk01"\n', ""), encoding="utf-8")
    with pytest.raises(FacelabError, match="missing") as info:
        read_recording(folder)
    assert info.value.field == "speaker" and info.value.path.endswith("recording.toml")
    (folder / "recording.toml").write_text(text.replace("facelab-recording/1", "facelab-recording/2"),
                                           encoding="utf-8")
    with pytest.raises(FacelabError, match="version 2"):
        read_recording(folder)
    (folder / "recording.toml").write_text(text.replace('"calibration.yaml"', '"../rig/cal.yaml"'),
                                           encoding="utf-8")
    with pytest.raises(FacelabError, match="does not exist") as info:
        read_recording(folder)
    assert info.value.field == "calibration"


def test_every_problem_is_collected(tmp_path):
    folder = tmp_path / "take"
    make_recording(folder, n_right=3, channels=2)
    (folder / "utterances.csv").write_text("id,start,end,text\nu1,0.5,0.2,x\n", encoding="utf-8")
    recording, errors = check_recording(folder)
    messages = " | ".join(str(e) for e in errors)
    assert recording is None and len(errors) == 3, messages
    assert "right.mkv has 3" in messages and "2 channels" in messages and "start < end" in messages


def test_missing_video(tmp_path):
    folder = tmp_path / "take"
    make_recording(folder)
    (folder / "right.mkv").unlink()
    with pytest.raises(FacelabError, match="video file does not exist") as info:
        read_recording(folder)
    assert info.value.path.endswith("right.mkv")


# --- contained ids and paths (issue #16) -------------------------------------------------------

@pytest.mark.parametrize("bad_id", ["../../../../elsewhere/PWNED", "/abs", ".hidden", "..", "a b", "a\\b",
                                    "x" * 129, "-rf"])
def test_utterance_ids_that_would_leave_the_corpus_are_refused(tmp_path, bad_id):
    folder = tmp_path / "take"
    make_recording(folder)
    with (folder / "utterances.csv").open("w", encoding="utf-8", newline="") as handle:
        csv.writer(handle).writerows([["id", "start", "end", "text"], [bad_id, "0.1", "0.4", "x"]])
    recording, errors = check_recording(folder)
    assert recording is None and len(errors) == 1
    assert errors[0].field == "row 1 (line 2)" and "not a valid name" in errors[0].message
    assert errors[0].path.endswith("utterances.csv")


@pytest.mark.parametrize("key, value, words", [
    ("speaker", "../../elsewhere", "not a valid name"),
    ("speaker", "", "not a valid name"),
    ("calibration", "/etc/passwd", "absolute path"),
    ("calibration", "../../../../etc/passwd", "expected a .yaml or .yml file"),
    ("calibration", "C:/rig/calibration.yaml", "absolute path"),
    ("markers", "..\\markers.toml", "/ separators"),
    ("markers", "markers.yaml", "expected a .toml file"),
    ("calibration", "a/" * 600 + "c.yaml", "too long"),
    ("markers", "m" * 300 + ".toml", "too long"),
])
def test_manifest_names_and_paths_are_checked(tmp_path, key, value, words):
    folder = tmp_path / "take"
    make_recording(folder)
    manifest = tomllib.loads((folder / "recording.toml").read_text(encoding="utf-8"))
    manifest[key] = value
    (folder / "recording.toml").write_text(tomli_w.dumps(manifest), encoding="utf-8")
    with pytest.raises(FacelabError, match=words) as info:
        read_recording(folder)
    assert info.value.field == key and info.value.path.endswith("recording.toml")


def test_a_shared_rig_file_outside_the_take_is_allowed(tmp_path):
    """FORMATS.md §3: calibration and markers may point to a shared rig file."""
    folder = tmp_path / "recordings" / "take01"
    make_recording(folder)
    (tmp_path / "rig").mkdir()
    (folder / "calibration.yaml").rename(tmp_path / "rig" / "calibration.yaml")
    write_manifest(RecordingManifest(speaker="spk01", fps=30.0, calibration="../../rig/calibration.yaml"), folder)
    assert read_recording(folder).calibration_path == tmp_path / "rig" / "calibration.yaml"


def test_a_take_without_utterances_csv_needs_a_folder_name_that_is_an_id(tmp_path):
    folder = tmp_path / "take 01"
    make_recording(folder, utterances=False)
    with pytest.raises(FacelabError, match="not a valid utterance id"):
        read_recording(folder)
    (folder / "utterances.csv").write_text("id,start,end,text\nu001,0.1,0.5,Çiğ köfte.\n", encoding="utf-8")
    assert [u.id for u in read_recording(folder).utterances] == ["u001"]


def test_writers_refuse_names_that_are_not_ids(tmp_path):
    with pytest.raises(FacelabError, match="speaker '../x'"):
        write_manifest(RecordingManifest(speaker="../x", fps=30.0), tmp_path)
    with pytest.raises(FacelabError, match="utterance id '/tmp/x'"):
        write_utterances_csv(tmp_path / "utterances.csv", [Utterance("/tmp/x", 0.0, 1.0, "")])
    assert not list(tmp_path.iterdir())


def test_csv_that_python_cannot_parse_gives_a_facelab_error(tmp_path):
    path = tmp_path / "frames.csv"
    path.write_text("frame,t_left,t_right\n0,\"" + "9" * 200_000 + "\",0.1\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="field larger than field limit") as info:
        read_frames_csv(path)
    assert info.value.field == "line 2"


def test_every_manifest_problem_is_collected(tmp_path):
    folder = tmp_path / "take"
    make_recording(folder)
    text = (folder / "recording.toml").read_text(encoding="utf-8")
    text = text.replace('"spk01"', '"../x"').replace('"calibration.yaml"', '"/etc/passwd"')
    (folder / "recording.toml").write_text(text.replace("fps = 30.0", "fps = -1.0"), encoding="utf-8")
    recording, errors = check_recording(folder)
    assert recording is None and sorted(e.field for e in errors) == ["calibration", "fps", "speaker"]
