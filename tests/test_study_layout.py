"""StudyLayout: every path against the layout its module documents; of_recording; create_study."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

import pipeline.study.layout as layout_module
from pipeline.core.errors import FacelabError
from pipeline.study.layout import STUDY_FILE, StudyLayout, create_study, is_study

#: Each path property and the path below the study folder the layout documents for it.
EXPECTED = {
    "study_file": "study.toml",
    "markers": "markers.toml",
    "sentences": "sentences.txt",
    "rig_dir": "rig",
    "calibration": "rig/calibration.yaml",
    "board_dir": "rig/board",
    "board_file": "rig/board/board.toml",
    "recordings_dir": "recordings",
    "audio_only_dir": "audio_only",
    "corpus_dir": "corpus",
    "corpus_file": "corpus/corpus.toml",
    "live_dir": "live",
    "truth_dir": "truth",
    "truth_takes_dir": "truth/takes",
    "truth_speakers_dir": "truth/speakers",
    "results_dir": "results",
    "tracking_dir": "results/tracking",
    "alignment_dir": "results/alignment",
    "model_dir": "results/model",
    "codebook_model": "results/model/codebook",
    "aligner_model": "results/model/aligner",
    "phone_bigram": "results/model/phone_bigram.json",
    "evaluation_report": "results/evaluation.json",
    "sweep_report": "results/sweep.json",
    "alignment_eval": "results/alignment_eval.json",
    "fap_dir": "results/fap",
    "video_dir": "results/video",
}


def documented_paths() -> list[str]:
    """The paths of the module docstring's tree, each joined to the folders above it."""
    lines = layout_module.__doc__.split("    study/\n", 1)[1].split("\n\n", 1)[0].splitlines()
    stack: list[tuple[int, str]] = []
    out = []
    for line in lines:
        indent = len(line) - len(line.lstrip())
        token = line.split()[0]
        while stack and stack[-1][0] >= indent:
            stack.pop()
        full = (stack[-1][1] if stack else "") + token
        out.append(full)
        if token.endswith("/"):
            stack.append((indent, full))
    return out


def is_documented(relative: str, documented: list[str]) -> bool:
    """Whether the tree lists ``relative`` itself, something inside it, or its ``.json`` etc."""
    return any(d.rstrip("/") == relative or d.startswith((relative + "/", relative + "."))
               for d in documented)


def test_every_property_is_the_documented_path(tmp_path):
    study = StudyLayout(tmp_path)
    for name, relative in EXPECTED.items():
        assert getattr(study, name) == tmp_path.joinpath(*relative.split("/")), name
    assert study.recording("take07") == tmp_path / "recordings" / "take07"
    assert study.study_file.name == STUDY_FILE


def test_every_path_property_is_tested_and_documented():
    properties = {n for n, v in vars(StudyLayout).items() if isinstance(v, property)}
    assert properties == set(EXPECTED)
    documented = documented_paths()
    assert "recordings/<take>/" in documented and "results/model/codebook.json/.npz" in documented
    missing = [relative for relative in EXPECTED.values() if not is_documented(relative, documented)]
    assert missing == []
    assert not is_documented("results/model/codebook", ["results/model/codebookX.json"])


def test_the_root_may_be_a_string_and_layouts_compare_by_root(tmp_path):
    study = StudyLayout(str(tmp_path))
    assert isinstance(study.root, Path) and study == StudyLayout(tmp_path)
    assert study.calibration == tmp_path / "rig" / "calibration.yaml"
    with pytest.raises(AttributeError):
        study.root = tmp_path / "other"  # type: ignore[misc]


def test_recordings_are_the_take_folders_with_a_manifest(tmp_path):
    study = StudyLayout(tmp_path)
    assert study.recordings() == []                        # no recordings/ folder yet
    for take in ("take02", "take01"):
        study.recording(take).mkdir(parents=True)
        (study.recording(take) / "recording.toml").write_text("", encoding="utf-8")
    study.recording("notes").mkdir()                       # no manifest: not a take
    (study.recordings_dir / "readme.txt").write_text("x", encoding="utf-8")
    assert study.recordings() == [study.recording("take01"), study.recording("take02")]


def test_of_recording_inside_a_study(tmp_path, monkeypatch):
    root = create_study(tmp_path / "study", "Test")
    take = root / "recordings" / "take01"
    take.mkdir()
    found = StudyLayout.of_recording(take)
    assert found == StudyLayout(root.resolve())
    assert found.tracking_dir == root.resolve() / "results" / "tracking"
    monkeypatch.chdir(root / "recordings")
    assert StudyLayout.of_recording("take01") == found              # a relative path too
    assert StudyLayout.of_recording(Path("take01") / ".." / "take01") == found


def test_of_recording_outside_a_study(tmp_path):
    loose = tmp_path / "loose" / "take01"
    loose.mkdir(parents=True)
    assert StudyLayout.of_recording(loose) is None
    # recordings/ without a study.toml above it
    bare = tmp_path / "bare" / "recordings" / "take01"
    bare.mkdir(parents=True)
    assert StudyLayout.of_recording(bare) is None
    # inside a study, but not directly in its recordings/ folder
    root = create_study(tmp_path / "study", "Test")
    (root / "recordings" / "take01" / "sub").mkdir(parents=True)
    (root / "other" / "take01").mkdir(parents=True)
    assert StudyLayout.of_recording(root / "recordings" / "take01" / "sub") is None
    assert StudyLayout.of_recording(root / "other" / "take01") is None
    assert StudyLayout.of_recording(root / "recordings") is None
    assert StudyLayout.of_recording(root) is None


def test_create_study_writes_a_study_and_keeps_an_existing_one(tmp_path):
    root = create_study(tmp_path / "new" / "study", "Ağız")
    study = StudyLayout(root)
    assert root == tmp_path / "new" / "study" and is_study(root)
    assert study.recordings_dir.is_dir() and study.audio_only_dir.is_dir()
    raw = tomllib.loads(study.study_file.read_text(encoding="utf-8"))
    assert raw["format"] == "facelab-study/1" and raw["name"] == "Ağız"
    before = study.study_file.read_bytes()
    assert create_study(root, "another name") == root and study.study_file.read_bytes() == before
    empty = tmp_path / "empty"
    empty.mkdir()
    assert is_study(create_study(empty, "x"))                        # an empty folder is fine


@pytest.mark.parametrize("name", ["", "   "])
def test_create_study_refuses_an_empty_name(tmp_path, name):
    with pytest.raises(FacelabError, match="needs a name") as info:
        create_study(tmp_path / "s", name)
    assert info.value.field == "name" and info.value.path == str(tmp_path / "s")
    assert not (tmp_path / "s").exists()


def test_create_study_refuses_a_file(tmp_path):
    (tmp_path / "file").write_text("x", encoding="utf-8")
    with pytest.raises(FacelabError, match="is a file") as info:
        create_study(tmp_path / "file", "x")
    assert info.value.path == str(tmp_path / "file")
    assert (tmp_path / "file").read_text(encoding="utf-8") == "x"


def test_create_study_refuses_a_folder_that_is_not_empty_and_not_a_study(tmp_path):
    folder = tmp_path / "stuff"
    folder.mkdir()
    (folder / "thesis.pdf").write_bytes(b"%PDF")
    with pytest.raises(FacelabError, match="not empty and is not a study"):
        create_study(folder, "x")
    # a study.toml of another kind does not make it a study either
    (folder / STUDY_FILE).write_text('format = "facelab-corpus/1"\n', encoding="utf-8")
    with pytest.raises(FacelabError, match="not empty and is not a study"):
        create_study(folder, "x")
    assert sorted(p.name for p in folder.iterdir()) == [STUDY_FILE, "thesis.pdf"]


def test_is_study(tmp_path):
    assert not is_study(tmp_path) and not is_study(tmp_path / "missing")
    study = StudyLayout(tmp_path)
    study.study_file.write_text("not = [toml", encoding="utf-8")
    assert not is_study(tmp_path)
    study.study_file.write_text('format = "facelab-study/1"\nname = "x"\n', encoding="utf-8")
    assert is_study(tmp_path) and is_study(str(tmp_path))
