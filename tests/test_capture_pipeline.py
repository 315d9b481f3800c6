"""The capture pipeline on a demo study, against the demo's ground truth (the Capture issue)."""
from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from app.cli import main as cli
from pipeline.demo.compare import compare_take
from pipeline.formats.corpus import read_corpus
from pipeline.formats.trajectories import read_c3d
from pipeline.study.validate import validate_path

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def staged(demo_study):
    from pipeline.study.workflow import run_all_stages

    return run_all_stages(demo_study)


def _truth_frame0(study, take):
    rows = {}
    with open(study / "truth" / "takes" / take / "points2d.csv", newline="") as handle:
        for r in csv.DictReader(handle):
            if r["frame"] == "0":
                rows[(r["camera"], r["marker"])] = (float(r["x_px"]), float(r["y_px"]),
                                                   r["visible"] == "1")
    return rows


def test_every_marker_labeled_correctly_in_the_first_frame(demo_study):
    from pipeline.formats.calibration import read_calibration
    from pipeline.formats.markers import read_markers
    from pipeline.formats.recording import read_recording
    from pipeline.tracking.take_tracking import label_first_frame

    for take in ("take01", "take02"):
        rec = read_recording(demo_study / "recordings" / take)
        layout = read_markers(rec.markers_path)
        labeling = label_first_frame(rec, read_calibration(rec.calibration_path), layout)
        truth = _truth_frame0(demo_study, take)
        for cam, px in (("left", labeling.left_px), ("right", labeling.right_px)):
            for m, name in enumerate(layout.names):
                x, y, visible = truth[(cam, name)]
                if visible:
                    assert np.hypot(*(px[m] - (x, y))) < 1.0, (take, cam, name)
                else:
                    assert not np.isfinite(px[m]).all() or np.hypot(*(px[m] - (x, y))) < 1.0


def test_tracking_accuracy_against_the_truth(demo_study, staged):
    for take in ("take01", "take02"):
        e = compare_take(demo_study, demo_study / "results" / "tracking", take)
        assert e.rig_rms_mm <= 0.5, e
        assert e.wrong_valid == 0 and e.hidden_reported_valid == 0, e
        assert e.valid_fraction > 0.9, e


def test_head_frame_accuracy_against_the_truth(demo_study, staged):
    for take in ("take01", "take02"):
        e = compare_take(demo_study, demo_study / "results" / "tracking", take)
        assert e.head_rms_mm <= 0.5, e
        assert e.rotation_rms_deg <= 0.1, e


def test_outputs_follow_the_formats(demo_study, staged):
    tracks = demo_study / "results" / "tracking"
    for take in ("take01", "take02"):
        for suffix in (".raw.c3d", ".c3d", ".quality.csv", ".head_pose.csv", ".wav"):
            assert (tracks / f"{take}{suffix}").is_file()
        assert validate_path(tracks / f"{take}.c3d") == []
        assert validate_path(tracks / f"{take}.quality.csv") == []
    from pipeline.speech.phone_recognition import load_bigram

    bigram = load_bigram(demo_study / "results" / "model" / "phone_bigram.json")
    corpus = read_corpus(staged.corpus)        # the train split of every speaker, no test sentence
    assert bigram.utterances == len(corpus.train_ids) * len(corpus.speakers)


def test_corpus_matches_the_truth(demo_study, staged):
    corpus = read_corpus(staged.corpus)
    assert corpus.av_speaker == "spk01"
    assert sorted(corpus.speakers) == ["spk01", "spk02"]
    assert len(corpus.train_ids) + len(corpus.test_ids) == 6
    assert validate_path(staged.corpus) == []
    errors = []
    for uid in corpus.speakers["spk01"]:
        measured = read_c3d(corpus.utterance_paths("spk01", uid).c3d).positions_mm
        truth = read_c3d(demo_study / "truth" / "speakers" / "spk01" / f"{uid}.c3d").positions_mm
        assert measured.shape == truth.shape
        d = np.linalg.norm(measured - truth, axis=2)
        errors.append(d[np.isfinite(d)])
    rms = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
    assert rms < 1.0, rms


def test_track_cli_bad_input_gives_a_message_and_no_output(demo_study, tmp_path, capsys):
    take = tmp_path / "take"
    shutil.copytree(demo_study / "recordings" / "take02", take)
    (take / "recording.toml").write_text((take / "recording.toml").read_text().replace(
        "../../rig/calibration.yaml", "missing.yaml"))
    out = tmp_path / "out"
    assert cli(["track", str(take), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "missing.yaml" in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_track_cli_refuses_a_layout_that_is_not_seen(demo_study, tmp_path, capsys):
    take = tmp_path / "take"
    shutil.copytree(demo_study / "recordings" / "take02", take)
    shutil.copyfile(demo_study / "rig" / "calibration.yaml", take / "calibration.yaml")
    markers = (demo_study / "markers.toml").read_text()
    # a layout whose rigid markers are all green where the stickers are blue, and vice versa
    swapped = markers.replace('color = "blue"', 'color = "tmp"').replace(
        'color = "green"', 'color = "blue"').replace('color = "tmp"', 'color = "green"')
    (take / "markers.toml").write_text(swapped)
    manifest = (take / "recording.toml").read_text()
    manifest = manifest.replace("../../rig/calibration.yaml", "calibration.yaml").replace(
        "../../markers.toml", "markers.toml")
    (take / "recording.toml").write_text(manifest)
    out = tmp_path / "out"
    assert cli(["track", str(take), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "markers.toml" in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())
