"""markers.toml (FORMATS.md §2): round trip, wrapping hue ranges, refusals."""
from __future__ import annotations

import colorsys
import tomllib

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.markers import MarkerLayout, read_markers, write_markers
from tests.fixtures.formats import sample_layout

LAYOUT_TOML = """\
format = "facelab-markers/1"

[colors.blue]
hue = [190.0, 250.0]
saturation_min = 0.35

[colors.red]
hue = [340.0, 20.0]
saturation_min = 0.4

[[marker]]
name = "forehead_left"
color = "blue"
rigid = true
fdp = ""
neutral = [30.0, 60.0, 5.0]

[[marker]]
name = "forehead_right"
color = "blue"
rigid = true
fdp = ""
neutral = [-30.0, 60.0, 5.0]

[[marker]]
name = "nose_bridge"
color = "blue"
rigid = true
fdp = "9.4"
neutral = [0.0, 35.0, 20.0]

[[marker]]
name = "lip_upper_mid"
color = "red"
rigid = false
fdp = "8.1"
neutral = [0.0, -32.0, 12.0]
"""


def _write(tmp_path, text: str):
    path = tmp_path / "markers.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_read_the_documented_layout(tmp_path):
    layout = read_markers(_write(tmp_path, LAYOUT_TOML))
    expected = sample_layout()
    assert layout.names == expected.names and layout.colors == expected.colors
    np.testing.assert_array_equal(layout.rigid_indices, [0, 1, 2])
    np.testing.assert_array_equal(layout.speech_indices, [3])
    np.testing.assert_array_equal(layout.neutral_mm, expected.neutral_mm)
    assert layout.index("lip_upper_mid") == 3 and layout.by_fdp("8.1").name == "lip_upper_mid"
    assert layout.by_fdp("2.1") is None


def test_round_trip_read_by_tomllib(tmp_path):
    layout = sample_layout()
    path = tmp_path / "out" / "markers.toml"
    write_markers(layout, path)
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    assert raw["format"] == "facelab-markers/1"
    assert raw["colors"]["red"] == {"hue": [340.0, 20.0], "saturation_min": 0.4}
    assert [m["name"] for m in raw["marker"]] == list(layout.names)
    assert raw["marker"][3] == {"name": "lip_upper_mid", "color": "red", "rigid": False, "fdp": "8.1",
                                "neutral": [0.0, -32.0, 12.0]}
    back = read_markers(path)
    assert back.names == layout.names and back.colors == layout.colors
    np.testing.assert_array_equal(back.neutral_mm, layout.neutral_mm)


def test_hue_ranges_wrap():
    red = sample_layout().colors["red"]
    blue = sample_layout().colors["blue"]
    rng = np.random.default_rng(0)
    rgb = rng.random((200, 3))
    hue = np.array([colorsys.rgb_to_hsv(*c)[0] * 360.0 for c in rgb])   # independent hue
    expected_red = (hue >= 340) | (hue <= 20)
    np.testing.assert_array_equal(red.contains_hue(hue), expected_red)
    np.testing.assert_array_equal(blue.contains_hue(hue), (hue >= 190) & (hue <= 250))
    assert red.contains_hue(359.9) and red.contains_hue(0.0) and not red.contains_hue(180.0)


def test_unknown_colour(tmp_path):
    path = _write(tmp_path, LAYOUT_TOML.replace('color = "red"', 'color = "green"'))
    with pytest.raises(FacelabError) as info:
        read_markers(path)
    assert str(info.value) == (f"{path}: marker 'lip_upper_mid': uses colour 'green', which is not "
                               f"defined under [colors]")
    assert info.value.field == "marker 'lip_upper_mid'"


def test_duplicate_marker_name(tmp_path):
    path = _write(tmp_path, LAYOUT_TOML.replace('name = "forehead_right"', 'name = "forehead_left"'))
    with pytest.raises(FacelabError, match="defined twice") as info:
        read_markers(path)
    assert info.value.field == "marker 'forehead_left'" and info.value.path == str(path)


def test_fewer_than_three_rigid(tmp_path):
    text = LAYOUT_TOML.replace(
        'name = "nose_bridge"\ncolor = "blue"\nrigid = true', 'name = "nose_bridge"\ncolor = "blue"\nrigid = false')
    with pytest.raises(FacelabError, match="has 2 rigid marker") as info:
        read_markers(_write(tmp_path, text))
    assert "markers.toml" in str(info.value)
    layout = sample_layout()
    with pytest.raises(FacelabError, match="rigid"):
        write_markers(MarkerLayout(layout.colors, layout.markers[2:]), tmp_path / "x.toml")
    assert not (tmp_path / "x.toml").exists()


@pytest.mark.parametrize("fmt, words", [("facelab-recording/1", "not facelab-markers"),
                                        ("facelab-markers/3", "version 3")])
def test_wrong_kind_or_higher_version(tmp_path, fmt, words):
    path = _write(tmp_path, LAYOUT_TOML.replace("facelab-markers/1", fmt))
    with pytest.raises(FacelabError, match=words) as info:
        read_markers(path)
    assert info.value.field == "format" and fmt in info.value.message and info.value.path == str(path)


def test_missing_file_and_syntax_error(tmp_path):
    with pytest.raises(FacelabError, match="does not exist"):
        read_markers(tmp_path / "markers.toml")
    path = _write(tmp_path, LAYOUT_TOML.replace("saturation_min = 0.35", "saturation_min = "))
    with pytest.raises(FacelabError, match=r"not valid TOML.*line 5"):
        read_markers(path)


@pytest.mark.parametrize("old, new, words", [
    ('name = "lip_upper_mid"', 'name = "Lip Upper"', "a-z0-9_"),
    ("neutral = [0.0, -32.0, 12.0]", "neutral = [0.0, -32.0]", "expected \\[x, y, z\\]"),
    ("hue = [340.0, 20.0]", "hue = [340.0, 420.0]", "outside 0–360"),
    ("saturation_min = 0.4", "saturation_min = 1.5", "expected 0–1"),
    ("rigid = false", 'rigid = "no"', "expected true/false"),
])
def test_bad_entries(tmp_path, old, new, words):
    with pytest.raises(FacelabError, match=words):
        read_markers(_write(tmp_path, LAYOUT_TOML.replace(old, new)))
