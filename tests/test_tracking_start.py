"""Tests of tracking from any labelled frame and of the fast tracker's building blocks.

- ``track_recording(start_frame=k)`` against tracking from frame 0 (demo take), against the
  analytic truth of disc clips, and its backward pass against forward tracking of the
  reversed video (an independent second path through the same frames);
- the parallel (worker process) and serial paths give the same result;
- the vectorised blob and coverage centroids against straightforward per-marker reference
  implementations (OpenCV moments; the per-sticker loop they replaced);
- ``take_tracking.label_frame`` and ``track_take(start_frame=k)`` on the demo study; frame k
  read by seeking (PyAV and the OpenCV fallback) against decoding from the start;
- the tracker's names stay importable from ``pipeline.tracking.stereo_tracker`` after its move to
  ``pipeline.tracking.camera_tracker``.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

import pipeline.tracking.camera_tracker as camera_tracker
import pipeline.tracking.stereo_tracker as tracking
import pipeline.tracking.streams as tracking_streams
from pipeline.core.errors import FacelabError
from pipeline.demo.compare import read_points2d
from pipeline.formats.markers import read_markers
from pipeline.tracking.params import TrackingParams
from pipeline.tracking.stereo_tracker import track_recording
from tests.fixtures.tracking import disc_frames, disc_layout, write_frames

START = 40
SEED = 5150


def _truth(study, take, names):
    return read_points2d(study / "truth" / "takes" / take / "points2d.csv", names)


@pytest.fixture(scope="module")
def take(demo_study):
    layout = read_markers(demo_study / "markers.toml")
    points, visible = _truth(demo_study, "take01", layout.names)
    folder = demo_study / "recordings" / "take01"
    init = [np.where(visible[c, 0][:, None], points[c, 0], np.nan) for c in range(2)]
    from_zero = track_recording(folder / "left.mkv", folder / "right.mkv", init[0], init[1],
                                layout)
    return folder, layout, points, visible, from_zero


def _stack(result):
    return np.stack([result.left_px, result.right_px])


# ------------------------------------------------------------------------------ start_frame

def test_start_frame_agrees_with_tracking_from_zero(take):
    folder, layout, points, visible, from_zero = take
    a = _stack(from_zero)
    labels = [np.where(visible[c, START][:, None], points[c, START], np.nan) for c in range(2)]
    result = track_recording(folder / "left.mkv", folder / "right.mkv", labels[0], labels[1],
                             layout, start_frame=START)
    b = _stack(result)
    assert b.shape == a.shape
    both = np.isfinite(a[..., 0]) & np.isfinite(b[..., 0])
    # Not occluded (valid in both runs): the same positions, backward and forward of START.
    diff = np.linalg.norm(a - b, axis=3)[both]
    assert diff.max() <= 0.05, diff.max()
    assert both[:, :START].sum() > 0.95 * visible[:, :START].sum()
    # Validity differs only where a marker is hidden (or half hidden) in the truth.
    differ = np.isfinite(a[..., 0]) != np.isfinite(b[..., 0])
    assert differ.sum() <= 0.005 * differ.size
    # Against the truth: the accuracy contract of the tracker holds for the merged result.
    err = np.linalg.norm(b - points, axis=3)
    good = np.isfinite(err) & visible
    assert np.sqrt(np.mean(err[good] ** 2)) <= 0.2
    assert np.all(err[np.isfinite(err)] <= 2.0)
    lost = np.stack([result.lost_left, result.lost_right])
    assert np.array_equal(lost, ~np.isfinite(b[..., 0]))


def _disc_clip(tmp_path, n=37):
    rng = np.random.default_rng(SEED)
    base = np.array([[40.0, 40.0], [70.3, 45.6], [100.7, 60.2], [60.4, 80.9]])
    phase = np.linspace(0, 2 * np.pi, n)[:, None, None]
    centres = base + np.concatenate([3.0 * np.sin(phase), 2.0 * np.cos(phase)], axis=2) \
        * np.array([1.0, -0.5, 0.7, 1.2])[None, :, None]
    frames = disc_frames(rng, centres)
    write_frames(tmp_path / "l.mkv", frames)
    write_frames(tmp_path / "r.mkv", frames)
    return frames, centres


def test_backward_pass_equals_forward_tracking_of_the_reversed_video(tmp_path, monkeypatch):
    frames, centres = _disc_clip(tmp_path)
    k = 23
    write_frames(tmp_path / "rev.mkv", frames[k::-1])       # frames k, k-1, ..., 0
    layout = disc_layout()
    monkeypatch.setattr(tracking, "BACKWARD_CHUNK_FRAMES", 5)   # several chunks and seeks
    result = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[k], centres[k],
                             layout, start_frame=k, parallel=False)
    reverse = track_recording(tmp_path / "rev.mkv", tmp_path / "rev.mkv", centres[k],
                              centres[k], layout, parallel=False)
    np.testing.assert_array_equal(result.left_px[:k + 1], reverse.left_px[::-1])
    np.testing.assert_array_equal(result.score_left[:k], reverse.score_left[:0:-1])
    forward = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[0], centres[0],
                              layout, parallel=False)
    err = np.linalg.norm(result.left_px - centres, axis=2)
    assert not result.lost_left.any() and err.max() < 0.25
    assert np.abs(result.left_px - forward.left_px).max() < 0.05


def test_inexact_seek_falls_back_to_reading_from_the_start(tmp_path, monkeypatch):
    frames, centres = _disc_clip(tmp_path)
    k = 30
    layout = disc_layout()
    reference = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[k], centres[k],
                                layout, start_frame=k, parallel=False)
    original = tracking_streams._read_range
    seeks = []

    def off_by_one(capture, path, begin, end, fingerprints, seek):
        if seek:                       # a codec whose seek lands one frame late
            seeks.append(begin)
            capture.set(cv2.CAP_PROP_POS_FRAMES, begin + 1)
            return _read_after_bad_seek(capture, begin, end, fingerprints)
        return original(capture, path, begin, end, fingerprints, seek)

    def _read_after_bad_seek(capture, begin, end, fingerprints):
        for k_frame in range(begin, end + 1):
            ok, frame = capture.read()
            if not ok or tracking_streams._fingerprint(frame) != fingerprints[k_frame]:
                return None
        raise AssertionError("the wrong frames passed the fingerprint check")

    monkeypatch.setattr(tracking_streams, "_read_range", off_by_one)
    monkeypatch.setattr(tracking, "BACKWARD_CHUNK_FRAMES", 8)
    result = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[k], centres[k],
                             layout, start_frame=k, parallel=False)
    assert seeks                                               # the seek was tried, then not
    np.testing.assert_array_equal(result.left_px, reference.left_px)


def test_parallel_and_serial_agree(tmp_path):
    frames, centres = _disc_clip(tmp_path)
    layout = disc_layout()
    fractions = []
    kwargs = dict(start_frame=11)
    a = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[11], centres[11],
                        layout, parallel=True, progress=lambda f, m: fractions.append(f),
                        **kwargs)
    b = track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[11], centres[11],
                        layout, parallel=False, **kwargs)
    for name in ("left_px", "right_px", "score_left", "score_right", "lost_left", "lost_right"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert fractions == sorted(fractions) and all(0 <= f < 1 for f in fractions)


def test_bad_start_frame(tmp_path):
    frames, centres = _disc_clip(tmp_path, n=12)
    layout = disc_layout()
    for bad in (-1, 12, 50):
        with pytest.raises(FacelabError, match="start_frame"):
            track_recording(tmp_path / "l.mkv", tmp_path / "r.mkv", centres[0], centres[0],
                            layout, start_frame=bad)


def test_worker_error_names_the_file(tmp_path):
    """A right video that fails in the worker is reported as a FacelabError naming it."""
    frames, centres = _disc_clip(tmp_path, n=12)
    write_frames(tmp_path / "short.mkv", frames[:7])
    with pytest.raises(FacelabError, match="short.mkv.*same number of frames"):
        track_recording(tmp_path / "l.mkv", tmp_path / "short.mkv", centres[0], centres[0],
                        disc_layout())


# ------------------------------------------------------------------------------ building blocks

def _blob_reference(member, cx, cy, radius, threshold):
    """The per-marker blob centroid with cv2.moments (the implementation _blobs replaced)."""
    h, w = member.shape
    x = y = np.nan
    area = 0.0
    for _ in range(2):
        x0, y0 = max(cx - radius, 0), max(cy - radius, 0)
        x1, y1 = min(cx + radius + 1, w), min(cy + radius + 1, h)
        if x1 <= x0 or y1 <= y0:
            return np.nan, np.nan, 0.0
        _, weights = cv2.threshold(member[y0:y1, x0:x1], threshold, 0.0, cv2.THRESH_TOZERO)
        moments = cv2.moments(weights)
        area = moments["m00"]
        if area <= 1e-6:
            return np.nan, np.nan, 0.0
        x, y = x0 + moments["m10"] / area, y0 + moments["m01"] / area
        if int(round(x)) == cx and int(round(y)) == cy:
            break
        cx, cy = int(round(x)), int(round(y))
    return x, y, area


def test_blobs_match_opencv_moments():
    rng = np.random.default_rng(SEED + 1)
    member = np.clip(rng.normal(0.0, 0.25, (2, 60, 80)), 0, 1).astype(np.float32)
    for c in range(2):                                     # a few bright blobs
        for x, y in rng.uniform(3, 57, (6, 2)):
            member[c] += np.exp(-((np.arange(80)[None] - x) ** 2 + (np.arange(60)[:, None] - y)
                                  ** 2) / 6.0).astype(np.float32)
    k = 200
    cls = rng.integers(0, 2, k)
    cx, cy = rng.integers(-3, 83, k), rng.integers(-3, 63, k)   # some at or past the border
    pad = 13
    stack = np.zeros((2, 60 + 2 * pad, 80 + 2 * pad), np.float32)
    stack[:, pad:-pad, pad:-pad] = member
    x, y, area = camera_tracker.blob_centroids(stack, pad, cls, cx, cy, 6, 0.3)
    for i in range(k):
        ref = _blob_reference(member[cls[i]], int(cx[i]), int(cy[i]), 6, 0.3)
        np.testing.assert_allclose([x[i], y[i], area[i]], ref, rtol=1e-9, atol=1e-9)


def _coverage_reference(bgr, x, y, area, iterations=2):
    """The per-sticker coverage centroid (the loop _coverage_centroids replaced)."""
    h, w = bgr.shape[:2]
    r_blob = float(np.sqrt(max(area, 1.0) / np.pi))
    r_in, r_edge = r_blob + 1.0, r_blob + 2.0
    r_ring0, r_ring1 = r_blob + 2.5, r_blob + 4.5
    half = int(np.ceil(r_ring1)) + 1
    for _ in range(iterations):
        cx, cy = int(round(x)), int(round(y))
        if cx - half < 0 or cy - half < 0 or cx + half >= w or cy + half >= h:
            return np.nan, np.nan
        patch = bgr[cy - half:cy + half + 1, cx - half:cx + half + 1].reshape(-1, 3).astype(float)
        offs = np.arange(-half, half + 1, dtype=float)
        gx = np.tile(offs, 2 * half + 1) + cx
        gy = np.repeat(offs, 2 * half + 1) + cy
        r = np.hypot(gx - x, gy - y)
        ring = (r >= r_ring0) & (r <= r_ring1)
        inner = r < r_edge
        if ring.sum() < 8 or inner.sum() < 3:
            return np.nan, np.nan
        design = np.stack([np.ones_like(gx), gx - x, gy - y], axis=1)
        plane, *_ = np.linalg.lstsq(design[ring], patch[ring], rcond=None)
        off = np.linalg.norm(patch[ring] - design[ring] @ plane, axis=1)
        keep = off <= max(2.5 * float(np.median(off)), 6.0)
        if keep.mean() < 0.8:
            return np.nan, np.nan
        plane, *_ = np.linalg.lstsq(design[ring][keep], patch[ring][keep], rcond=None)
        skin = design @ plane
        diff = patch - skin
        shade = np.clip(skin.sum(axis=1) / max(float(plane[0].sum()), 1.0), 0.5, 2.0)
        dist = np.einsum("ij,ij->i", diff, diff) / shade ** 2
        core = np.flatnonzero(inner)
        core = core[np.argsort(dist[core])[-max(3, int(0.25 * core.size)):]]
        direction = (diff[core] / shade[core, None]).mean(axis=0)
        norm2 = float(direction @ direction)
        if norm2 < 400.0:
            return np.nan, np.nan
        cover = np.clip(diff @ direction / (norm2 * shade), 0.0, 1.0)
        weight = cover * np.clip((r_edge - r) / (r_edge - r_in), 0.0, 1.0)
        total = weight.sum()
        if total <= 1e-6:
            return np.nan, np.nan
        x, y = float(weight @ gx / total), float(weight @ gy / total)
    return x, y


def test_coverage_centroids_match_the_per_sticker_reference():
    rng = np.random.default_rng(SEED + 2)
    centres = np.stack([rng.uniform(-2, 118, 40), rng.uniform(-2, 98, 40)], axis=1)[None]
    image = disc_frames(rng, centres[:, :20], size=(120, 100))[0]
    # Half of them on painted-over skin (low contrast), some off the image: NaN both ways.
    x = np.concatenate([centres[0, :20, 0], centres[0, 20:, 0]]) + rng.normal(0, 0.3, 40)
    y = np.concatenate([centres[0, :20, 1], centres[0, 20:, 1]]) + rng.normal(0, 0.3, 40)
    area = rng.uniform(25, 60, 40)
    bx, by = camera_tracker.coverage_centroids(image, x, y, area)
    ref = np.array([_coverage_reference(image, x[i], y[i], area[i]) for i in range(40)])
    np.testing.assert_array_equal(np.isfinite(bx), np.isfinite(ref[:, 0]))
    assert np.isfinite(bx).sum() >= 8
    np.testing.assert_allclose(bx[np.isfinite(bx)], ref[np.isfinite(bx), 0], atol=1e-8)
    np.testing.assert_allclose(by[np.isfinite(by)], ref[np.isfinite(by), 1], atol=1e-8)


def test_tracking_params_still_checked():
    with pytest.raises(FacelabError, match="area_memory"):
        TrackingParams(area_memory=0).check()


def test_right_camera_worker_unpickles_the_tracking_function_by_reference():
    """The right camera's worker process receives the per-camera tracking function pickled by
    reference, so it must stay a module-level name of pipeline.tracking.stereo_tracker."""
    import pickle  # deferred: only this test pickles

    assert pickle.loads(pickle.dumps(tracking._track_camera)) is tracking._track_camera
    assert tracking._track_camera.__module__ == "pipeline.tracking.stereo_tracker"


# ------------------------------------------------------------------------------ take_tracking

def test_label_frame_and_track_take_from_frame_k(demo_study, take, tmp_path):
    from pipeline.formats.calibration import read_calibration
    from pipeline.formats.recording import read_recording
    from pipeline.formats.trajectories import read_c3d
    from pipeline.tracking.take_tracking import label_first_frame, label_frame, track_take

    folder, layout, points, visible, _ = take
    rec = read_recording(folder)
    calibration = read_calibration(rec.calibration_path)
    labeling = label_frame(rec, calibration, layout, frame=START)
    for c, px in enumerate((labeling.left_px, labeling.right_px)):
        seen = visible[c, START] & np.isfinite(px).all(axis=1)
        assert seen.sum() >= 0.9 * visible[c, START].sum()
        assert np.hypot(*(px[seen] - points[c, START, seen]).T).max() < 1.0
    first = label_first_frame(rec, calibration, layout)
    np.testing.assert_array_equal(first.left_px, label_frame(rec, calibration, layout).left_px)
    with pytest.raises(FacelabError, match="frame"):
        label_frame(rec, calibration, layout, frame=10 ** 6)
    a = track_take(folder, tmp_path / "zero")
    b = track_take(folder, tmp_path / "k", labeling=labeling, start_frame=START)
    assert a.n_frames == b.n_frames
    pa = read_c3d(a.paths["raw"]).positions_mm
    pb = read_c3d(b.paths["raw"]).positions_mm
    both = np.isfinite(pa).all(axis=2) & np.isfinite(pb).all(axis=2)
    assert both.mean() > 0.9
    assert np.nanmax(np.linalg.norm(pa - pb, axis=2)[both]) < 0.5


def _decoded_from_start(path, frames):
    """Frames ``frames`` of a video read one after the other from frame 0 (the reference)."""
    capture, out = cv2.VideoCapture(str(path)), {}
    try:
        for k in range(max(frames) + 1):
            ok, image = capture.read()
            assert ok, f"{path} has no frame {k}"
            if k in frames:
                out[k] = image
    finally:
        capture.release()
    return out


@pytest.mark.parametrize("pyav", [True, False], ids=["pyav", "opencv"])
def test_label_frame_reads_frame_k_exactly(demo_study, take, monkeypatch, pyav):
    import pipeline.core.video_frames as video_frames
    from pipeline.formats.calibration import read_calibration
    from pipeline.formats.recording import read_recording
    from pipeline.tracking.auto_labeling import label_markers
    from pipeline.tracking.detection import detect_candidates
    from pipeline.tracking.take_tracking import frames_at, label_frame

    if not pyav:
        monkeypatch.setattr(video_frames, "pyav_available", lambda: False)
    folder, layout, *_ = take
    rec = read_recording(folder)
    n = rec.n_frames
    wanted = sorted({0, 1, START, n // 2 + 3, n - 1})
    refs = [_decoded_from_start(path, wanted) for path in (rec.left_path, rec.right_path)]
    for k in wanted:
        left, right = frames_at(rec, k)
        np.testing.assert_array_equal(left, refs[0][k], err_msg=f"left frame {k}")
        np.testing.assert_array_equal(right, refs[1][k], err_msg=f"right frame {k}")
    calibration = read_calibration(rec.calibration_path)
    k = n - 1 if pyav else START
    expected = label_markers(detect_candidates(refs[0][k], layout),
                             detect_candidates(refs[1][k], layout), calibration, layout)
    got = label_frame(rec, calibration, layout, frame=k)
    np.testing.assert_array_equal(got.left_px, expected.left_px)
    np.testing.assert_array_equal(got.right_px, expected.right_px)
    np.testing.assert_array_equal(got.confidence, expected.confidence)
    with pytest.raises(FacelabError, match="frame"):
        frames_at(rec, n)
