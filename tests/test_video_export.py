"""Video export of :mod:`pipeline.video_export` and ``facelab export-video``.

References: the MP4 is opened by OpenCV (cv2.VideoCapture: frame count, size) and its streams are
listed by the ffmpeg binary of imageio-ffmpeg (``ffmpeg -i``); the rasteriser is checked against
the face's own projected bounding box.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.errors import FacelabError
from pipeline.face_model import load_mike
from pipeline.fapu import N_FAPS, FapSequence
from pipeline.video_export import (FaceAnimation, export_video, ffmpeg_exe, render_frame,
                                   render_view)

RATE = 22050


def open_jaw_animation(seconds: float = 1.0, fps: float = 25.0) -> FaceAnimation:
    n = int(seconds * fps) + 1
    values = np.zeros((n, N_FAPS))
    values[:, 2] = 300 * (1 - np.cos(2 * np.pi * np.arange(n) / fps))
    mask = np.zeros(N_FAPS, bool)
    mask[2] = True
    t = np.arange(int(seconds * RATE)) / RATE
    return FaceAnimation({"synthesized": FapSequence(fps, values, mask)},
                         0.3 * np.sin(2 * np.pi * 220 * t), RATE, "jaw")


def streams(path: Path) -> str:
    out = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True,
                         text=True)
    return out.stderr


@pytest.mark.parametrize("view, tiles", [("front", 1), ("side-by-side", 2)])
def test_exported_mp4_has_its_frames_and_an_audio_stream(tmp_path, view, tiles):
    animation = open_jaw_animation()
    out = export_video(animation, tmp_path / "jaw.mp4", view=view, size=(160, 128))
    capture = cv2.VideoCapture(str(out))
    assert capture.isOpened()
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 26
    assert int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)) == 160 * tiles
    assert int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)) == 128
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame.astype(float))
    capture.release()
    assert len(frames) == 26
    # the jaw moves: the frame of widest opening (t = 0.5 s) differs from the first
    assert np.abs(frames[12] - frames[0]).mean() > 1.0
    info = streams(out)
    assert re.search(r"Stream #0:\d.*Video: h264", info)
    assert re.search(r"Stream #0:\d.*Audio: aac.*22050 Hz", info)
    assert not list(tmp_path.glob("*.tmp*"))


def test_render_covers_the_projected_face():
    face = load_mike()
    image = render_frame(face.vertices_mm, face, view="front", size=(200, 200))
    lit = np.argwhere(np.abs(image.astype(int) - 40).sum(axis=2) > 30)
    v = face.vertices_mm
    span = max(np.ptp(v[:, 0]), np.ptp(v[:, 1])) * 1.1
    width_px = np.ptp(v[:, 0]) / span * 200
    height_px = np.ptp(v[:, 1]) / span * 200
    assert abs(np.ptp(lit[:, 1]) - width_px) < 4
    assert abs(np.ptp(lit[:, 0]) - height_px) < 4
    profile = render_frame(v, face, view="profile", size=(200, 200))
    lit = np.argwhere(np.abs(profile.astype(int) - 40).sum(axis=2) > 30)
    assert abs(np.ptp(lit[:, 1]) - np.ptp(v[:, 2]) / span * 200) < 4


def test_bad_view_and_odd_size_are_refused(tmp_path):
    face = load_mike()
    with pytest.raises(FacelabError, match="view"):
        render_view({"a": face.vertices_mm}, face, view="top")
    with pytest.raises(FacelabError, match="even"):
        export_video(open_jaw_animation(), tmp_path / "x.mp4", size=(161, 128))


def test_cli_exports_a_fap_result_with_its_audio(tmp_path):
    import soundfile

    from app.cli import main
    from pipeline.formats.fap import write_fap
    animation = open_jaw_animation()
    write_fap(animation.tracks["synthesized"], tmp_path / "jaw.fap")
    soundfile.write(str(tmp_path / "jaw.wav"), animation.samples, RATE)
    out = tmp_path / "jaw.mp4"
    assert main(["export-video", str(tmp_path / "jaw.fap"), "--out", str(out), "--size", "96",
                 "--view", "profile"]) == 0
    capture = cv2.VideoCapture(str(out))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 26
    assert int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)) == 96
    assert "Audio: aac" in streams(out)
