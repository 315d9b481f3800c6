"""The one versioned-file rule (pipeline.formats.versioned): round trips and every refusal."""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.versioned import (
    pair_paths,
    read_json_document,
    read_json_with_arrays,
    write_json_document,
    write_json_with_arrays,
)


def test_pair_paths_accept_any_of_the_three_names(tmp_path):
    expected = (tmp_path / "m.json", tmp_path / "m.npz")
    assert pair_paths(tmp_path / "m") == pair_paths(tmp_path / "m.json") == pair_paths(tmp_path / "m.npz") == expected


def test_document_round_trip_puts_format_first(tmp_path):
    path = write_json_document(tmp_path / "d.json", "thing", {"a": 1, "format": "ignored"})
    text = path.read_text(encoding="utf-8")
    assert text.index('"format"') < text.index('"a"')
    assert read_json_document(path, "thing") == {"format": "facelab-thing/1", "a": 1}


@pytest.mark.parametrize("stored, message", [
    ("facelab-other/1", "facelab-other file, not facelab-thing"),
    ("facelab-thing/2", "version 2"),
    ("thing", "not a facelab format string"),
    (None, "has no format key"),
])
def test_document_refuses_another_kind_or_version(tmp_path, stored, message):
    path = tmp_path / "d.json"
    path.write_text(json.dumps({} if stored is None else {"format": stored}), encoding="utf-8")
    with pytest.raises(FacelabError, match=message) as info:
        read_json_document(path, "thing")
    assert info.value.path == str(path) and info.value.field == "format"


def test_document_accepts_a_newer_minor_version(tmp_path):
    path = tmp_path / "d.json"
    path.write_text(json.dumps({"format": "facelab-thing/1.3", "x": [1]}), encoding="utf-8")
    assert read_json_document(path, "thing")["x"] == [1]


@pytest.mark.parametrize("content, message", [
    (b"\xff\xfe not utf-8", "not UTF-8 JSON"), (b"{", "not UTF-8 JSON"), (b"[1, 2]", "JSON list")])
def test_document_refuses_what_is_not_a_json_object(tmp_path, content, message):
    path = tmp_path / "d.json"
    path.write_bytes(content)
    with pytest.raises(FacelabError, match=message):
        read_json_document(path, "thing")


def test_missing_document_is_named(tmp_path):
    with pytest.raises(FacelabError, match="model does not exist") as info:
        read_json_document(tmp_path / "nothing.json", "thing", what="model")
    assert info.value.path == str(tmp_path / "nothing.json")


def test_arrays_round_trip_exactly(tmp_path, rng):
    arrays = {"means": rng.normal(size=(3, 4)), "ids": np.arange(5, dtype=np.int16),
              "flags": rng.random(7) > 0.5}
    for compressed in (False, True):
        path = write_json_with_arrays(tmp_path / f"m{compressed}", "thing", {"n": 3}, arrays,
                                      compressed=compressed)
        header, back = read_json_with_arrays(path.with_suffix(".npz"), "thing")
        assert header == {"format": "facelab-thing/1", "n": 3}
        assert back.keys() == arrays.keys()
        for name, value in arrays.items():
            np.testing.assert_array_equal(back[name], value)
            assert back[name].dtype == value.dtype


def test_arrays_that_do_not_match_the_header_are_refused(tmp_path):
    path = write_json_with_arrays(tmp_path / "m", "thing", {}, {"a": np.zeros((2, 3))})
    other = write_json_with_arrays(tmp_path / "o", "thing", {}, {"a": np.zeros((4, 3)), "b": np.ones(1)})
    (tmp_path / "m.npz").write_bytes(other.with_suffix(".npz").read_bytes())
    with pytest.raises(FacelabError, match=r"unexpected b; a is \(4, 3\), header says \(2, 3\)") as info:
        read_json_with_arrays(path, "thing")
    assert info.value.path == str(tmp_path / "m.npz")


def test_pickled_objects_are_neither_written_nor_read(tmp_path):
    with pytest.raises(FacelabError, match="holds Python objects"):
        write_json_with_arrays(tmp_path / "m", "thing", {}, {"a": np.array([{"x": 1}], dtype=object)})
    assert not (tmp_path / "m.json").exists() and not (tmp_path / "m.npz").exists()
    write_json_with_arrays(tmp_path / "m", "thing", {}, {"a": np.zeros(1)})
    np.savez(tmp_path / "m.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(FacelabError, match="cannot be read as the file's arrays"):
        read_json_with_arrays(tmp_path / "m", "thing")


@pytest.mark.parametrize("arrays_name", ["../elsewhere.npz", "x.txt", 3])
def test_the_arrays_file_must_lie_beside_the_header(tmp_path, arrays_name):
    path = write_json_with_arrays(tmp_path / "m", "thing", {}, {"a": np.zeros(1)})
    doc = json.loads(path.read_text(encoding="utf-8"))
    doc["arrays"] = arrays_name
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(FacelabError, match="expected the name of an .npz file beside it") as info:
        read_json_with_arrays(path, "thing")
    assert info.value.field == "arrays"


def test_missing_or_broken_arrays_file(tmp_path):
    path = write_json_with_arrays(tmp_path / "m", "thing", {}, {"a": np.zeros(1)})
    (tmp_path / "m.npz").write_bytes(b"not a zip")
    with pytest.raises(FacelabError, match="cannot be read as the model's arrays"):
        read_json_with_arrays(path, "thing", what="model")
    (tmp_path / "m.npz").unlink()
    with pytest.raises(FacelabError, match="arrays file does not exist"):
        read_json_with_arrays(path, "thing")


def test_a_header_from_before_array_shapes_is_read_without_the_shape_check(tmp_path):
    path = write_json_with_arrays(tmp_path / "m", "thing", {"n": 1}, {"a": np.arange(3.0)})
    doc = json.loads(path.read_text(encoding="utf-8"))
    del doc["array_shapes"]
    path.write_text(json.dumps(doc), encoding="utf-8")
    header, arrays = read_json_with_arrays(path, "thing")
    assert header == {"format": "facelab-thing/1", "n": 1}
    np.testing.assert_array_equal(arrays["a"], np.arange(3.0))
    doc["array_shapes"] = [3]
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(FacelabError, match="expected an object of array shapes") as info:
        read_json_with_arrays(path, "thing")
    assert info.value.field == "array_shapes"


# --- total reading (issue #16) -----------------------------------------------------------------

def test_an_array_header_declaring_more_than_its_data_is_refused_before_allocating(tmp_path):
    """A corrupt .npy header inside the npz could ask numpy for gigabytes."""
    path = write_json_with_arrays(tmp_path / "m", "thing", {}, {"a": np.zeros((2, 3))})
    with zipfile.ZipFile(tmp_path / "m.npz") as archive:
        member = archive.read("a.npy")
    assert member.count(b"(2, 3)") == 1
    for shape, words in ((b"(9, 9)", r"declares shape \(9, 9\) \(648 bytes\) but holds 176"),
                         (b"(2,-3)", "bad .npy header"), (b"(2, 3(", "cannot be read as the file's arrays")):
        with zipfile.ZipFile(tmp_path / "m.npz", "w") as archive:    # a consistent zip: CRCs match
            archive.writestr("a.npy", member.replace(b"(2, 3)", shape))
        with pytest.raises(FacelabError, match=words):
            read_json_with_arrays(path, "thing")


@pytest.mark.parametrize("content", ["[" * 100_000, '{"format": ' + "9" * 5000 + "}"])
def test_json_python_cannot_parse_gives_a_facelab_error(tmp_path, content):
    (tmp_path / "doc.json").write_text(content, encoding="utf-8")
    with pytest.raises(FacelabError, match="not a facelab file"):
        read_json_document(tmp_path / "doc.json", "thing")
