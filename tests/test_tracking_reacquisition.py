"""Tests of pipeline/tracking/reacquisition.py: lost markers found again from the head pose, wrong
samples refused.

Data: a short clip rendered here (seed the tracker was not tuned on) with a pen held across the
face for part of it, tracked by the NCC tracker; then samples deleted or moved on purpose.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.formats.markers import read_markers
from pipeline.tracking.reacquisition import REACQUIRED_SCORE, reacquire
from pipeline.tracking.stereo_tracker import track_recording
from pipeline.tracking.triangulation import triangulate
from resources import resource_path
from tests.fixtures.tracking import write_frames

CLIP_SEED = 5150
N_FRAMES, PEN_FIRST, PEN_LENGTH = 40, 12, 14


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A rendered stereo clip with a pen across the mouth and cheek; its truth and NCC tracks."""
    from pipeline.demo.articulation import phones_from_text, simulate_articulation
    from pipeline.demo.head_motion import simulate_head_pose
    from pipeline.demo.render import StereoRenderer
    from pipeline.demo.rig import true_rig

    folder = tmp_path_factory.mktemp("reacquisition")
    rng = np.random.default_rng(CLIP_SEED)
    layout = read_markers(resource_path("markers.toml"))
    calibration = true_rig(rng)
    times = np.arange(N_FRAMES) / 30.0
    motion = simulate_articulation(phones_from_text("bu oda ama", rng=rng), times_s=times,
                                   layout=layout, rng=rng)
    R, t = simulate_head_pose(times, rng=rng, calibration=calibration).matrices()
    markers = layout.neutral_mm + motion.displacement_mm
    mouth = layout.neutral_mm[layout.index("lip_corner_left")]
    renderer = StereoRenderer(calibration, layout, rng=rng)
    frames, points, visible = ([], []), [], []
    for k in range(N_FRAMES):
        occluders = ()
        if PEN_FIRST <= k < PEN_FIRST + PEN_LENGTH:
            centre = R[k] @ mouth + t[k] + np.array([0.0, 0.0, -40.0])
            occluders = ((centre + (-40.0, -30.0, 0.0), centre + (40.0, 30.0, 0.0), 6.0),)
        pair = renderer.render(R[k], t[k], markers[k], occluders=occluders, rng=rng)
        frames[0].append(pair.left)
        frames[1].append(pair.right)
        points.append(pair.points_px)
        visible.append(pair.visible)
    paths = folder / "left.mkv", folder / "right.mkv"
    for path, video in zip(paths, frames):
        write_frames(path, video)
    points, visible = np.stack(points, axis=1), np.stack(visible, axis=1)
    initial = [np.where(visible[c, 0][:, None], points[c, 0], np.nan) for c in range(2)]
    tracked = track_recording(paths[0], paths[1], initial[0], initial[1], layout, parallel=False)
    return paths, layout, calibration, points, visible, tracked


def _px(result) -> np.ndarray:
    return np.stack([result.left_px, result.right_px])


def test_nothing_hidden_is_reported_and_nothing_found_is_wrong(clip):
    paths, layout, calibration, points, visible, tracked = clip
    out = reacquire(tracked, paths[0], paths[1], calibration, layout)
    before, after = _px(tracked), _px(out)
    assert after.shape == before.shape
    found = np.isfinite(after).all(axis=3) & ~np.isfinite(before).all(axis=3)
    error = np.linalg.norm(after - points, axis=3)
    assert np.all(error[found] <= 1.0), f"a found sample is {np.nanmax(error[found]):.2f} px off"
    tri = triangulate(calibration, after[0], after[1])
    assert not np.any(tri.valid & ~visible.all(axis=0)), "a hidden sample triangulates"
    scores = np.stack([out.score_left, out.score_right])
    assert np.all(scores[found] == REACQUIRED_SCORE)
    lost = np.stack([out.lost_left, out.lost_right])
    assert np.array_equal(lost, ~np.isfinite(after).all(axis=3))
    both = visible.all(axis=0)
    seen_before = triangulate(calibration, before[0], before[1]).valid
    assert tri.valid[both].mean() >= seen_before[both].mean()


def test_deleted_samples_are_found_where_the_tracker_had_them(clip):
    """Samples removed from a good track come back at the tracker's own positions."""
    paths, layout, calibration, points, visible, tracked = clip
    rigid, speech = layout.index("forehead_left"), layout.index("cheek_right")
    gap = slice(28, 36)
    px = _px(tracked).copy()
    keep = px[:, gap].copy()
    assert np.isfinite(keep[:, :, [rigid, speech]]).all()
    px[0, gap, rigid] = np.nan
    px[1, gap, speech] = np.nan
    holed = replace(tracked, left_px=px[0], right_px=px[1],
                    lost_left=~np.isfinite(px[0, ..., 0]), lost_right=~np.isfinite(px[1, ..., 0]))
    out = _px(reacquire(holed, paths[0], paths[1], calibration, layout))
    assert np.allclose(out[0, gap, rigid], keep[0, :, rigid], atol=0.05)
    assert np.allclose(out[1, gap, speech], keep[1, :, speech], atol=0.05)


def test_a_rigid_sample_moved_off_the_pose_is_refused(clip):
    """A rigid marker's sample 3 px off (on another blob, say) in one camera is not reported."""
    paths, layout, calibration, points, visible, tracked = clip
    m = layout.index("temple_right")
    px = _px(tracked).copy()
    frames = np.arange(30, 34)
    assert np.isfinite(px[:, frames, m]).all()
    px[0, frames, m, 0] += 3.0
    moved = replace(tracked, left_px=px[0], right_px=px[1])
    out = _px(reacquire(moved, paths[0], paths[1], calibration, layout))
    error = np.linalg.norm(out[0, frames, m] - points[0, frames, m], axis=1)
    assert np.all(~np.isfinite(error) | (error <= 0.5))
