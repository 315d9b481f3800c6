"""Video export of :mod:`pipeline.mpeg4.video_export` and ``facelab export-video``.

References: the MP4 is opened by OpenCV (cv2.VideoCapture: frame count, size) and its streams are
listed by the ffmpeg binary of imageio-ffmpeg (``ffmpeg -i``); the rasteriser is checked against
the face's own projected bounding box and against a second rasterisation of its silhouette (all
triangles, cv2.fillPoly); interpolation between frames against
scipy.interpolate.interp1d; the colours against the face's region vertex lists.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.core.errors import CancelledError, FacelabError
from pipeline.formats.faps import N_FAPS, FapSequence
from pipeline.mpeg4.face_model import REGION_RGB, SKIN_RGB, load_mike, triangle_colors_rgb
from pipeline.mpeg4.video_export import (
    FaceAnimation,
    export_video,
    ffmpeg_exe,
    frames_between,
    render_frame,
    render_view,
)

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


def test_silhouette_matches_a_second_rasterisation():
    face = load_mike()
    v, tri = face.vertices_mm, np.asarray(face.triangles)
    image = render_frame(v, face, view="front", size=(240, 240))
    lit = (image != 40).any(axis=2)
    span = max(np.ptp(v[:, 0]), np.ptp(v[:, 1])) * 1.1
    centre = (v.max(0) + v.min(0)) / 2
    k = 240 / span
    xy = np.stack([(v[:, 0] - centre[0]) * k + 120, -(v[:, 1] - centre[1]) * k + 120], 1)
    reference = np.zeros((240, 240), np.uint8)
    for corners in np.round(xy[tri] * 16).astype(np.int32):   # one call each: no even-odd
        cv2.fillPoly(reference, [corners], 1, shift=4)
    kernel = np.ones((3, 3), np.uint8)
    inside = cv2.erode(reference, kernel).astype(bool)
    near = cv2.dilate(reference, kernel).astype(bool)
    # the same silhouette up to the one pixel ring that anti-aliasing blends
    assert lit[inside].all() and not lit[~near].any()
    assert (lit & reference.astype(bool)).sum() / (lit | reference.astype(bool)).sum() > 0.95


def test_lips_eyes_and_skin_have_their_colours_in_the_frame():
    face = load_mike()
    colors = triangle_colors_rgb(face)
    tri = np.asarray(face.triangles)
    lips = np.isin(tri, face.regions["upper_lip"]).all(axis=1)
    assert lips.sum() > 10 and (colors[lips] == REGION_RGB["upper_lip"]).all()
    iris = np.isin(tri, face.regions["left_iris"]).any(axis=1)
    assert iris.sum() >= 3 and (colors[iris] == REGION_RGB["left_iris"]).all()
    assert (colors[~np.isin(tri, np.concatenate(list(face.regions.values()))).any(axis=1)]
            == SKIN_RGB).all()
    # in the rendered frame: the lip feature points' pixels are reddish, the pupil's bluish
    image = render_frame(face.vertices_mm, face, view="front", size=(400, 400)).astype(int)
    v = face.vertices_mm
    span = max(np.ptp(v[:, 0]), np.ptp(v[:, 1])) * 1.1
    centre = (v.max(0) + v.min(0)) / 2

    def pixel(point_mm):
        x = (point_mm[0] - centre[0]) * 400 / span + 200
        y = -(point_mm[1] - centre[1]) * 400 / span + 200
        return image[int(y), int(x)]                   # BGR

    upper = (v[face.feature_points["8.1"]] + v[face.feature_points["2.2"]]) / 2
    b, g, r = pixel(upper)
    assert r > g + 40 and r > b + 40
    b, g, r = pixel(v[face.feature_points["3.5"]])
    assert b > r


def test_interpolated_frames_match_scipy():
    from scipy.interpolate import interp1d
    rng = np.random.default_rng(3)
    frames = rng.normal(size=(9, 5, 3))
    fps = 25.0
    reference = interp1d(np.arange(9) / fps, frames, axis=0)
    out = np.empty((5, 3))
    for t in rng.uniform(0, 8 / fps, 20):
        np.testing.assert_allclose(frames_between(frames, fps, t), reference(t), atol=1e-12)
        assert frames_between(frames, fps, t, out=out) is out
    np.testing.assert_array_equal(frames_between(frames, fps, 3 / fps), frames[3])
    np.testing.assert_array_equal(frames_between(frames, fps, -1.0), frames[0])
    np.testing.assert_array_equal(frames_between(frames, fps, 99.0), frames[-1])
    np.testing.assert_array_equal(frames_between(frames[:1], fps, 0.5), frames[0])


def test_cancelled_export_leaves_no_file(tmp_path):
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 5

    with pytest.raises(CancelledError):
        export_video(open_jaw_animation(), tmp_path / "x.mp4", size=(96, 96), cancel=cancel)
    assert list(tmp_path.iterdir()) == []


def test_encoder_failure_is_a_facelab_error(tmp_path, monkeypatch):
    import pipeline.mpeg4.video_export as video_export
    monkeypatch.setattr(video_export, "X264_PARAMS", ("-preset", "no-such-preset"))
    with pytest.raises(FacelabError, match="ffmpeg"):
        export_video(open_jaw_animation(), tmp_path / "x.mp4", size=(96, 96))
    assert list(tmp_path.iterdir()) == []
