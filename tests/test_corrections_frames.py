"""Exact random access to video frames (pipeline.core.video_frames), against OpenCV's sequential decode."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.core.video_frames import StereoFrames, VideoFrames, pyav_available

N_FRAMES = 40
BACKENDS = ["opencv"] + (["pyav"] if pyav_available() else [])


def _write(path, fourcc: str, seed: int) -> None:
    """A small noisy colour video whose every frame differs (so a wrong frame shows)."""
    rng = np.random.default_rng(seed)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (64, 48))
    assert writer.isOpened(), f"no {fourcc} writer"
    for _ in range(N_FRAMES):
        writer.write(rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
    writer.release()


def _sequential(path) -> list[np.ndarray]:
    """The reference: every frame, decoded by OpenCV from the start without seeking."""
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        frames.append(image)
    capture.release()
    return frames


@pytest.fixture(scope="module", params=[("FFV1", "mkv"), ("HFYU", "avi"), ("HFYU", "mkv")],
                ids=["ffv1-mkv", "huffyuv-avi", "huffyuv-mkv"])
def video(request, tmp_path_factory):
    fourcc, ext = request.param
    folder = tmp_path_factory.mktemp(f"{fourcc}{ext}")
    paths = [folder / f"left.{ext}", folder / f"right.{ext}"]
    for seed, path in enumerate(paths):
        _write(path, fourcc, seed)
    reference = [_sequential(p) for p in paths]
    assert all(len(r) == N_FRAMES for r in reference)
    return paths, reference


@pytest.mark.parametrize("backend", BACKENDS)
def test_any_order_gives_the_sequential_frames(video, backend):
    (path, _), (reference, _) = video
    rng = np.random.default_rng(4)
    order = list(rng.permutation(N_FRAMES)) + [5, 6, 7, 9, 8, 0, N_FRAMES - 1, N_FRAMES - 2, 3]
    frames = VideoFrames(path, backend=backend)
    try:
        assert frames.backend == backend
        for k in order:
            np.testing.assert_array_equal(frames.read(int(k)), reference[k], err_msg=f"frame {k}")
    finally:
        frames.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_frames_outside_the_video_are_refused(video, backend):
    (path, _), _ = video
    frames = VideoFrames(path, backend=backend)
    try:
        with pytest.raises(FacelabError, match=f"no frame {N_FRAMES}"):
            frames.read(N_FRAMES)
        with pytest.raises(FacelabError, match="count from 0"):
            frames.read(-1)
        assert frames.read(1).shape == (48, 64, 3)        # still usable after a refusal
    finally:
        frames.close()


def test_bad_paths_and_backends_are_refused(tmp_path):
    with pytest.raises(FacelabError, match="not found"):
        VideoFrames(tmp_path / "missing.mkv")
    (tmp_path / "junk.mkv").write_bytes(b"not a video" * 100)
    with pytest.raises(FacelabError, match="junk.mkv"):
        VideoFrames(tmp_path / "junk.mkv")
    with pytest.raises(FacelabError, match="'gstreamer'"):
        VideoFrames(tmp_path / "junk.mkv", backend="gstreamer")


@pytest.mark.parametrize("backend", BACKENDS)
def test_stereo_frames_cache_and_prefetch(video, backend):
    paths, reference = video
    frames = StereoFrames(*paths, n_frames=N_FRAMES, cache_size=10, prefetch_frames=3,
                          backend=backend)
    try:
        left, right = frames.get(20)
        np.testing.assert_array_equal(left, reference[0][20])
        np.testing.assert_array_equal(right, reference[1][20])
        assert frames.get(20)[0] is left                   # a hit is the cached array
        assert not frames.is_cached(21)
        frames.prefetch(20)
        frames.wait_prefetched()
        assert [f for f in range(N_FRAMES) if frames.is_cached(f)] == list(range(17, 24))
        for f in range(17, 24):                            # prefetched pixels are exact too
            np.testing.assert_array_equal(frames.get(f)[1], reference[1][f])
        frames.prefetch(N_FRAMES - 1)                      # stops at the end of the take
        frames.wait_prefetched()
        assert frames.is_cached(N_FRAMES - 4) and len(frames.cache) <= 10
        frames.clear()
        assert not any(frames.is_cached(f) for f in range(N_FRAMES))
    finally:
        frames.close()
        frames.close()                                     # idempotent
    with pytest.raises(FacelabError, match="closed"):
        frames.get(0)


def test_cache_must_hold_the_prefetched_frames(video):
    paths, _ = video
    with pytest.raises(FacelabError, match="cache_size"):
        StereoFrames(*paths, cache_size=4, prefetch_frames=3)


@pytest.mark.skipif(not pyav_available(), reason="PyAV is not installed")
def test_pyav_and_opencv_agree_on_the_demo_take(demo_study):
    from pipeline.formats.recording import read_recording

    recording = read_recording(demo_study / "recordings" / "take01")
    fast = VideoFrames(recording.left_path, backend="pyav")
    slow = VideoFrames(recording.left_path, backend="opencv")
    try:
        for k in np.random.default_rng(7).integers(0, recording.n_frames, 6):
            np.testing.assert_array_equal(fast.read(int(k)), slow.read(int(k)))
    finally:
        fast.close()
        slow.close()
