"""The demo lab: every file it writes passes the readers, and its truth is self-consistent."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import cv2
import ezc3d
import numpy as np
import pytest
import soundfile as sf
from praatio import textgrid as praat_textgrid
from scipy.spatial.transform import Rotation

from pipeline.core.errors import FacelabError
from pipeline.demo.build import build_demo
from pipeline.formats.calibration import read_calibration
from pipeline.formats.markers import read_markers
from pipeline.formats.recording import read_recording
from pipeline.formats.textgrid import read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.study.validate import validate_path

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(demo_study) -> Path:
    return demo_study


def test_progress_rises_to_one(demo_study, demo_progress):
    seen = demo_progress
    assert seen[-1] == 1.0 and all(b >= a - 1e-9 for a, b in zip(seen, seen[1:]))


def _points(path: Path) -> dict:
    rows = {}
    with open(path, newline="") as handle:
        for r in csv.DictReader(handle):
            rows[(int(r["frame"]), r["camera"], r["marker"])] = (
                float(r["x_px"]), float(r["y_px"]), r["visible"] == "1")
    return rows


def test_everything_the_demo_writes_validates(study):
    assert validate_path(study) == []
    assert len(list((study / "recordings").iterdir())) == 2        # 6 utterances, 5 per take
    assert sorted(p.name for p in (study / "audio_only").iterdir()) == ["spk02"]


def test_independent_readers_read_the_files(study):
    fs = cv2.FileStorage(str(study / "rig" / "calibration.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("format").string() == "facelab-calibration/1"
    assert fs.getNode("K1").mat().shape == (3, 3) and fs.getNode("T").mat().shape == (3, 1)
    fs.release()
    c3d = ezc3d.c3d(str(study / "truth" / "takes" / "take01" / "rig.c3d"))
    assert c3d["parameters"]["POINT"]["UNITS"]["value"][0] == "mm"
    assert c3d["parameters"]["POINT"]["RATE"]["value"][0] == pytest.approx(30.0)
    tg = praat_textgrid.openTextgrid(str(study / "truth" / "speakers" / "spk01" / "u001.TextGrid"),
                                     includeEmptyIntervals=True)
    assert "phones" in tg.tierNames
    audio, rate = sf.read(str(study / "recordings" / "take01" / "audio.wav"))
    assert audio.ndim == 1 and rate == 22050 and np.abs(audio).max() > 0.05
    rec = read_recording(study / "recordings" / "take01")
    cap = cv2.VideoCapture(str(rec.left_path))
    ok, frame = cap.read()
    assert ok and frame.shape == (480, 640, 3)
    assert rec.n_frames == int(cap.get(cv2.CAP_PROP_FRAME_COUNT))


def test_projected_3d_truth_equals_2d_truth(study):
    cal = read_calibration(study / "truth" / "calibration.yaml")
    take = study / "truth" / "takes" / "take01"
    rig = read_c3d(take / "rig.c3d")
    points = _points(take / "points2d.csv")
    n, m, _ = rig.positions_mm.shape
    rvec_r, _ = cv2.Rodrigues(cal.R)
    for cam, (K, D, rvec, tvec) in {"left": (cal.K1, cal.D1, np.zeros(3), np.zeros(3)),
                                    "right": (cal.K2, cal.D2, rvec_r.ravel(), cal.T_mm)}.items():
        proj, _ = cv2.projectPoints(rig.positions_mm.reshape(-1, 3), rvec, tvec, K, D)
        proj = proj.reshape(n, m, 2)
        truth = np.array([[points[(f, cam, label)][:2] for label in rig.labels]
                          for f in range(n)])
        assert np.abs(proj - truth).max() < 0.01


def test_head_frame_truth_equals_rig_truth_under_the_true_pose(study):
    take = study / "truth" / "takes" / "take01"
    layout = read_markers(study / "markers.toml")
    with open(take / "positions.csv", newline="") as handle:
        rows = np.array([[float(v) for v in row[2:]] for row in list(csv.reader(handle))[1:]])
    rows = rows.reshape(-1, len(layout.markers), 6)
    rig, head = rows[..., :3], rows[..., 3:]
    # the C3D files hold the same positions (as float32, C3D's type)
    assert np.abs(read_c3d(take / "rig.c3d").positions_mm - rig).max() < 1e-3
    assert np.abs(read_c3d(take / "head.c3d").positions_mm - head).max() < 1e-3
    with open(take / "head_pose.csv", newline="") as handle:
        pose = np.array([[float(v) for v in row[2:]] for row in list(csv.reader(handle))[1:]])
    R = Rotation.from_rotvec(pose[:, :3]).as_matrix()
    rebuilt = np.einsum("nij,nmj->nmi", R, head) + pose[:, None, 3:]
    assert np.abs(rebuilt - rig).max() < 1e-6
    # the head frame's origin is the centroid of the rigid markers of the neutral face
    assert np.abs(head[0, layout.rigid_indices].mean(axis=0)).max() < 1e-6
    assert np.abs(head[:, layout.rigid_indices] - head[0, layout.rigid_indices]).max() < 1e-9


def test_utterance_truth_matches_the_take(study):
    rec = read_recording(study / "recordings" / "take01")
    take_head = read_c3d(study / "truth" / "takes" / "take01" / "head.c3d").positions_mm
    for u in rec.utterances:
        utt = read_c3d(study / "truth" / "speakers" / "spk01" / f"{u.id}.c3d")
        first = int(round((u.start_s - rec.frame_times_s[0, 0]) * 30.0))
        assert rec.frame_times_s[first, 0] == pytest.approx(u.start_s, abs=1e-9)
        assert np.array_equal(utt.positions_mm, take_head[first:first + len(utt.positions_mm)])
        alignment = read_textgrid(study / "truth" / "speakers" / "spk01" / f"{u.id}.TextGrid")
        assert alignment.phones[0].label == "sil" and alignment.phones[-1].label == "sil"
        assert alignment.duration_s == pytest.approx(u.end_s - u.start_s, abs=1e-6)


def test_audio_only_voice_has_visual_truth(study):
    for wav in sorted((study / "audio_only" / "spk02").glob("*.wav")):
        truth = study / "truth" / "speakers" / "spk02"
        motion = read_c3d(truth / f"{wav.stem}.c3d")
        duration = sf.info(str(wav)).duration
        assert len(motion.positions_mm) == int(np.ceil(duration * 30.0))
        assert read_textgrid(truth / f"{wav.stem}.TextGrid").duration_s == pytest.approx(duration)
        assert (wav.with_suffix(".txt")).read_text(encoding="utf-8").strip()


def test_occluded_take_has_hidden_markers(study):
    points = _points(study / "truth" / "takes" / "take02" / "points2d.csv")
    hidden = {k for k, v in points.items() if not v[2]}
    assert hidden, "take02 carries a pen passing in front of the mouth"


def test_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(FacelabError, match="not empty"):
        build_demo(tmp_path, utterances=1, voices=0)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_cancel_leaves_nothing(tmp_path):
    out = tmp_path / "study"
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    from pipeline.core.errors import CancelledError
    with pytest.raises(CancelledError):
        build_demo(out, utterances=1, voices=0, cancel=cancel)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_same_seed_same_study(tmp_path):
    """Two builds in fresh processes from one seed write identical truth."""
    code = ("import sys; from pipeline.demo.build import build_demo; "
            "build_demo(sys.argv[1], utterances=1, voices=1, seed=5, workers=1)")
    for name in ("a", "b"):
        subprocess.run([sys.executable, "-c", code, str(tmp_path / name)], check=True)
    for rel in ("truth/takes/take01/head.c3d", "truth/takes/take01/points2d.csv",
                "truth/speakers/spk02/u001.TextGrid", "recordings/take01/audio.wav"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
