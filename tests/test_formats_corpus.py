"""Corpus folders (FORMATS.md §6): structure, default split, refusals."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.corpus import check_corpus, default_split, read_corpus, write_corpus_manifest, write_split
from tests.fixtures.formats import make_corpus


def test_read_corpus_and_default_split(tmp_path):
    corpus = read_corpus(make_corpus(tmp_path / "corpus", n_utterances=7))
    ids = tuple(f"u{k:03d}" for k in range(1, 8))
    assert corpus.av_speaker == "spk01" and corpus.fps == 30.0 and corpus.phone_set == "tr29"
    assert corpus.speakers == {"spk01": ids, "spk02": ids}
    n_test = int(np.floor(0.25 * 7 + 0.5))                                # last 25 %, rounded half up
    assert corpus.test_ids == ids[-n_test:] and corpus.train_ids == ids[:-n_test]
    paths = corpus.utterance_paths("spk02", "u003")
    assert paths.wav.is_file() and not paths.has_c3d and not paths.has_textgrid
    assert corpus.utterance_paths("spk01", "u003").has_c3d
    assert corpus.transcript("u001") == "Çiğ köfte."
    assert corpus.markers_path == (tmp_path / "corpus" / "markers.toml").resolve()


@pytest.mark.parametrize("n", [1, 2, 4, 8, 10, 41])
def test_default_split_is_the_last_quarter_of_sorted_ids(n):
    rng = np.random.default_rng(n)
    ids = [f"u{k:03d}" for k in rng.permutation(n)]
    train, test = default_split(ids)
    assert train + test == tuple(sorted(ids)) and len(test) == int(np.floor(n / 4 + 0.5))


def test_split_files_round_trip(tmp_path):
    folder = make_corpus(tmp_path / "corpus")
    write_split(folder, train_ids=["u002", "u003", "u004"], test_ids=["u001", "u005"])
    corpus = read_corpus(folder)
    assert corpus.train_ids == ("u002", "u003", "u004") and corpus.test_ids == ("u001", "u005")
    assert (folder / "test.txt").read_text(encoding="utf-8") == "u001\nu005\n"
    raw = tomllib.loads((folder / "corpus.toml").read_text(encoding="utf-8"))
    assert raw == {"format": "facelab-corpus/1", "language": "tr", "phone_set": "tr29", "av_speaker": "spk01",
                   "markers": "markers.toml", "fps": 30.0}


def test_split_ids_must_exist(tmp_path):
    folder = make_corpus(tmp_path / "corpus")
    write_split(folder, train_ids=["u001", "u099"], test_ids=["u002"])
    with pytest.raises(FacelabError, match="does not have: u099") as info:
        read_corpus(folder)
    assert info.value.path.endswith("train.txt")


def test_av_speaker_folder_and_neutral(tmp_path):
    folder = make_corpus(tmp_path / "corpus")
    (folder / "spk01" / "neutral.c3d").unlink()
    with pytest.raises(FacelabError, match="no neutral.c3d"):
        read_corpus(folder)
    write_corpus_manifest(folder, av_speaker="spk09", fps=30.0)
    with pytest.raises(FacelabError, match="no folder spk09/") as info:
        read_corpus(folder)
    assert info.value.field == "av_speaker" and info.value.path.endswith("corpus.toml")


def test_every_wav_needs_its_txt_and_texts_agree(tmp_path):
    folder = make_corpus(tmp_path / "corpus")
    (folder / "spk02" / "u004.txt").unlink()
    with pytest.raises(FacelabError, match="no transcript u004.txt") as info:
        read_corpus(folder)
    assert info.value.path.endswith("u004.wav")
    (folder / "spk02" / "u004.txt").write_text("Başka bir cümle.\n", encoding="utf-8")
    with pytest.raises(FacelabError, match="same id must be the same sentence"):
        read_corpus(folder)


def test_manifest_refusals(tmp_path):
    folder = make_corpus(tmp_path / "corpus")
    text = (folder / "corpus.toml").read_text(encoding="utf-8")
    (folder / "corpus.toml").write_text(text.replace("facelab-corpus/1", "facelab-corpus/2"), encoding="utf-8")
    with pytest.raises(FacelabError, match="version 2"):
        read_corpus(folder)
    (folder / "corpus.toml").write_text(text.replace('"tr29"', '"arpabet"'), encoding="utf-8")
    with pytest.raises(FacelabError, match="'arpabet'") as info:
        read_corpus(folder)
    assert info.value.field == "phone_set"
    with pytest.raises(FacelabError, match="does not exist"):
        read_corpus(tmp_path / "nothing")


# --- contained ids and paths (issue #16) -------------------------------------------------------

def test_av_speaker_and_markers_must_stay_inside_the_corpus(tmp_path):
    folder = make_corpus(tmp_path / "corpus")
    (tmp_path / "elsewhere.toml").write_text((folder / "markers.toml").read_text(encoding="utf-8"),
                                             encoding="utf-8")
    text = (folder / "corpus.toml").read_text(encoding="utf-8")
    for old, new, field, words in (('"spk01"', '"../../x"', "av_speaker", "not a valid name"),
                                   ('"markers.toml"', '"../elsewhere.toml"', "markers", "leads outside"),
                                   ('"markers.toml"', f'"{tmp_path}/elsewhere.toml"', "markers", "absolute")):
        (folder / "corpus.toml").write_text(text.replace(old, new), encoding="utf-8")
        with pytest.raises(FacelabError, match=words) as info:
            read_corpus(folder)
        assert info.value.field == field


def test_bad_names_in_the_corpus_are_each_reported(tmp_path):
    folder = make_corpus(tmp_path / "corpus", n_utterances=2)
    (folder / "spk01" / "u 3.wav").write_bytes((folder / "spk01" / "u001.wav").read_bytes())
    (folder / "spk01" / "u 3.txt").write_text("Çiğ köfte.\n", encoding="utf-8")
    (folder / "spk 03").mkdir()
    (folder / "test.txt").write_text("u001\n../../u002\n", encoding="utf-8")
    corpus, errors = check_corpus(folder)
    assert corpus is None and len(errors) == 3, errors
    by_path = {e.path: e for e in errors}
    assert "'u 3' is not a valid name" in by_path[str(folder / "spk01" / "u 3.wav")].message
    assert "'spk 03' is not a valid name" in by_path[str(folder / "spk 03")].message
    assert by_path[str(folder / "test.txt")].field == "id 2"


def test_temporary_files_of_atomic_writes_are_not_utterances(tmp_path):
    folder = make_corpus(tmp_path / "corpus", n_utterances=2)
    (folder / "spk01" / ".u003.x1y2.tmp.wav").write_bytes(b"half written")
    assert read_corpus(folder).speakers["spk01"] == ("u001", "u002")


def test_utterance_paths_refuse_names_that_lead_outside(tmp_path):
    corpus = read_corpus(make_corpus(tmp_path / "corpus", n_utterances=2))
    assert corpus.utterance_paths("spk01", "u001").wav == tmp_path / "corpus" / "spk01" / "u001.wav"
    for speaker, uid in (("spk01", "../../PWNED"), ("..", "u001"), ("spk01", "/etc/passwd")):
        with pytest.raises(FacelabError, match="not a valid name"):
            corpus.utterance_paths(speaker, uid)
    with pytest.raises(FacelabError, match="utterance id '../x'"):
        write_split(tmp_path, train_ids=["u001"], test_ids=["../x"])
    with pytest.raises(FacelabError, match="speaker '../x'"):
        write_corpus_manifest(tmp_path, av_speaker="../x", fps=30.0)


def test_an_unreadable_transcript_is_reported_not_raised(tmp_path):
    folder = make_corpus(tmp_path / "corpus", n_utterances=2)
    (folder / "spk02" / "u002.txt").write_bytes(b"\xff\xfe bad")
    corpus, errors = check_corpus(folder)
    assert corpus is None and [e.path for e in errors] == [str(folder / "spk02" / "u002.txt")]
    assert "not UTF-8" in errors[0].message
