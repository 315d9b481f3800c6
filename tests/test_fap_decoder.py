"""The FAP decoder on Mike: feature points move by FAP × FAPU along the FAP's axis, the jaw
rotates, the lips close when the lip FAPs say so, eyes rotate, frames are absolute."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.errors import FacelabError
from pipeline.formats.faps import FAPS
from pipeline.mpeg4.face_model import FaceModel, load_mike
from pipeline.mpeg4.fap_decoder import FapDecoder

#: The paper's 20 FAPs (MPEG4.md / issue 8).
PAPER_FAPS = (3, 14, 16, 17, 39, 40, 41, 42, *range(51, 61), 61, 62)


@pytest.fixture(scope="module")
def mike() -> FaceModel:
    return load_mike()


@pytest.fixture(scope="module")
def decoder(mike) -> FapDecoder:
    return FapDecoder(mike)


def _values(**faps) -> np.ndarray:
    v = np.full(68, np.nan)
    for key, value in faps.items():
        v[int(key[1:]) - 1] = value
    return v


def _moved(decoder, values, fp):
    i = decoder.face.feature_points[fp]
    return decoder.deform(values)[i] - decoder.neutral_mm[i]


def test_neutral_and_nothing_given_leave_the_face_as_it_is(decoder):
    np.testing.assert_allclose(decoder.deform(np.zeros(68)), decoder.neutral_mm, atol=1e-12)
    np.testing.assert_allclose(decoder.deform(np.full(68, np.nan)), decoder.neutral_mm, atol=1e-12)


@pytest.mark.parametrize("number", [f.number for f in FAPS if f.unit not in ("", "AU")
                                    and f.number not in (3, 29, 30) and f.number < 43
                                    or 51 <= f.number <= 64])
def test_each_translation_moves_its_point_by_fap_times_fapu(decoder, number):
    fap = FAPS[number - 1]
    value = -137.0 if number in (4, 5, 8, 9, 10, 11) else 137.0   # inner lips: open, not cross
    point = "2.1" if number in (14, 15) else fap.fdp
    moved = _moved(decoder, _values(**{f"f{number}": value}), point)
    expected = np.array(fap.direction) * value * decoder.fapu.unit_mm(fap.unit)
    np.testing.assert_allclose(moved, expected, atol=1e-9)


def test_all_twenty_paper_faps_at_once_are_exact(decoder, rng):
    for _ in range(5):
        values = np.full(68, np.nan)
        values[np.array(PAPER_FAPS) - 1] = rng.uniform(-300, 300, len(PAPER_FAPS))
        values[[2, 13, 40, 41]] = np.abs(values[[2, 13, 40, 41]])        # unidirectional
        values[51] = -abs(values[51]) - abs(values[50])                  # lips do not cross
        out = decoder.deform(values)
        for number in PAPER_FAPS:
            fap = FAPS[number - 1]
            if number == 3:
                continue
            i = decoder.face.feature_points[fap.fdp]
            axis = int(np.argmax(np.abs(fap.direction)))
            expected = fap.direction[axis] * values[number - 1] * decoder.fapu.unit_mm(fap.unit)
            if fap.fdp == "2.1":
                continue
            np.testing.assert_allclose(out[i, axis] - decoder.neutral_mm[i, axis], expected,
                                       atol=1e-9, err_msg=f"FAP {number}")


def test_open_jaw_is_a_rotation_that_drops_the_chin_by_fap_times_mns(decoder, mike):
    out = decoder.deform(_values(f3=512))
    chin = mike.feature_points["2.1"]
    moved = out[chin] - mike.vertices_mm[chin]
    np.testing.assert_allclose(moved[1], -512 * decoder.fapu.unit_mm("MNS"), atol=1e-9)
    theta = decoder.jaw_angle_rad(512)
    pivot = decoder._jaw_pivot
    rotation = Rotation.from_rotvec([theta, 0, 0])                   # independent reference
    np.testing.assert_allclose(out[chin], rotation.apply(mike.vertices_mm[chin] - pivot) + pivot,
                               atol=1e-9)
    above = mike.vertices_mm[:, 1] > mike.vertices_mm[mike.feature_points["8.2"], 1]
    np.testing.assert_allclose(out[above], mike.vertices_mm[above], atol=1e-12)  # upper face
    assert theta > 0 and decoder.jaw_angle_rad(0) == pytest.approx(0, abs=1e-12)


def test_lips_closed_when_the_lip_faps_say_closed(decoder, mike):
    fp = mike.feature_points
    mns = decoder.fapu.unit_mm("MNS")
    closed = decoder.deform(_values(f3=400, f4=-150, f5=150, f51=-150, f52=-380))
    np.testing.assert_allclose(closed[fp["2.2"]], closed[fp["2.3"]], atol=1e-9)
    crossing = decoder.deform(_values(f51=200, f52=200))          # inner twins copied, then met
    np.testing.assert_allclose(crossing[fp["2.2"]], crossing[fp["2.3"]], atol=1e-9)
    open_ = decoder.deform(_values(f51=-100, f52=-300))
    gap = open_[fp["2.2"], 1] - open_[fp["2.3"], 1]
    np.testing.assert_allclose(gap, 400 * mns, atol=1e-9)         # −(f4 + f5) · MNS
    inner = mike.regions["inner_lip"]
    np.testing.assert_allclose(decoder.deform(_values(f3=600, f51=0, f52=0))[inner],
                               mike.vertices_mm[inner])           # jaw alone keeps lips shut


def test_eyeball_yaw_and_pitch_rotate_about_the_eye_centre(decoder, mike):
    idx = mike.regions["left_eyeball"]
    centre = mike.vertices_mm[idx].mean(axis=0)
    out = decoder.deform(_values(f23=20000, f25=10000))
    reference = Rotation.from_rotvec([0, 0.2, 0]) * Rotation.from_rotvec([0.1, 0, 0])
    np.testing.assert_allclose(out[idx], reference.apply(mike.vertices_mm[idx] - centre) + centre,
                               atol=1e-9)
    pupil = out[mike.feature_points["3.5"]] - mike.vertices_mm[mike.feature_points["3.5"]]
    assert pupil[0] > 0 and pupil[1] < 0                        # + yaw = left, + pitch = down
    right = mike.regions["right_eyeball"]
    np.testing.assert_allclose(out[right], mike.vertices_mm[right], atol=1e-12)


def test_frames_are_absolute_and_batched_equals_single(decoder, rng):
    values = rng.uniform(-200, 200, (7, 68))
    values[:, [2, 13, 40, 41]] = np.abs(values[:, [2, 13, 40, 41]])
    batch = decoder.deform(values)
    assert batch.shape == (7, decoder.face.n_vertices, 3)
    for t in (3, 0, 6, 3):
        np.testing.assert_allclose(decoder.deform(values[t]), batch[t], atol=1e-12)


def test_mask_and_exaggeration(decoder):
    values = _values(f53=100.0, f54=100.0)
    masked = np.zeros(68, bool)
    masked[52] = True                                  # FAP 53 given, FAP 54 not
    a = decoder.deform(np.nan_to_num(values), mask=masked)
    b = decoder.deform(_values(f53=100.0))
    np.testing.assert_allclose(a, b)
    double = decoder.deform(_values(f53=50.0), exaggeration=2.0)
    np.testing.assert_allclose(double, b, atol=1e-9)


def test_bad_values_and_faces(decoder, mike):
    with pytest.raises(FacelabError, match="shape"):
        decoder.deform(np.zeros(67))
    keep = {k: v for k, v in mike.feature_points.items() if k not in ("5.3", "9.2")}
    with pytest.raises(FacelabError, match="5.3, 9.2"):
        FapDecoder(FaceModel(mike.vertices_mm, mike.triangles, keep, mike.regions))


def _chain(mike, region, *, within=(), without=()):
    """Vertices of a lip region (in others, not in others), right to left by neutral x."""
    sets = {name: set(map(int, mike.regions[name])) for name in (region, *within, *without)}
    idx = sets[region].intersection(*(sets[w] for w in within))
    idx = idx.difference(*(sets[w] for w in without))
    return sorted(idx, key=lambda i: mike.vertices_mm[i, 0])


def _bump_mm(moved: np.ndarray) -> np.ndarray:
    """Per axis, the largest gap between a vertex's motion and its two neighbours' mean (mm)."""
    return np.abs(moved[1:-1] - (moved[:-2] + moved[2:]) / 2).max(axis=0)


def test_areas_of_influence_count_each_edge_once(decoder, mike):
    # An edge shared by two triangles must have its own length, not twice it (issue #8).
    graph = decoder._graph(np.ones(mike.n_vertices, bool)).tocoo()
    lengths = np.linalg.norm(mike.vertices_mm[graph.row] - mike.vertices_mm[graph.col], axis=1)
    np.testing.assert_allclose(graph.data, lengths, rtol=1e-12)


def test_a_uniform_lower_lip_drop_moves_the_lower_lip_evenly(decoder, mike):
    amount = 400 * decoder.fapu.unit_mm("MNS")
    out = decoder.deform(_values(f52=-400, f57=-400, f58=-400))   # inner twins copied
    between = [i for i in _chain(mike, "lower_lip") if abs(mike.vertices_mm[i, 0]) <= 13.0 + 1e-6]
    ratio = (mike.vertices_mm[between, 1] - out[between, 1]) / amount
    assert ratio.min() > 0.9 and ratio.max() < 1.2, ratio.round(2)


def test_open_mouth_lower_lip_has_no_spikes(decoder, mike):
    # The jaw-open pose of docs/mike.md with the lower lip pushed back (u046 of the demo).
    pose = _values(f3=500, f52=-480, f57=-430, f58=-430, f59=-60, f60=-60, f51=-40, f16=-392)
    out = decoder.deform(pose) - mike.vertices_mm
    outer = _chain(mike, "lower_lip", without=("inner_lip",))
    rim = _chain(mike, "lower_lip", within=("inner_lip",), without=("upper_lip",))
    assert _bump_mm(out[outer])[1] < 1.5                 # was 4.2 mm at 8.2, 8.7, 8.8
    assert (_bump_mm(out[rim])[1:] < 1.5).all()          # was 7.3 mm back at 2.3 alone


@pytest.mark.parametrize("number, point, lip, other", [(16, "2.3", "8.2", "upper_lip"),
                                                       (17, "2.2", "8.1", "lower_lip")])
def test_push_lip_pushes_the_whole_lip_and_not_the_other(decoder, mike, number, point, lip,
                                                         other):
    fp = mike.feature_points
    out = decoder.deform(_values(**{f"f{number}": -300})) - mike.vertices_mm
    np.testing.assert_allclose(out[fp[point], 2], -300 * decoder.fapu.unit_mm("MNS"), atol=1e-9)
    assert out[fp[lip], 2] < 0.5 * out[fp[point], 2]      # the outer lip goes back with it
    corners = set(mike.regions["upper_lip"]) & set(mike.regions["lower_lip"])
    still = sorted(set(mike.regions[other]) - corners)
    np.testing.assert_allclose(out[still], 0.0, atol=1e-12)
