"""Tests of pipeline/tracking/stereo_tracker.py: NCC marker tracking against the demo lab's truth.

Data: a real demo take built with a seed the tracker was not tuned on (module fixture), a
short clip rendered here with a pen sweeping across the mouth (occlusion and reacquisition),
and analytic clips of discs at known sub-pixel positions.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.core.errors import CancelledError, FacelabError
from pipeline.demo.compare import read_points2d
from pipeline.formats.markers import read_markers
from pipeline.tracking.camera_tracker import class_images, membership_luts
from pipeline.tracking.params import TrackingParams
from pipeline.tracking.stereo_tracker import TrackResult, track_recording
from resources import resource_path
from tests.fixtures.tracking import disc_frames, disc_layout, write_frames

BUILD_SEED = 913
CLIP_SEED = 4711
MAX_VALID_ERROR_PX = 2.0


# ------------------------------------------------------------------------------ helpers

def _initial(points, visible):
    return [np.where(visible[c, 0][:, None], points[c, 0], np.nan) for c in range(2)]


def _errors(result: TrackResult, points: np.ndarray) -> np.ndarray:
    """(2, N, M) distance to the truth, NaN where the tracker reports the marker missing."""
    return np.stack([np.linalg.norm(result.left_px - points[0], axis=2),
                     np.linalg.norm(result.right_px - points[1], axis=2)])


def _check_against_truth(result: TrackResult, points, visible) -> dict:
    """The accuracy contract: RMS, no wrong valid sample, and the figures for the report."""
    err = _errors(result, points)
    valid = np.isfinite(err)
    lost = np.stack([result.lost_left, result.lost_right])
    assert np.array_equal(lost, ~valid)
    good = valid & visible
    rms = float(np.sqrt(np.mean(err[good] ** 2)))
    assert rms <= 0.2, f"2-D RMS error {rms:.3f} px"
    assert np.all(err[valid] <= MAX_VALID_ERROR_PX), \
        f"a valid sample is {np.nanmax(err):.2f} px off the truth"
    # Markers visible in every frame of a camera are (almost) never lost there. Not "never":
    # a sticker the face itself half hides (chin, lower cheeks) still counts as visible in the
    # truth (its centre is), and the tracker drops such a sample rather than report a biased one.
    always = visible.all(axis=1)                                   # (2, M)
    lost_always = [int((~valid[c][:, always[c]]).sum()) for c in range(2)]
    n_always = sum(int(always[c].sum()) for c in range(2)) * visible.shape[1]
    assert sum(lost_always) <= 0.01 * n_always, \
        f"always-visible markers lost in {lost_always} samples (left, right) of {n_always}"
    return {"rms_px": rms, "max_px": float(err[good].max()),
            "coverage": float(good.sum() / visible.sum()), "lost_always": lost_always,
            "n_always": n_always}


# ------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def demo_take(tmp_path_factory):
    from pipeline.demo.build import build_demo

    study = build_demo(tmp_path_factory.mktemp("tracking") / "study", utterances=1, voices=0,
                       seed=BUILD_SEED, workers=1)
    layout = read_markers(study / "markers.toml")
    take = study / "recordings" / "take01"
    points, visible = read_points2d(study / "truth" / "takes" / "take01" / "points2d.csv",
                                 layout.names)
    return take, layout, points, visible


PEN_FIRST, PEN_LENGTH = 14, 20


def _pen_clip(folder: Path, *, n_frames: int = 48, first: int = PEN_FIRST,
              length: int = PEN_LENGTH):
    """Render a short take with a pen sweeping across the mouth; return layout, truth."""
    from pipeline.demo.articulation import phones_from_text, simulate_articulation
    from pipeline.demo.head_motion import simulate_head_pose
    from pipeline.demo.render import StereoRenderer
    from pipeline.demo.rig import true_rig

    rng = np.random.default_rng(CLIP_SEED)
    layout = read_markers(resource_path("markers.toml"))
    calibration = true_rig(rng)
    times = np.arange(n_frames) / 30.0
    motion = simulate_articulation(phones_from_text("ama bu oda", rng=rng), times_s=times,
                                   layout=layout, rng=rng)
    R, t = simulate_head_pose(times, rng=rng, calibration=calibration).matrices()
    markers = layout.neutral_mm + motion.displacement_mm
    mouth = layout.neutral_mm[[layout.index("lip_upper_mid"), layout.index("lip_lower_mid")]].mean(0)
    renderer = StereoRenderer(calibration, layout, rng=rng)
    frames, points, visible = ([], []), [], []
    for k in range(n_frames):
        occluders = ()
        if first <= k < first + length:
            s = (k - first) / (length - 1)
            centre = R[k] @ mouth + t[k] + np.array([-70.0 + 140.0 * s, 0.0, -45.0])
            occluders = ((centre + (0.0, -45.0, 0.0), centre + (8.0, 45.0, 0.0), 5.0),)
        pair = renderer.render(R[k], t[k], markers[k], occluders=occluders, rng=rng)
        frames[0].append(pair.left)
        frames[1].append(pair.right)
        points.append(pair.points_px)
        visible.append(pair.visible)
    paths = folder / "left.mkv", folder / "right.mkv"
    for path, video in zip(paths, frames):
        write_frames(path, video)
    return paths, layout, np.stack(points, axis=1), np.stack(visible, axis=1)


@pytest.fixture(scope="module")
def pen_clip(tmp_path_factory):
    return _pen_clip(tmp_path_factory.mktemp("pen"))


# ------------------------------------------------------------------------------ tests

def test_demo_take_accuracy(demo_take):
    take, layout, points, visible = demo_take
    init = _initial(points, visible)
    fractions = []
    result = track_recording(take / "left.mkv", take / "right.mkv", init[0], init[1], layout,
                             progress=lambda f, m: fractions.append(f))
    n, m = points.shape[1:3]
    assert result.left_px.shape == (n, m, 2) and result.score_right.shape == (n, m)
    assert result.names == layout.names
    figures = _check_against_truth(result, points, visible)
    print("tracking figures:", figures)
    assert figures["coverage"] > 0.95, figures
    scores = np.concatenate([result.score_left[~result.lost_left],
                             result.score_right[~result.lost_right]])
    assert np.all((scores >= TrackingParams().min_score) & (scores <= 1.0))
    assert fractions == sorted(fractions) and 0 < fractions[-1] < 1


def test_pen_occlusion_missing_then_found(pen_clip):
    (left, right), layout, points, visible = pen_clip
    init = _initial(points, visible)
    result = track_recording(left, right, init[0], init[1], layout)
    _check_against_truth(result, points, visible)
    err = _errors(result, points)
    pen = np.zeros(points.shape[1], bool)
    pen[PEN_FIRST:PEN_FIRST + PEN_LENGTH] = True
    occluded_markers = 0
    for c in range(2):
        for m in range(points.shape[2]):
            vis = visible[c, :, m]
            # Occluded (by anything): missing, or (a sliver still showing) within 2 px.
            hidden = ~vis
            assert np.all(~np.isfinite(err[c, hidden, m]) | (err[c, hidden, m] <= 2.0))
            if vis.all() or (hidden & ~pen).any():
                continue        # never hidden, or also hidden by the face itself (see below)
            occluded_markers += 1
            # Hidden by the pen only: found again within 2 frames of every reappearance.
            for k in np.flatnonzero(vis[1:] & ~vis[:-1]) + 1:
                window = np.isfinite(err[c, k:k + 3, m])
                assert window.any(), f"camera {c} {layout.names[m]}: not found after frame {k}"
    assert occluded_markers >= 4            # the pen really hid the mouth markers


def test_known_subpixel_motion(tmp_path):
    """Discs moving along known sub-pixel paths are tracked within 0.25 px (analytic truth).

    The bound is the centroid's sub-pixel phase bias: membership is not linear in a pixel's
    coverage, so the thresholded blob is slightly quantised (measured: up to about 0.2 px).
    """
    rng = np.random.default_rng(CLIP_SEED + 1)
    n = 40
    base = np.array([[40.0, 40.0], [70.3, 45.6], [100.7, 60.2], [60.4, 80.9]])
    phase = np.linspace(0, 2 * np.pi, n)[:, None, None]
    centres = base + np.concatenate([3.0 * np.sin(phase), 2.0 * np.cos(phase)], axis=2) \
        * np.array([1.0, -0.5, 0.7, 1.2])[None, :, None]
    frames = disc_frames(rng, centres)
    layout = disc_layout()
    tmp = tmp_path
    write_frames(tmp / "l.mkv", frames)
    write_frames(tmp / "r.mkv", frames[::-1])
    result = track_recording(tmp / "l.mkv", tmp / "r.mkv", centres[0], centres[-1], layout)
    assert not result.lost_left.any() and not result.lost_right.any()
    for tracked, truth in ((result.left_px, centres), (result.right_px, centres[::-1])):
        error = np.linalg.norm(tracked - truth, axis=2)
        assert error.max() < 0.25 and np.sqrt(np.mean(error ** 2)) < 0.15


def test_disappearing_disc_is_missing_not_wrong(tmp_path):
    """A disc removed for 5 frames is NaN there and found on the frame it returns."""
    rng = np.random.default_rng(CLIP_SEED + 2)
    n = 30
    base = np.array([[40.0, 40.0], [80.0, 50.0], [60.0, 90.0], [110.0, 70.0]])
    centres = base + np.linspace(0, 6, n)[:, None, None] * np.array([1.0, 0.4])
    frames = disc_frames(rng, centres)
    hidden = range(12, 17)
    for k in hidden:                               # paint marker 1 over with skin
        x, y = np.rint(centres[k, 1]).astype(int)
        frames[k][y - 6:y + 7, x - 6:x + 7] = (120, 150, 200)
    write_frames(tmp_path / "l.mkv", frames)
    write_frames(tmp_path / "r.mkv", frames)
    result = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[0], centres[0],
                             disc_layout())
    lost = result.lost_left[:, 1]
    assert lost[list(hidden)].all() and not lost[:12].any() and not lost[17:].any()
    assert np.linalg.norm(result.left_px[17:, 1] - centres[17:, 1], axis=1).max() < 0.25
    assert not result.lost_left[:, [0, 2, 3]].any()


def test_membership_agrees_with_colour_class():
    """Membership is 1 for saturated pixels inside a class's hue range, 0 well outside it."""
    rng = np.random.default_rng(CLIP_SEED + 3)
    layout = read_markers(resource_path("markers.toml"))
    params = TrackingParams()
    hue = rng.uniform(0, 360, 4000)
    hsv = np.stack([hue / 360 * 255.999, np.full_like(hue, 220), np.full_like(hue, 200)], -1)
    bgr = cv2.cvtColor(hsv.astype(np.uint8).reshape(40, 100, 3), cv2.COLOR_HSV2BGR_FULL)
    measured_hue = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV_FULL)[..., 0].ravel() * 360.0 / 256.0
    luts = [membership_luts(c, params) for c in layout.colors.values()]
    for (member, _), colour in zip(class_images(bgr, luts, 1.0), layout.colors.values()):
        member = member.ravel()
        inside = colour.contains_hue(measured_hue)
        far = ~colour.contains_hue(measured_hue - params.hue_margin_deg) & \
            ~colour.contains_hue(measured_hue + params.hue_margin_deg) & ~inside
        assert np.all(member[inside] > 0.99) and np.all(member[far] == 0.0)


def test_cancel(demo_take):
    take, layout, points, visible = demo_take
    init = _initial(points, visible)
    calls = []
    with pytest.raises(CancelledError):
        track_recording(take / "left.mkv", take / "right.mkv", init[0], init[1], layout,
                        cancel=lambda: calls.append(1) or len(calls) > 5)


def test_bad_input(demo_take, tmp_path):
    take, layout, points, visible = demo_take
    init = _initial(points, visible)
    with pytest.raises(FacelabError, match="shape"):
        track_recording(take / "left.mkv", take / "right.mkv", init[0][:5], init[1], layout)
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"not a video")
    with pytest.raises(FacelabError, match="junk.mkv"):
        track_recording(junk, take / "right.mkv", init[0], init[1], layout)
    with pytest.raises(FacelabError, match="missing.mkv"):
        track_recording(tmp_path / "missing.mkv", take / "right.mkv", init[0], init[1], layout)
    # Left shorter than right: a clear message naming the short file.
    cap = cv2.VideoCapture(str(take / "left.mkv"))
    frames = [cap.read()[1] for _ in range(5)]
    cap.release()
    write_frames(tmp_path / "short.mkv", frames)
    with pytest.raises(FacelabError, match="short.mkv.*same number of frames"):
        track_recording(tmp_path / "short.mkv", take / "right.mkv", init[0], init[1], layout)
    with pytest.raises(FacelabError, match="search_radius_px"):
        track_recording(take / "left.mkv", take / "right.mkv", init[0], init[1], layout,
                        params=TrackingParams(search_radius_px=0))
