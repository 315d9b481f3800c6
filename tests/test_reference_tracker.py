"""The plain centroid tracker of benchmarks/reference_tracker.py, the peer facelab must beat:
checked against discs at known sub-pixel centres, and on a demo take against the demo truth."""
from __future__ import annotations

import numpy as np

from benchmarks.reference_tracker import nearest_blob_centroid, reference_take, track_centroids
from pipeline.demo.compare import compare_take, read_points2d
from pipeline.formats.markers import read_markers
from tests.fixtures.seed import SEED
from tests.fixtures.tracking import disc_frames, disc_layout, write_frames


def test_nearest_blob_centroid_is_the_blob_mean_and_picks_the_nearest_blob():
    mask = np.zeros((40, 40), bool)
    mask[10:13, 10:14] = True                      # centroid (11.5, 11)
    mask[10:13, 17:19] = True                      # another blob, centroid (17.5, 11)
    np.testing.assert_allclose(nearest_blob_centroid(mask, np.array([12.0, 11.0])), [11.5, 11.0])
    np.testing.assert_allclose(nearest_blob_centroid(mask, np.array([17.0, 12.0])), [17.5, 11.0])
    assert np.isnan(nearest_blob_centroid(mask, np.array([35.0, 35.0]))).all()


def test_discs_at_known_subpixel_centres(tmp_path):
    """Moving discs (analytic anti-aliased coverage) are found within 0.25 px of their centres."""
    rng = np.random.default_rng(SEED)
    n = 30
    base = np.array([[40.0, 40.0], [70.3, 45.6], [100.7, 60.2], [60.4, 80.9]])
    phase = np.linspace(0, 2 * np.pi, n)[:, None, None]
    centres = base + np.concatenate([3.0 * np.sin(phase), 2.0 * np.cos(phase)], axis=2)
    write_frames(tmp_path / "clip.mkv", disc_frames(rng, centres, radius_px=4.0))
    found = track_centroids(tmp_path / "clip.mkv", centres[0], disc_layout())
    assert found.shape == centres.shape
    error = np.linalg.norm(found - centres, axis=2)
    assert error.max() < 0.25, error.max()


def test_a_hidden_disc_is_missing_and_found_again_where_it_was(tmp_path):
    rng = np.random.default_rng(SEED + 1)
    n = 20
    centres = np.array([[40.0, 40.0], [80.0, 50.0], [60.0, 90.0], [110.0, 70.0]]) \
        + np.linspace(0, 3, n)[:, None, None] * np.array([1.0, 0.5])
    frames = disc_frames(rng, centres, radius_px=4.0)
    for k in range(8, 12):                         # paint marker 1 over with skin
        x, y = np.rint(centres[k, 1]).astype(int)
        frames[k][y - 7:y + 8, x - 7:x + 8] = (120, 150, 200)
    write_frames(tmp_path / "clip.mkv", frames)
    found = track_centroids(tmp_path / "clip.mkv", centres[0], disc_layout())
    lost = ~np.isfinite(found[:, 1]).all(axis=1)
    assert lost[8:12].all() and not lost[:8].any() and not lost[12:].any()
    assert np.isfinite(found[:, [0, 2, 3]]).all()


def test_on_a_demo_take_it_scores_against_the_truth_like_facelab(demo_study, tmp_path):
    """Started from the true frame-0 positions it reproduces the demo truth to well under a
    millimetre, scored by the same comparison as facelab's tracker."""
    take = "take01"
    truth_dir = demo_study / "truth" / "takes" / take
    names = read_markers(demo_study / "markers.toml").names
    truth, _ = read_points2d(truth_dir / "points2d.csv", names)
    reference_take(demo_study / "recordings" / take, tmp_path, truth[0, 0], truth[1, 0])
    errors = compare_take(demo_study, tmp_path, take)
    assert errors.rig_rms_mm < 0.5 and errors.head_rms_mm < 0.5
    assert errors.valid_fraction > 0.9


def test_known_labels_in_every_frame_are_searched_around_and_nan_is_not_looked_for(tmp_path):
    rng = np.random.default_rng(SEED + 2)
    n = 12
    centres = np.array([[40.0, 40.0], [80.0, 50.0], [60.0, 90.0], [110.0, 70.0]]) \
        + np.linspace(0, 2, n)[:, None, None] * np.array([1.0, 0.5])
    write_frames(tmp_path / "clip.mkv", disc_frames(rng, centres, radius_px=4.0))
    guide = centres.copy()
    guide[5, 2] = np.nan                           # "hidden" in frame 5 by the labels
    found = track_centroids(tmp_path / "clip.mkv", centres[0], disc_layout(), guide_px=guide)
    assert np.isnan(found[5, 2]).all()
    ok = np.isfinite(guide).all(axis=2)
    assert np.linalg.norm(found[ok] - centres[ok], axis=1).max() < 0.25
