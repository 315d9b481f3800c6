"""FAPU and the FAP encoder (pipeline/mpeg4/fapu.py, pipeline/mpeg4/fap_encoder.py): known answers, an independent
per-FAP reference written from MPEG4.md §3/§6, resampling against numpy interpolation."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.faps import FAP_MAX, FAPS, N_FAPS, FapSequence, fap_by_name
from pipeline.formats.markers import read_markers
from pipeline.formats.trajectories import Trajectories
from pipeline.mpeg4.fap_encoder import ENCODED_FAPS, INNER_FROM_OUTER, encode_faps, encode_positions
from pipeline.mpeg4.fapu import FAPU, compute_fapu, fapu_from_feature_points
from resources import resource_path

#: Independent reference, MPEG4.md §3 tables: FAP → (feature point, axis, sign, FAPU).
REFERENCE = {
    3: ("2.1", 1, -1, "MNS"), 14: ("2.1", 2, +1, "MNS"), 16: ("8.2", 2, +1, "MNS"),
    17: ("8.1", 2, +1, "MNS"), 39: ("5.1", 0, +1, "ES"), 40: ("5.2", 0, -1, "ES"),
    41: ("5.3", 1, +1, "ENS"), 42: ("5.4", 1, +1, "ENS"), 51: ("8.1", 1, -1, "MNS"),
    52: ("8.2", 1, +1, "MNS"), 53: ("8.3", 0, +1, "MW"), 54: ("8.4", 0, -1, "MW"),
    55: ("8.5", 1, -1, "MNS"), 56: ("8.6", 1, -1, "MNS"), 57: ("8.7", 1, +1, "MNS"),
    58: ("8.8", 1, +1, "MNS"), 59: ("8.3", 1, +1, "MNS"), 60: ("8.4", 1, +1, "MNS"),
    61: ("9.1", 0, +1, "ENS"), 62: ("9.2", 0, -1, "ENS"),
}
UNIDIRECTIONAL = {3, 14, 41, 42, 47}


@pytest.fixture(scope="module")
def layout():
    return read_markers(resource_path("markers.toml"))


@pytest.fixture
def rng():
    return np.random.default_rng(20240508)


def _fapu_mm(fapu: FAPU, unit: str) -> float:
    return {"ES": fapu.es0_mm, "ENS": fapu.ens0_mm, "MNS": fapu.mns0_mm, "MW": fapu.mw0_mm,
            "IRISD": fapu.irisd0_mm}[unit] / 1024.0


def test_table_matches_the_standard_directions():
    assert len(FAPS) == N_FAPS and [f.number for f in FAPS] == list(range(1, 69))
    for number, (_fdp, axis, sign, unit) in REFERENCE.items():
        fap = FAPS[number - 1]
        expected = np.zeros(3)
        expected[axis] = sign
        np.testing.assert_array_equal(fap.direction, expected, err_msg=fap.name)
        assert fap.unit == unit, fap.name
    assert {f.number for f in FAPS if f.unidirectional} == UNIDIRECTIONAL
    assert fap_by_name("open_jaw").number == 3 and fap_by_name("stretch_r_nose").number == 62
    assert sorted(ENCODED_FAPS) == sorted(REFERENCE)
    assert {n: ENCODED_FAPS[n] for n in REFERENCE} == {n: r[0] for n, r in REFERENCE.items()}


def test_fapu_from_the_standard_points_is_axis_aligned():
    points = {"3.5": np.array([31.0, 0.0, 5.0]), "3.6": np.array([-32.0, 0.0, 5.0]),
              "9.15": np.array([0.0, -47.0, 20.0]), "2.2": np.array([0.0, -68.0, 10.0]),
              "8.3": np.array([25.0, -70.0, 3.0]), "8.4": np.array([-26.0, -70.0, 3.0]),
              "3.1": np.array([31.0, 5.5, 8.0]), "3.3": np.array([31.0, -5.0, 8.0])}
    fapu = fapu_from_feature_points(points)
    assert fapu.es0_mm == pytest.approx(63.0)
    assert fapu.ens0_mm == pytest.approx(47.0)
    assert fapu.mns0_mm == pytest.approx(21.0)
    assert fapu.mw0_mm == pytest.approx(51.0)
    assert fapu.irisd0_mm == pytest.approx(10.5)
    assert fapu.estimated == ()
    assert fapu.unit_mm("MW") == pytest.approx(51.0 / 1024)
    scale = fapu.scale_per_fap()
    assert np.isnan(scale[:2]).all() and scale[22] == 1e-5 and scale[2] == pytest.approx(21 / 1024)


def test_fapu_proxies_and_hand_measured_values(layout):
    fapu = compute_fapu(None, layout)
    lc, rc = layout.by_fdp("8.3").neutral_mm, layout.by_fdp("8.4").neutral_mm
    assert fapu.mw0_mm == pytest.approx(abs(lc[0] - rc[0]))
    nose_y = (layout.by_fdp("9.1").neutral_mm[1] + layout.by_fdp("9.2").neutral_mm[1]) / 2
    assert fapu.mns0_mm == pytest.approx(abs(nose_y - layout.by_fdp("8.1").neutral_mm[1]))
    assert set(fapu.estimated) == {"ES", "ENS", "MNS", "IRISD"}
    assert 50 < fapu.es0_mm < 75 and 35 < fapu.ens0_mm < 60 and 8 < fapu.irisd0_mm < 15
    hand = compute_fapu(None, layout, es0_mm=64.0, ens0_mm=45.0, mns0_mm=20.0, irisd0_mm=11.0)
    assert (hand.es0_mm, hand.ens0_mm, hand.mns0_mm, hand.irisd0_mm) == (64.0, 45.0, 20.0, 11.0)
    assert hand.estimated == ()
    with pytest.raises(FacelabError, match="mouth width"):
        fapu_from_feature_points({"9.1": np.zeros(3)})
    with pytest.raises(FacelabError, match="positive"):
        FAPU(es0_mm=0.0, ens0_mm=1, mns0_mm=1, mw0_mm=1, irisd0_mm=1)


def test_measured_neutral_replaces_layout_positions(layout, rng):
    neutral = layout.neutral_mm + rng.normal(0, 1.0, layout.neutral_mm.shape)
    neutral[layout.index("lip_corner_right")] = np.nan        # not measured → layout's
    frames = neutral[None] + rng.normal(0, 0.01, (5,) + neutral.shape)
    fapu = compute_fapu(frames, layout)
    left = np.median(frames[:, layout.index("lip_corner_left"), 0])
    right = layout.by_fdp("8.4").neutral_mm[0]
    assert fapu.mw0_mm == pytest.approx(abs(left - right))


def _one_fapu_faces(layout, fapu, numbers):
    """Frame k: the neutral face with FAP numbers[k]'s point moved one FAPU along its axis."""
    neutral = layout.neutral_mm
    pos = np.repeat(neutral[None], len(numbers), axis=0)
    for k, number in enumerate(numbers):
        fdp, axis, sign, unit = REFERENCE[number]
        pos[k, layout.index(layout.by_fdp(fdp).name), axis] += sign * _fapu_mm(fapu, unit)
    return pos


def test_one_fapu_along_each_axis_gives_one(layout):
    fapu = compute_fapu(None, layout)
    numbers = sorted(REFERENCE)
    pos = _one_fapu_faces(layout, fapu, numbers)
    traj = Trajectories(layout.names, pos, 25.0)
    seq = encode_faps(traj, layout.neutral_mm, layout, fps=25)
    assert isinstance(seq, FapSequence) and seq.fap_numbers == tuple(numbers)
    expected = np.zeros((len(numbers), N_FAPS))
    for k, number in enumerate(numbers):
        expected[k, number - 1] = 1.0
    np.testing.assert_allclose(seq.values, expected, atol=1e-9)


def test_inner_lips_copy_their_outer_twins(layout):
    fapu = compute_fapu(None, layout)
    numbers = sorted(REFERENCE)
    pos = _one_fapu_faces(layout, fapu, numbers)
    seq = encode_faps(Trajectories(layout.names, pos, 25.0), layout.neutral_mm, layout,
                      inner_lips=True)
    assert set(seq.fap_numbers) == set(numbers) | set(INNER_FROM_OUTER)
    for inner, outer in INNER_FROM_OUTER.items():
        assert FAPS[inner - 1].unit == FAPS[outer - 1].unit
        np.testing.assert_array_equal(FAPS[inner - 1].direction, FAPS[outer - 1].direction)
        np.testing.assert_array_equal(seq.values[:, inner - 1], seq.values[:, outer - 1])


def test_random_motion_matches_the_reference_formula(layout, rng):
    fapu = compute_fapu(None, layout)
    t = 40
    pos = layout.neutral_mm[None] + rng.normal(0, 0.3, (t,) + layout.neutral_mm.shape)
    values, mask = encode_positions(pos, layout.neutral_mm, layout.names, layout, fapu,
                                    clip=False)
    for number, (fdp, axis, sign, unit) in REFERENCE.items():
        m = layout.index(layout.by_fdp(fdp).name)
        want = sign * (pos[:, m, axis] - layout.neutral_mm[m, axis]) / _fapu_mm(fapu, unit)
        np.testing.assert_allclose(values[:, number - 1], want, rtol=1e-12, atol=1e-9)
    assert mask.sum() == 20 and not values[:, ~mask].any()


def test_ranges_and_unidirectional_faps_are_clipped(layout):
    fapu = compute_fapu(None, layout)
    pos = np.repeat(layout.neutral_mm[None], 3, axis=0)
    jaw = layout.index("jaw")
    pos[0, jaw, 1] += 2.0                 # jaw up: open_jaw would be negative
    pos[1, jaw, 1] -= 500.0               # far beyond the range
    pos[2, jaw, 2] -= 3.0                 # jaw back: thrust_jaw negative
    seq = encode_faps(Trajectories(layout.names, pos, 25.0), layout.neutral_mm, layout)
    assert seq.values[0, 2] == 0.0 and seq.values[1, 2] == FAP_MAX[2] and seq.values[2, 13] == 0.0
    raw = encode_faps(Trajectories(layout.names, pos, 25.0), layout.neutral_mm, layout, clip=False)
    assert raw.values[0, 2] == pytest.approx(-2.0 / _fapu_mm(fapu, "MNS"))


def test_resampling_to_the_output_rate(layout):
    rate, fps, n = 30.0, 25, 61
    t = np.arange(n) / rate
    pos = np.repeat(layout.neutral_mm[None], n, axis=0)
    jaw = layout.index("jaw")
    pos[:, jaw, 1] -= 3.0 * np.sin(2 * np.pi * 1.5 * t) ** 2
    traj = Trajectories(layout.names, pos, rate)
    fapu = compute_fapu(None, layout)
    seq = encode_faps(traj, layout.neutral_mm, layout, fps=fps)
    assert seq.fps == fps and seq.n_frames == int(np.floor((n - 1) / rate * fps + 1e-9)) + 1
    native = (layout.neutral_mm[jaw, 1] - pos[:, jaw, 1]) / _fapu_mm(fapu, "MNS")
    np.testing.assert_allclose(seq.values[:, 2], np.interp(seq.times_s, t, native), atol=1e-9)


def test_missing_samples_stay_missing_and_labels_may_be_reordered(layout, rng):
    n = 10
    order = rng.permutation(len(layout.names))
    labels = tuple(layout.names[i] for i in order)
    pos = layout.neutral_mm[order][None] + rng.normal(0, 0.2, (n, len(labels), 3))
    lip = labels.index("lip_upper_mid")
    pos[4, lip] = np.nan
    neutral = Trajectories(labels, layout.neutral_mm[order][None], 30.0)
    seq = encode_faps(Trajectories(labels, pos, 25.0), neutral, layout, fps=25)
    assert np.isnan(seq.values[4, 50]) and np.isnan(seq.values[4, 16])
    assert np.isfinite(np.delete(seq.values[4], [16, 50])).all()
    ref = encode_faps(Trajectories(layout.names, pos[:, np.argsort(order)], 25.0),
                      layout.neutral_mm, layout)
    np.testing.assert_allclose(seq.values, ref.values, equal_nan=True)


def test_markers_the_layout_lacks_leave_their_faps_out(layout):
    keep = [i for i, m in enumerate(layout.markers) if m.fdp not in ("9.1", "9.2")]
    labels = tuple(layout.names[i] for i in keep)
    pos = layout.neutral_mm[keep][None]
    seq = encode_faps(Trajectories(labels, pos, 25.0), layout.neutral_mm[keep], layout)
    assert 61 not in seq.fap_numbers and 62 not in seq.fap_numbers and len(seq.fap_numbers) == 18


def test_bad_input_is_named(layout):
    traj = Trajectories(layout.names, layout.neutral_mm[None], 25.0)
    with pytest.raises(FacelabError, match="fps"):
        encode_faps(traj, layout.neutral_mm, layout, fps=0)
    with pytest.raises(FacelabError, match="neutral"):
        encode_faps(traj, layout.neutral_mm[:3], layout)
    with pytest.raises(FacelabError, match="shape"):
        FapSequence(fps=25.0, values=np.zeros((2, 67)), mask=np.zeros(68, bool))


def test_cli_fap_and_fap_info(tmp_path, layout, rng, capsys):
    import shutil

    from app.cli import main
    from pipeline.formats.corpus import write_corpus_manifest
    from pipeline.formats.fap import read_fap
    from pipeline.formats.trajectories import write_c3d

    corpus = tmp_path / "corpus"
    (corpus / "spk01").mkdir(parents=True)
    shutil.copy(resource_path("markers.toml"), corpus / "markers.toml")
    write_corpus_manifest(corpus, av_speaker="spk01", fps=30.0)
    neutral = layout.neutral_mm[None] + rng.normal(0, 0.02, (3,) + layout.neutral_mm.shape)
    write_c3d(Trajectories(layout.names, neutral, 30.0), corpus / "spk01" / "neutral.c3d")
    fapu = compute_fapu(neutral, layout)
    pos = np.repeat(np.median(neutral, axis=0)[None], 31, axis=0)
    pos[:, layout.index("jaw"), 1] -= np.linspace(0, 3.0, 31)          # jaw opens 3 mm in 1 s
    write_c3d(Trajectories(layout.names, pos, 30.0), corpus / "spk01" / "u001.c3d")
    out = tmp_path / "u001.fap"
    assert main(["fap", str(corpus / "spk01" / "u001.c3d"), "--neutral",
                 str(corpus / "spk01" / "neutral.c3d"), "--out", str(out), "--fps", "25"]) == 0
    seq, info = read_fap(out)
    assert info.variant == "standard" and info.fps == 25 and seq.n_frames == 26
    assert len(seq.fap_numbers) == 20
    want = np.rint(np.linspace(0, 3.0, 26) / _fapu_mm(fapu, "MNS"))
    np.testing.assert_allclose(seq.values[:, 2], want, atol=1.0)     # c3d stores float32
    capsys.readouterr()
    assert main(["fap-info", str(out)]) == 0
    printed = capsys.readouterr().out
    for line in ("version: 2.1", "name: u001", "fps: 25", "frames: 26",
                 "masked FAPs: 3, 14, 16-17, 39-42, 51-62 (20)", "variant: standard"):
        assert line in printed
    lone = tmp_path / "lone.c3d"
    shutil.copy(corpus / "spk01" / "u001.c3d", lone)
    assert main(["fap", str(lone), "--neutral", str(lone), "--out", str(out)]) == 2
    assert "--markers" in capsys.readouterr().err


def test_synthesized_positions_encode_like_measured_ones(layout, rng):
    from types import SimpleNamespace

    from pipeline.mpeg4.fap_encoder import trajectories_from_synthesis

    pos = layout.neutral_mm[None] + rng.normal(0, 0.3, (12,) + layout.neutral_mm.shape)
    model = SimpleNamespace(layout_names=layout.names, fps=30.0, neutral_mm=layout.neutral_mm)
    traj = trajectories_from_synthesis(SimpleNamespace(positions_mm=pos), model)
    assert traj.rate_hz == 30.0 and traj.labels == layout.names
    seq = encode_faps(traj, model.neutral_mm, layout, fps=30)
    ref = encode_faps(Trajectories(layout.names, pos, 30.0), layout.neutral_mm, layout, fps=30)
    np.testing.assert_array_equal(seq.values, ref.values)
