"""Synchronized recording (pipeline.capture, ``facelab record``) from a played tiny take.

The take is built here: 30 FFV1 frame pairs at 640x480 whose top-left patch encodes the frame
index, a frames.csv with known capture times, and a WAV. References: OpenCV decoding of the
take itself, soundfile, the take's frames.csv, and analytic clock cases.
"""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
import soundfile as sf

from app.cli import main
from pipeline.capture import recorder as recorder_module
from pipeline.capture.recorder import AudioClock, Recorder, VideoPairWriter
from pipeline.capture.sources import SoundDeviceMicrophone, VirtualTake, describe_devices, list_devices
from pipeline.core.errors import FacelabError
from pipeline.core.video_encoding import FFV1_OPENCV, FFV1_SLICED, HUFFYUV, LOSSLESS
from pipeline.demo.rig import true_rig
from pipeline.formats.calibration import write_calibration
from pipeline.formats.recording import read_manifest, read_recording
from resources import resource_path

N_FRAMES, FPS, RATE = 30, 30.0, 16000
#: The FFmpeg decoder that reads each encoding facelab may write.
LOSSLESS_FFMPEG_NAME = {HUFFYUV: "huffyuv", FFV1_OPENCV: "ffv1", FFV1_SLICED: "ffv1"}


def _frame(k: int, side: int) -> np.ndarray:
    """Frame k of a camera: a flat background (cheap to code), a moving box, the index patch."""
    frame = np.full((480, 640, 3), (40 + 60 * side, 90, 160), dtype=np.uint8)
    frame[200:280, 10 + 15 * k:90 + 15 * k] = (255, 255 - 5 * k, 20 * side)
    frame[:16, :16] = 8 * k + 3 * side           # the frame index, readable after lossless coding
    return frame


def _index(frame: np.ndarray, side: int) -> int:
    return int(round((float(frame[:16, :16].mean()) - 3 * side) / 8))


@pytest.fixture
def take(tmp_path: Path, rng: np.random.Generator) -> Path:
    """A tiny recorded take: left/right FFV1 video, frames.csv, a 16 kHz WAV."""
    folder = tmp_path / "take"
    folder.mkdir()
    fourcc = cv2.VideoWriter_fourcc(*"FFV1")
    for side, name in enumerate(("left.mkv", "right.mkv")):
        writer = cv2.VideoWriter(str(folder / name), fourcc, FPS, (640, 480))
        for k in range(N_FRAMES):
            writer.write(_frame(k, side))
        writer.release()
    t_left = 0.04 + np.arange(N_FRAMES) / FPS + rng.uniform(0, 0.002, N_FRAMES)
    times = np.stack([t_left, t_left + 0.004], axis=1)
    (folder / "frames.csv").write_text("frame,t_left,t_right\n" + "".join(
        f"{k},{float(a)!r},{float(b)!r}\n" for k, (a, b) in enumerate(times)),
        encoding="utf-8")
    audio = 0.3 * np.sin(2 * np.pi * 440 * np.arange(int(1.1 * RATE)) / RATE) * rng.uniform(0.5, 1)
    sf.write(str(folder / "audio.wav"), audio.astype(np.float32), RATE, subtype="PCM_16")
    return folder


@pytest.fixture
def study(tmp_path: Path, rng: np.random.Generator) -> Path:
    """Where recordings go: a folder with the rig calibration and marker layout beside them."""
    folder = tmp_path / "study"
    folder.mkdir()
    write_calibration(true_rig(rng), folder / "calibration.yaml")
    shutil.copy(resource_path("markers.toml"), folder / "markers.toml")
    return folder


def _record(take: Path, out: Path, *, realtime=False, fail_after=(None, None), cancel=None,
            progress=None, **options):
    source = VirtualTake(take, realtime=realtime)
    options.setdefault("queue_size", 64)
    recorder = Recorder(out, cameras=source.cameras(fail_after=fail_after),
                        microphone=source.microphone(), calibration="../calibration.yaml",
                        markers="../markers.toml", fps=FPS, **options)
    return recorder, recorder.run(progress=progress, cancel=cancel)


def _source_times(take: Path) -> np.ndarray:
    return np.loadtxt(take / "frames.csv", delimiter=",", skiprows=1)[:, 1:]


def _decoded(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


def test_fast_recording_is_a_valid_recording_equal_to_the_take(take, study):
    _, result = _record(take, study / "rec")
    recording = read_recording(study / "rec")
    assert result.complete and recording.manifest.complete and result.frames_dropped == 0
    assert recording.n_frames == N_FRAMES
    np.testing.assert_allclose(recording.frame_times_s, _source_times(take), atol=1e-9)
    for _side, name in enumerate(("left.mkv", "right.mkv")):
        out, ref = _decoded(study / "rec" / name), _decoded(take / name)
        assert len(out) == len(ref) == N_FRAMES
        assert all(np.array_equal(a, b) for a, b in zip(out, ref))
    recorded, rate = sf.read(str(study / "rec" / "audio.wav"))
    source, _ = sf.read(str(take / "audio.wav"))
    assert rate == RATE and recorded.shape == source.shape
    np.testing.assert_allclose(recorded, source, atol=1.0 / 32768)


def test_recording_is_written_in_the_one_lossless_encoding(take, study):
    _record(take, study / "rec", duration_s=0.2)
    for name in ("left.mkv", "right.mkv"):
        with av.open(str(study / "rec" / name)) as container:
            assert container.streams.video[0].codec_context.name == LOSSLESS_FFMPEG_NAME[LOSSLESS]
    assert sorted(p.name for p in (study / "rec").iterdir()) == [
        "audio.wav", "frames.csv", "left.mkv", "recording.toml", "right.mkv"]   # no temporaries


def test_a_video_missing_frames_makes_the_recording_incomplete(take, study, monkeypatch):
    monkeypatch.setattr("pipeline.core.video_encoding.count_frames", lambda path: 1)
    _, result = _record(take, study / "rec")
    manifest = read_manifest(study / "rec")
    assert not result.complete and not manifest.complete
    assert "writing video failed" in manifest.note and f"holds 1 of the {N_FRAMES}" in manifest.note
    assert len(_decoded(study / "rec" / "left.mkv")) == N_FRAMES      # the frames are kept


def test_realtime_frame_times_match_the_source_within_a_frame(take, study):
    _, result = _record(take, study / "rec", realtime=True)
    recording = read_recording(study / "rec")
    source = _source_times(take)
    assert recording.n_frames >= N_FRAMES - 3         # a late start may skip the first frames
    for side, name in enumerate(("left.mkv", "right.mkv")):
        indices = [_index(f, side) for f in _decoded(study / "rec" / name)]
        assert indices == sorted(set(indices))
        error = recording.frame_times_s[:, side] - source[indices, side]
        assert np.max(np.abs(error)) < 1 / FPS, error
    assert result.audio_duration_s == pytest.approx(1.1, abs=1 / RATE)


def test_side_by_side_camera_splits_halves_with_one_time(take, study):
    source = VirtualTake(take, realtime=False)
    result = Recorder(study / "rec", cameras=(source.side_by_side_camera(),),
                      microphone=source.microphone(), calibration="../calibration.yaml",
                      markers="../markers.toml", queue_size=64).run()
    recording = read_recording(study / "rec")
    assert result.complete and recording.n_frames == N_FRAMES
    np.testing.assert_allclose(recording.frame_times_s, _source_times(take)[:, [0, 0]], atol=1e-9)
    right = _decoded(study / "rec" / "right.mkv")
    assert all(np.array_equal(f, _frame(k, 1)) for k, f in enumerate(right))


def test_camera_lost_midway_keeps_the_frames_so_far(take, study):
    _, result = _record(take, study / "rec", fail_after=(None, 12))
    recording = read_recording(study / "rec")          # still a readable recording
    assert not result.complete and not recording.manifest.complete
    assert "virtual right camera" in recording.manifest.note and "lost" in recording.manifest.note
    assert 0 < recording.n_frames <= 12
    np.testing.assert_allclose(recording.frame_times_s, _source_times(take)[:recording.n_frames],
                               atol=1e-9)


class SlowWriter(VideoPairWriter):
    def write(self, left, right):
        time.sleep(0.03)
        super().write(left, right)


def test_dropped_frames_counted_when_the_encoder_is_slow(take, study):
    _, result = _record(take, study / "rec", queue_size=2, video_writer=SlowWriter)
    recording = read_recording(study / "rec")
    assert result.frames_dropped > 0
    assert recording.n_frames + result.frames_dropped == N_FRAMES
    assert f"{result.frames_dropped} frame pairs dropped" in recording.manifest.note
    source = _source_times(take)
    indices = [_index(f, 0) for f in _decoded(study / "rec" / "left.mkv")]
    np.testing.assert_allclose(recording.frame_times_s, source[indices], atol=1e-9)


def test_cancel_keeps_what_was_written_and_manifest_is_honest_meanwhile(take, study):
    seen = []

    def progress(fraction, message):
        if not seen:
            seen.append(read_manifest(study / "rec"))

    def cancel():
        return recorder_ref[0].status().frames_written >= 8

    recorder_ref = []
    source = VirtualTake(take, realtime=True)
    recorder = Recorder(study / "rec", cameras=source.cameras(), microphone=source.microphone(),
                        calibration="../calibration.yaml", markers="../markers.toml")
    recorder_ref.append(recorder)
    recorder.run(progress=progress, cancel=cancel)
    assert not seen[0].complete and seen[0].note == recorder_module.IN_PROGRESS_NOTE
    recording = read_recording(study / "rec")
    assert not recording.manifest.complete and recording.manifest.note == "cancelled"
    assert 8 <= recording.n_frames < N_FRAMES
    assert recording.duration_s < 1.1
    assert recording.duration_s > recording.frame_times_s[-1, 1] - 0.1
    assert not recorder.status().running


def test_duration_limits_audio_and_frames(take, study):
    _, result = _record(take, study / "rec", duration_s=0.5)
    recording = read_recording(study / "rec")
    assert result.complete and recording.n_audio_samples == int(0.5 * RATE)
    source = _source_times(take)
    expected = int(np.sum(source.max(axis=1) < 0.5))
    assert recording.n_frames == expected
    np.testing.assert_allclose(recording.frame_times_s, source[:expected], atol=1e-9)


def test_disk_full_stops_incomplete_and_keeps_audio(take, study):
    _, result = _record(take, study / "rec", realtime=True, min_free_bytes=1 << 62)
    manifest = read_manifest(study / "rec")
    assert not result.complete and not manifest.complete and "disk full" in manifest.note
    assert sf.info(str(study / "rec" / "audio.wav")).frames == round(result.audio_duration_s * RATE)


def test_audio_clock_with_latency_and_jitter(rng):
    rate, block, latency = 48000, 480, 0.012
    clock = AudioClock(rate)
    assert clock.audio_time(5.0) is None
    origin = 100.0                                   # host time of audio sample 0
    for i in range(1, 400):
        arrival = origin + i * block / rate + latency + rng.uniform(0.0, 0.004)
        clock.add_block(block, arrival, latency)
    for t in (0.0, 2.5, 3.99):
        assert clock.audio_time(origin + t) == pytest.approx(t, abs=5e-4)


def test_refuses_a_folder_that_is_not_empty(take, study):
    (study / "rec").mkdir()
    (study / "rec" / "keep.txt").write_text("x")
    with pytest.raises(FacelabError, match="not empty"):
        _record(take, study / "rec")
    assert sorted(p.name for p in (study / "rec").iterdir()) == ["keep.txt"]


def _no_devices(monkeypatch):
    import sounddevice

    class NoCamera:
        def __init__(self, *args):
            pass

        def isOpened(self):  # noqa: N802 (OpenCV API name)
            return False

        def release(self):
            pass

    monkeypatch.setattr(sounddevice, "query_devices", lambda *a, **k: sounddevice.DeviceList())
    monkeypatch.setattr(cv2, "VideoCapture", NoCamera)


def test_no_sound_device_is_a_clear_error_and_leaves_nothing(monkeypatch, tmp_path, capsys):
    _no_devices(monkeypatch)
    with pytest.raises(FacelabError, match="no audio input device"):
        SoundDeviceMicrophone().start(lambda block: None)
    assert main(["record", "--out", str(tmp_path / "rec"), "--duration", "1"]) == 2
    assert "no audio input device" in capsys.readouterr().err
    assert not (tmp_path / "rec").exists()


def test_list_devices_on_a_machine_without_devices(monkeypatch, capsys):
    _no_devices(monkeypatch)
    devices = list_devices()
    assert devices.cameras == () and devices.audio_inputs == ()
    assert main(["record", "--list-devices"]) == 0
    out = capsys.readouterr().out
    assert out.strip() == describe_devices(devices)
    assert out.count("none found") == 2 and "Cameras" in out and "Audio inputs" in out


def test_cli_records_a_virtual_take(take, study, capsys):
    out = study / "takes" / "rec"
    argv = ["record", "--virtual", str(take), "--fast", "--out", str(out), "--speaker", "spk07",
            "--calibration", str(study / "calibration.yaml"), "--markers",
            str(study / "markers.toml"), "--text", "Merhaba dünya"]
    assert main(argv) == 0
    assert "complete" in capsys.readouterr().out
    recording = read_recording(out)
    assert recording.manifest.calibration == "../../calibration.yaml"
    assert recording.manifest.speaker == "spk07" and recording.manifest.text == "Merhaba dünya"
    assert recording.n_frames + 0 <= N_FRAMES and recording.n_frames > 0
    assert main(argv) == 2                          # the folder is taken now
