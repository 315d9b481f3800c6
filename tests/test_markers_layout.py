"""The shipped marker layout resources/markers.toml against the demo head surface."""
from __future__ import annotations

import re
import tomllib

import numpy as np
import pytest
from scipy.spatial.distance import pdist, squareform

from pipeline.demo.head_surface import front_surface
from resources import resource_path

LAYOUT = resource_path("markers.toml")
REQUIRED_FDP = {"8.1", "8.2", "8.3", "8.4", "8.5", "8.6", "8.7", "8.8", "2.1", "2.10",
                "5.1", "5.2", "5.3", "5.4", "9.1", "9.2"}


@pytest.fixture(scope="module")
def doc() -> dict:
    with open(LAYOUT, "rb") as handle:
        return tomllib.load(handle)


@pytest.fixture(scope="module")
def positions(doc) -> np.ndarray:
    return np.array([m["neutral"] for m in doc["marker"]], dtype=float)


def test_header_colours_and_names(doc):
    assert doc["format"] == "facelab-markers/1"
    assert set(doc["colors"]) == {"blue", "green"}
    for c in doc["colors"].values():
        assert len(c["hue"]) == 2 and 0 <= c["saturation_min"] <= 1
    lo_b, hi_b = doc["colors"]["blue"]["hue"]
    lo_g, hi_g = doc["colors"]["green"]["hue"]
    assert hi_g < lo_b or hi_b < lo_g                     # the classes do not overlap
    names = [m["name"] for m in doc["marker"]]
    assert len(set(names)) == len(names)
    assert all(re.fullmatch(r"[a-z0-9_]+", n) for n in names)
    assert all(m["color"] in doc["colors"] for m in doc["marker"])


def test_speech_and_rigid_counts_and_fdp(doc):
    speech = [m for m in doc["marker"] if not m["rigid"]]
    rigid = [m for m in doc["marker"] if m["rigid"]]
    assert len(speech) == 29
    assert 6 <= len(rigid) <= 8
    fdps = [m["fdp"] for m in doc["marker"] if m["fdp"]]
    assert len(set(fdps)) == len(fdps)
    assert REQUIRED_FDP <= {m["fdp"] for m in speech}
    assert all(re.fullmatch(r"\d+\.\d+", f) for f in fdps)


def test_left_means_plus_x(doc):
    by_name = {m["name"]: np.array(m["neutral"]) for m in doc["marker"]}
    by_fdp = {m["fdp"]: np.array(m["neutral"]) for m in doc["marker"] if m["fdp"]}
    for name, pos in by_name.items():
        if name.endswith("_left"):
            assert pos[0] > 0 and np.allclose(by_name[name[:-5] + "_right"],
                                              pos * [-1, 1, 1])
    # MPEG-4: 8.3 is the left lip corner, 8.1 above 8.2, 9.1 the left nose wing.
    assert by_fdp["8.3"][0] > 0 > by_fdp["8.4"][0]
    assert by_fdp["8.1"][1] > by_fdp["8.2"][1]
    assert by_fdp["9.1"][0] > 0 and by_fdp["5.1"][0] > 0
    assert by_fdp["2.10"][1] > by_fdp["2.1"][1]          # chin boss above the bottom of the chin


def test_on_the_head_surface(positions):
    z, normal = front_surface(positions[:, 0], positions[:, 1])
    assert np.all(np.isfinite(z))
    np.testing.assert_allclose(positions[:, 2], z, atol=0.5)
    assert np.all(normal[:, 2] > 0.3)                     # visible from the front


def test_rigid_centroid_is_the_origin(doc, positions):
    rigid = np.array([m["rigid"] for m in doc["marker"]])
    np.testing.assert_allclose(positions[rigid].mean(axis=0), 0.0, atol=1e-6)


def test_spacing_and_neighbour_colours(doc, positions):
    d = squareform(pdist(positions))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 9.0
    colours = np.array([m["color"] for m in doc["marker"]])
    nearest = d.argmin(axis=1)
    close = d[np.arange(len(d)), nearest] < 16.0
    assert np.all(colours[close] != colours[nearest[close]])
    i, j = np.nonzero(np.triu(d < 15.0, 1))
    assert np.mean(colours[i] != colours[j]) >= 0.8


def test_face_proportions():
    """The head is about 150 mm wide and 220 mm tall and the nose about 20 mm proud."""
    x = np.linspace(-100, 100, 801)
    z, _ = front_surface(x, np.full_like(x, -60.0))
    width = np.ptp(x[np.isfinite(z)])
    y = np.linspace(-200, 100, 1201)
    z, _ = front_surface(np.zeros_like(y), y)
    height = np.ptp(y[np.isfinite(z)])
    assert 140 <= width <= 160 and 200 <= height <= 240
    from pipeline.demo.head_surface import HEAD, NOSE
    tip = NOSE.centre_mm[2] + NOSE.semi_axes_mm[2]
    a, b, c = HEAD.semi_axes_mm
    face = HEAD.centre_mm[2] + c * np.sqrt(1 - ((NOSE.centre_mm[1] - HEAD.centre_mm[1]) / b) ** 2)
    assert 15 <= tip - face <= 25


def test_rigid_markers_spread_in_three_dimensions(doc, positions):
    """Forehead, temples and nasal bone: a wide, deep set, far from coplanar."""
    rigid = positions[np.array([m["rigid"] for m in doc["marker"]])]
    spread = np.ptp(rigid, axis=0)
    assert spread[0] >= 70 and spread[1] >= 70 and spread[2] >= 40      # mm
    singular = np.linalg.svd(rigid - rigid.mean(axis=0), compute_uv=False)
    assert singular[-1] / np.sqrt(len(rigid)) >= 3.0                   # rms off the best plane, mm


def test_rigid_markers_fix_the_head_rotation(doc, positions):
    """With 0.1 mm of 3-D noise per coordinate the fitted rotation is off by well under 0.15°.

    The analytic small-noise error of a least-squares rigid fit, ``σ √trace(J⁻¹)`` with
    ``J = Σ (|r|² I − r rᵀ)``, is checked against scipy's independent fit on noisy copies.
    """
    from scipy.spatial.transform import Rotation

    rigid = positions[np.array([m["rigid"] for m in doc["marker"]])]
    r = rigid - rigid.mean(axis=0)
    J = sum(v @ v * np.eye(3) - np.outer(v, v) for v in r)
    sigma = 0.1
    predicted = np.degrees(sigma * np.sqrt(np.trace(np.linalg.inv(J))))
    rng = np.random.default_rng(7)
    angles = []
    for _ in range(400):
        noisy = r + rng.normal(0.0, sigma, r.shape)
        fitted, _ = Rotation.align_vectors(noisy - noisy.mean(axis=0), r)
        angles.append(fitted.magnitude())
    measured = np.degrees(np.sqrt(np.mean(np.square(angles))))
    assert measured == pytest.approx(predicted, rel=0.15)
    assert predicted <= 0.15
