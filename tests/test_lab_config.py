"""The demo lab's configuration (pipeline/demo/lab_config.py) and what each option does to a take.

Every option is checked against what it must produce: the file round trip against the dataclass,
bad files against the one-line error (naming the key and the allowed range, exit 2, nothing
written), head turns against their configured peak, occluders against the renderer's visibility
and pixels, motion blur against the analytic line kernel, light changes against the image's
brightness.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.cli import main
from pipeline.core.errors import FacelabError
from pipeline.demo import rig
from pipeline.demo.head_motion import MAX_TURN_DEG, simulate_head_pose
from pipeline.demo.lab_config import (
    HeadConfig,
    ImagingConfig,
    LabConfig,
    OccluderEvent,
    lab_config_toml,
    read_lab_config,
)
from pipeline.demo.occluders import SKIN_BGR, occluder_frames
from pipeline.demo.render import StereoRenderer, StickerVariation, motion_blur
from pipeline.demo.rig import RigRanges
from pipeline.formats.markers import read_markers
from resources import resource_path

SEED = 4711


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "lab.toml"
    path.write_text('format = "facelab-lab/1"\n' + text, encoding="utf-8")
    return path


def test_defaults_are_the_papers_camera_with_the_demos_pen():
    lab = LabConfig()
    assert lab.rig == "bumblebee" and lab.markers == "shipped"
    assert lab.occluders == (OccluderEvent(kind="pen", take=2, at_s=None, duration_s=1.2),)
    assert lab.head == HeadConfig() and lab.imaging == ImagingConfig()
    assert lab.stickers == StickerVariation()


def test_a_lab_file_reads_back_what_was_written(tmp_path):
    lab = LabConfig(rig="random", rig_ranges=RigRanges(baseline_mm=(100.0, 150.0),
                                                       resolutions=((1280, 720),)),
                    markers="paper-minimal",
                    head=HeadConfig(amplitude=1.5, turn_deg=(25.0, 10.0, 5.0), turns_per_take=2),
                    occluders=(OccluderEvent("hand", 1, 2.0, 1.5), OccluderEvent("microphone", 2)),
                    imaging=ImagingConfig(changes_per_take=2, depth=0.3, exposure_ms=10.0),
                    stickers=StickerVariation(radius_mm=(2.5, 4.0), hue=(0.2, 0.8)),
                    voices="wide")
    path = tmp_path / "lab.toml"
    path.write_text(lab_config_toml(lab), encoding="utf-8")
    assert read_lab_config(path) == lab
    empty = write(tmp_path, "")
    assert read_lab_config(empty) == LabConfig()


@pytest.mark.parametrize(("text", "field", "message"), [
    ("[rig]\npreset = 'fisheye'\n", "rig.preset", "expected one of bumblebee, converging, wide, random"),
    ("[rig]\nbaseline_mm = [50, 120]\n", "rig.baseline_mm", "within 60–400"),
    ("[rig]\nzoom = 2\n", "rig.zoom", "not a key of [rig]"),
    ("[head]\nturn_deg = [40, 0, 0]\n", "head.turn_deg (yaw)", "within 0–25"),
    ("[head]\nturn_deg = [10, 0]\n", "head.turn_deg", "[yaw, pitch, roll]"),
    ("[[occluder]]\nkind = 'umbrella'\n", "occluder[0].kind", "expected one of pen, hand, microphone"),
    ("[[occluder]]\nkind = 'pen'\nduration_s = 0\n", "occluder[0].duration_s", "within 0.1–10"),
    ("[lighting]\nexposure_ms = 50\n", "lighting.exposure_ms", "within 0–33"),
    ("[stickers]\nradius_mm = [4, 3]\n", "stickers.radius_mm", "low <= high"),
    ("[voices]\nranges = 'loud'\n", "voices.ranges", "expected one of default, wide"),
    ("[camera]\nx = 1\n", "camera", "not a table of a lab file"),
    ("[head]\namplitude = 'big'\n", "head.amplitude", "within 0–3"),
])
def test_a_bad_lab_file_names_the_file_the_key_and_the_allowed_values(tmp_path, text, field, message):
    path = write(tmp_path, text)
    with pytest.raises(FacelabError) as info:
        read_lab_config(path)
    assert info.value.field == field
    assert message in info.value.message
    assert info.value.path == str(path)


def test_facelab_demo_refuses_a_bad_lab_file_in_one_line_and_writes_nothing(tmp_path, capsys):
    path = write(tmp_path, "[head]\nturn_deg = [30, 0, 0]\n")
    out = tmp_path / "study"
    code = main(["demo", "--out", str(out), "--lab", str(path), "--utterances", "2",
                 "--voices", "0", "--no-stages"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1
    assert "lab.toml: head.turn_deg (yaw): must be within 0–25" in err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["lab.toml"]


def test_an_occluder_in_a_take_the_demo_does_not_have_is_refused(tmp_path):
    lab = LabConfig(occluders=(OccluderEvent("hand", take=3),))
    with pytest.raises(FacelabError, match="is take 3, but 5 sentences make 1 takes"):
        from pipeline.demo.build import build_demo  # deferred: the demo lab is heavy to import
        build_demo(tmp_path / "study", utterances=5, voices=0, lab=lab)
    assert not (tmp_path / "study").exists()


def test_deliberate_turns_reach_their_configured_peak_about_the_rigs_axes():
    cal = rig.true_rig(np.random.default_rng(SEED), "bumblebee")
    t = np.arange(600) / 30.0
    still = simulate_head_pose(t, rng=np.random.default_rng(1), calibration=cal)
    turned = simulate_head_pose(t, rng=np.random.default_rng(1), calibration=cal,
                                turn_deg=MAX_TURN_DEG, n_turns=2)
    # the same unconscious motion with the turns composed on top of it
    extra = Rotation.from_rotvec(turned.rotvec) * Rotation.from_rotvec(still.rotvec).inv()
    R_body, _ = rig.rig_body_frame(cal)
    body = extra.as_rotvec() @ R_body          # (pitch about x, yaw about y, roll about z)
    peak = np.degrees(np.abs(body).max(axis=0))
    for got, limit in zip((peak[1], peak[0], peak[2]), MAX_TURN_DEG):
        assert 0.8 * limit <= got <= 1.02 * limit
    # turning about the neck swings the head: tens of millimetres, not the 15 mm of drift
    assert np.ptp(turned.translation_mm, axis=0).max() > 30.0
    assert np.array_equal(simulate_head_pose(t, rng=np.random.default_rng(1), calibration=cal).rotvec,
                          still.rotvec)


@pytest.fixture(scope="module")
def scene():
    cal = rig.true_rig(np.random.default_rng(SEED), "bumblebee")
    layout = read_markers(resource_path("markers.toml"))
    renderer = StereoRenderer(cal, layout, rng=np.random.default_rng(SEED))
    from pipeline.demo.head_motion import base_pose  # deferred: only this fixture needs it
    R, t = base_pose(calibration=cal)
    return cal, layout, renderer, R, t


def test_a_hand_hides_the_markers_of_one_cheek_and_is_drawn_in_skin_colour(scene):
    cal, layout, renderer, R, t = scene
    n = 40
    Rs, ts = np.repeat(R[None], n, axis=0), np.repeat(t[None], n, axis=0)
    frames = occluder_frames("hand", Rs, ts, layout, first=5, length=30,
                             rng=np.random.default_rng(3))
    assert frames[0] == () and frames[4] == () and frames[35] == () and len(frames[20]) == 7
    free = renderer.render(R, t, layout.neutral_mm, rng=np.random.default_rng(0))
    held = renderer.render(R, t, layout.neutral_mm, occluders=frames[20], rng=np.random.default_rng(0))
    hidden = free.visible & ~held.visible
    names = {layout.names[m] for m in np.flatnonzero(hidden.any(axis=0))}
    side = "left" if any(n.endswith("_left") for n in names) else "right"
    assert f"cheek_{side}" in names
    assert not any(n.endswith("_right" if side == "left" else "_left") for n in names)
    assert not (held.visible & ~free.visible).any()          # an occluder never reveals
    # the hand's pixels are skin-coloured (within shading), where the cheek's sticker was
    m = layout.index(f"cheek_{side}")
    cam = int(np.flatnonzero(hidden[:, m])[0])
    x, y = np.rint(free.points_px[cam, m]).astype(int)
    pixel = (held.left if cam == 0 else held.right)[y, x].astype(float)
    assert np.abs(pixel / np.asarray(SKIN_BGR) - pixel.sum() / sum(SKIN_BGR)).max() < 0.2


def test_a_microphone_hides_the_chin_but_not_the_forehead(scene):
    cal, layout, renderer, R, t = scene
    frames = occluder_frames("microphone", R[None].repeat(30, 0), t[None].repeat(30, 0), layout,
                             first=0, length=30, rng=np.random.default_rng(5))
    free = renderer.render(R, t, layout.neutral_mm, rng=np.random.default_rng(0))
    held = renderer.render(R, t, layout.neutral_mm, occluders=frames[15], rng=np.random.default_rng(0))
    hidden = free.visible & ~held.visible
    assert hidden[:, layout.index("jaw")].all()
    assert held.visible[:, layout.rigid_indices].all()


def test_motion_blur_spreads_a_point_along_the_motion_and_keeps_its_centre():
    image = np.zeros((41, 41, 3), np.uint8)
    image[20, 20] = 255
    blurred = motion_blur(image, (8.0, 0.0))[..., 0].astype(float)
    row = blurred[20]
    assert blurred.sum() == pytest.approx(255, rel=0.05)
    assert (row > 0).sum() >= 7 and blurred[:17].sum() + blurred[24:].sum() < 0.05 * blurred.sum()
    xs = np.arange(41)
    assert (row * xs).sum() / row.sum() == pytest.approx(20.0, abs=0.15)
    assert np.array_equal(motion_blur(image, (0.2, 0.1)), image)     # below half a pixel: none


def test_brighter_light_brightens_the_picture_and_leaves_the_truth(scene):
    cal, layout, renderer, R, t = scene
    normal = renderer.render(R, t, layout.neutral_mm, rng=np.random.default_rng(0))
    bright = renderer.render(R, t, layout.neutral_mm, rng=np.random.default_rng(0), gain=1.25)
    ratio = bright.left.astype(float).mean() / normal.left.astype(float).mean()
    assert 1.15 < ratio < 1.3
    assert np.array_equal(bright.points_px, normal.points_px)
    assert np.array_equal(bright.visible, normal.visible)


def test_varied_stickers_draw_each_radius_from_its_range(scene):
    cal, layout, _, R, t = scene
    varied = StereoRenderer(cal, layout, rng=np.random.default_rng(SEED),
                            stickers=StickerVariation(radius_mm=(2.0, 4.5), hue=(0.1, 0.9)))
    radii = varied.sticker_radii_mm
    assert radii.min() >= 2.0 and radii.max() <= 4.5 and np.ptp(radii) > 1.0
    plain = StereoRenderer(cal, layout, rng=np.random.default_rng(SEED))
    assert np.all(plain.sticker_radii_mm == 3.0)


def test_a_layout_with_other_rigid_markers_gets_its_truth_in_its_own_head_frame(tmp_path):
    """FORMATS.md: the head frame's origin is the centroid of the layout's rigid markers. The
    paper-minimal layout's four rigid markers are not centred on the demo face's origin, so its
    study's layout, head-frame truth and head pose are all given in its own frame."""
    from pipeline.demo.build import build_demo  # deferred: the demo lab is heavy to import
    from pipeline.formats.trajectories import read_c3d  # deferred: as above

    study = build_demo(tmp_path / "s", utterances=1, voices=0, seed=SEED,
                       lab=LabConfig(markers="paper-minimal"))
    layout = read_markers(study / "markers.toml")
    assert len(layout.markers) == 19
    assert np.abs(layout.neutral_mm[layout.rigid_indices].mean(axis=0)).max() < 1e-9
    shipped = read_markers(resource_path("markers_paper15.toml"))
    offset = shipped.neutral_mm[shipped.rigid_indices].mean(axis=0)
    assert np.abs(offset).max() > 1.0                       # the case this test is about
    assert np.allclose(layout.neutral_mm, shipped.neutral_mm - offset)
    take = study / "truth" / "takes" / "take01"
    head, rig_frame = read_c3d(take / "head.c3d"), read_c3d(take / "rig.c3d")
    pose = np.loadtxt(take / "head_pose.csv", delimiter=",", skiprows=1)
    R = Rotation.from_rotvec(pose[:, 2:5]).as_matrix()
    predicted = np.einsum("nij,nmj->nmi", R, head.positions_mm) + pose[:, None, 5:8]
    assert np.abs(predicted - rig_frame.positions_mm).max() < 1e-3     # float32 C3D
    rigid = head.positions_mm[:, layout.rigid_indices]
    assert np.abs(rigid.mean(axis=1)).max() < 1e-3                      # rigid centroid at 0
