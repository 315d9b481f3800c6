"""The lossless video writer: exact round trips through OpenCV and PyAV, counts, failures."""
from __future__ import annotations

import os
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.core.video_encoding import (
    FFV1_SLICED,
    HUFFYUV,
    LOSSLESS,
    LosslessVideoWriter,
    VideoCodec,
    count_frames,
    write_video,
)
from pipeline.core.video_frames import FrameStream, VideoFrames

N_FRAMES = 12


@pytest.fixture
def frames(rng: np.random.Generator) -> list[np.ndarray]:
    """Camera-like frames: a smooth scene, per-channel sensor noise, saturated corners."""
    y, x = np.mgrid[0:96, 0:128]
    out = []
    for k in range(N_FRAMES):
        scene = np.stack([60 + x + k, 90 + y, 200 - x // 2], axis=-1).astype(float)
        noisy = scene + rng.normal(0, 2.0, scene.shape)
        noisy[:4, :4] = 255
        noisy[-4:, -4:] = 0
        out.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    return out


def _opencv_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        out.append(frame)
    capture.release()
    return out


def _pyav_frames(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="bgr24") for f in container.decode(video=0)]


@pytest.mark.parametrize("codec", [HUFFYUV, FFV1_SLICED], ids=lambda c: c.label)
def test_round_trip_is_exact_through_opencv_and_pyav(tmp_path, frames, codec):
    path = tmp_path / "left.mkv"
    assert write_video(path, frames, fps=30.0, codec=codec) == N_FRAMES
    assert count_frames(path) == N_FRAMES
    for decoded in (_opencv_frames(path), _pyav_frames(path)):
        assert len(decoded) == N_FRAMES
        for original, back in zip(frames, decoded):
            np.testing.assert_array_equal(back, original)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["left.mkv"]   # no temporary left


def test_the_chosen_encoding_is_one_that_is_measured_exact():
    assert LOSSLESS in (HUFFYUV, FFV1_SLICED)


def test_threaded_sequential_and_random_reading_give_the_same_pixels(tmp_path, frames):
    path = tmp_path / "v.mkv"
    write_video(path, frames, fps=30.0, codec=FFV1_SLICED)
    for backend in ("pyav", "opencv"):
        stream = FrameStream(path, threads=0, backend=backend)
        decoded = []
        while (frame := stream.read()) is not None:
            decoded.append(frame)
        assert stream.read() is None                                   # stays at the end
        stream.seek(7)
        np.testing.assert_array_equal(stream.read(), frames[7])
        np.testing.assert_array_equal(stream.read(), frames[8])
        stream.restart()
        assert stream.skip() and stream.skip()
        np.testing.assert_array_equal(stream.read(), frames[2])
        stream.close()
        assert len(decoded) == N_FRAMES
        for original, back in zip(frames, decoded):
            np.testing.assert_array_equal(back, original)
    video = VideoFrames(path)
    np.testing.assert_array_equal(video.read(5), frames[5])
    video.close()


def test_atomic_writer_leaves_nothing_until_closed(tmp_path, frames):
    path = tmp_path / "left.mkv"
    writer = LosslessVideoWriter(path, fps=30.0)
    writer.write(frames[0])
    assert not path.exists()
    writer.abort()
    assert list(tmp_path.iterdir()) == []
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), LosslessVideoWriter(path, fps=30.0) as failing:
        failing.write(frames[0])
        raise RuntimeError("the renderer failed")
    assert path.read_bytes() == b"old"                   # left as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == ["left.mkv"]


def test_streaming_writer_keeps_its_frames_under_the_final_name(tmp_path, frames):
    path = tmp_path / "left.mkv"
    writer = LosslessVideoWriter(path, fps=30.0, atomic=False)
    for frame in frames[:5]:
        writer.write(frame)
    assert path.exists()
    assert writer.close() == 5
    assert count_frames(path) == 5


def test_wrong_frame_size_is_a_clear_error(tmp_path, frames):
    path = tmp_path / "left.mkv"
    with pytest.raises(FacelabError, match=r"frame 1 is 64×96; the video is 128×96") as caught, \
            LosslessVideoWriter(path, fps=30.0) as writer:
        writer.write(frames[0])
        writer.write(frames[1][:, :64])
    assert caught.value.path == str(path)
    assert not path.exists()
    with pytest.raises(FacelabError, match=r"expected \(H, W, 3\) uint8 BGR"), \
            LosslessVideoWriter(path, fps=30.0) as writer:
        writer.write(frames[0].astype(np.float32))


def test_unwritable_folder_is_a_clear_error(tmp_path, frames):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the folder should be")
    with pytest.raises(FacelabError, match="cannot be written") as caught:
        write_video(blocker / "left.mkv", frames, fps=30.0)
    assert caught.value.path == str(blocker / "left.mkv")
    with pytest.raises(FacelabError, match="cannot be written") as caught:
        write_video(blocker / "left.mkv", frames, fps=30.0, codec=FFV1_SLICED)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_a_clear_error(tmp_path, frames):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(FacelabError, match="cannot be written"):
            write_video(folder / "left.mkv", frames, fps=30.0)
    finally:
        folder.chmod(0o755)


def test_a_file_missing_frames_is_refused_and_removed(tmp_path, frames, monkeypatch):
    monkeypatch.setattr("pipeline.core.video_encoding.count_frames", lambda path: N_FRAMES - 1)
    path = tmp_path / "left.mkv"
    with pytest.raises(FacelabError, match=f"holds {N_FRAMES - 1} of the {N_FRAMES} frames"):
        write_video(path, frames, fps=30.0)
    assert list(tmp_path.iterdir()) == []


def test_no_frames_and_bad_settings_are_refused(tmp_path):
    with pytest.raises(FacelabError, match="no frame was written"):
        write_video(tmp_path / "empty.mkv", [], fps=30.0)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FacelabError, match="positive frame rate"):
        LosslessVideoWriter(tmp_path / "x.mkv", fps=0)
    with pytest.raises(FacelabError, match="library"):
        VideoCodec("x", library="gstreamer", codec="HFYU")
    with pytest.raises(FacelabError, match="four-character"):
        VideoCodec("x", library="opencv", codec="huffyuv")


def test_unknown_or_audio_pyav_encoder_is_a_clear_error(tmp_path, frames):
    for name, message in (("pcm_s16le", "not a video encoder"), ("no-such-codec", "no-such-codec")):
        codec = VideoCodec(name, library="pyav", codec=name)
        with pytest.raises(FacelabError, match=f"cannot be written as {name}.*{message}"):
            write_video(tmp_path / "x.mkv", frames, fps=30.0, codec=codec)
        assert list(tmp_path.iterdir()) == []


def test_count_frames_of_junk_is_a_clear_error(tmp_path):
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"not a video at all" * 10)
    with pytest.raises(FacelabError, match="cannot be read as a video") as caught:
        count_frames(junk)
    assert caught.value.path == str(junk)
