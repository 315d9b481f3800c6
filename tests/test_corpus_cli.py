"""``facelab corpus``: where it looks for each take's ``NAME.c3d`` — the study's results/tracking
for a take in a study, the recording folder for a take outside one, ``--tracks`` when given."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from app.cli import main as cli
from pipeline.core.errors import FacelabError
from pipeline.formats.corpus import read_corpus
from pipeline.formats.trajectories import read_c3d
from pipeline.study.layout import StudyLayout, create_study
from pipeline.tracking.corpus_builder import build_corpus

TAKE = "take01"


def head_c3d(demo_study: Path) -> Path:
    """The demo's true head-frame trajectories of the take, standing in for ``facelab track``."""
    return StudyLayout(demo_study).truth_takes_dir / TAKE / "head.c3d"


@pytest.fixture
def study(demo_study, tmp_path) -> StudyLayout:
    """A study holding a copy of the demo's take (its manifest refers to ../../rig and
    ../../markers.toml) and no tracking yet."""
    demo, study = StudyLayout(demo_study), StudyLayout(create_study(tmp_path / "study", "copy"))
    shutil.copyfile(demo.markers, study.markers)
    study.rig_dir.mkdir()
    shutil.copyfile(demo.calibration, study.calibration)
    shutil.copytree(demo.recording(TAKE), study.recording(TAKE))
    return study


def loose_copy(demo_study: Path, take: str, folder: Path) -> Path:
    """The demo's ``take`` copied to ``folder`` with its own calibration and markers (outside
    any study), and its true head-frame trajectories as ``NAME.c3d`` beside them."""
    demo = StudyLayout(demo_study)
    shutil.copytree(demo.recording(take), folder)
    shutil.copyfile(demo.calibration, folder / "calibration.yaml")
    shutil.copyfile(demo.markers, folder / "markers.toml")
    manifest = (folder / "recording.toml").read_text(encoding="utf-8")
    manifest = manifest.replace("../../rig/calibration.yaml", "calibration.yaml")
    (folder / "recording.toml").write_text(manifest.replace("../../markers.toml", "markers.toml"),
                                           encoding="utf-8")
    shutil.copyfile(demo.truth_takes_dir / take / "head.c3d", folder / f"{take}.c3d")
    return folder


def c3ds(corpus_dir: Path) -> dict[str, np.ndarray]:
    corpus = read_corpus(corpus_dir)
    out = {uid: read_c3d(corpus.utterance_paths(corpus.av_speaker, uid).c3d).positions_mm
           for uid in corpus.speakers[corpus.av_speaker]}
    out["neutral"] = read_c3d(corpus_dir / corpus.av_speaker / "neutral.c3d").positions_mm
    return out


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert sorted(a) == sorted(b) and len(a) > 1
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_a_take_in_a_study_is_read_from_its_results_tracking(study, demo_study, tmp_path, capsys):
    study.tracking_dir.mkdir(parents=True)
    shutil.copyfile(head_c3d(demo_study), study.tracking_dir / f"{TAKE}.c3d")
    out = tmp_path / "corpus"
    assert cli(["corpus", str(study.recording(TAKE)), "--out", str(out)]) == 0
    assert "written to" in capsys.readouterr().out
    reference = build_corpus([study.recording(TAKE)], tmp_path / "reference",
                             tracks_dir=study.tracking_dir)
    assert_same(c3ds(out), c3ds(reference))


def test_a_take_in_a_study_is_not_read_from_its_own_folder(study, demo_study, tmp_path, capsys):
    shutil.copyfile(head_c3d(demo_study), study.recording(TAKE) / f"{TAKE}.c3d")
    out = tmp_path / "corpus"
    assert cli(["corpus", str(study.recording(TAKE)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(study.tracking_dir.resolve() / f"{TAKE}.c3d") in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())
    # --tracks points elsewhere: that folder is used
    assert cli(["corpus", str(study.recording(TAKE)), "--out", str(out),
                "--tracks", str(study.recording(TAKE))]) == 0
    assert_same(c3ds(out), c3ds(build_corpus([study.recording(TAKE)], tmp_path / "reference",
                                             tracks_dir=study.recording(TAKE))))


def test_a_take_outside_a_study_is_read_from_its_own_folder(demo_study, tmp_path):
    loose = loose_copy(demo_study, TAKE, tmp_path / "loose" / TAKE)
    assert StudyLayout.of_recording(loose) is None
    out = tmp_path / "corpus"
    assert cli(["corpus", str(loose), "--out", str(out)]) == 0
    reference = build_corpus([loose], tmp_path / "reference")       # the builder's own fallback
    assert_same(c3ds(out), c3ds(reference))
    assert_same(c3ds(out), c3ds(build_corpus([loose], tmp_path / "explicit", tracks_dir=loose)))


def test_takes_in_and_outside_a_study_each_use_their_own_folder(study, demo_study, tmp_path):
    """One folder per take: the study's take from results/tracking, the other from its folder."""
    study.tracking_dir.mkdir(parents=True)
    shutil.copyfile(head_c3d(demo_study), study.tracking_dir / f"{TAKE}.c3d")
    other = loose_copy(demo_study, "take02", tmp_path / "loose" / "take02")
    out = tmp_path / "corpus"
    assert cli(["corpus", str(study.recording(TAKE)), str(other), "--out", str(out)]) == 0
    reference = build_corpus([study.recording(TAKE), other], tmp_path / "reference",
                             tracks_dir=[study.tracking_dir, other])
    assert_same(c3ds(out), c3ds(reference))
    with pytest.raises(FacelabError, match="1 tracks folders for 2 recording folders"):
        build_corpus([study.recording(TAKE), other], tmp_path / "bad", tracks_dir=[other])
