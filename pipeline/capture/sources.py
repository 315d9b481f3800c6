"""Capture sources: cameras and microphones behind one small protocol each.

Consumes device indices (OpenCV cameras, sounddevice input devices) or a recorded take (a
recording folder with ``left.mkv``, ``right.mkv``, ``audio.wav`` and ``frames.csv``, FORMATS.md
§3); produces camera frames and audio blocks stamped on one host clock, for the recorder
(:mod:`pipeline.capture.recorder`) and for a GUI's live preview.

Protocols
---------
``CameraSource``: ``open()``, ``read() -> (ok, frame_bgr, t_capture_s)``, ``close()``, and the
attributes ``name`` and ``ended`` (True when ``read`` failed because a played take ran out,
not because the camera was lost). ``t_capture_s`` is on the source's host clock (seconds).

``AudioSource``: ``start(on_block)`` calls ``on_block(AudioBlock)`` from its own thread for
every block captured, until ``stop()``; attributes ``sample_rate_hz``, ``name``, ``ended`` and
``error`` ("" while all is well). ``AudioBlock.t_host_s`` is on the same host clock as the
cameras' capture times.

Real devices use ``time.monotonic()`` as the host clock. A :class:`VirtualTake` plays a recorded
take through the same protocol, at real-time pace (``realtime=True``) or as fast as possible, in
which case its host clock is simulated: the capture times are then exact (the take's own).
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import soundfile

from pipeline.core.audio import check_audio_header
from pipeline.core.errors import FacelabError
from pipeline.formats.recording import AUDIO_NAME, VIDEO_NAMES, read_frames_csv

FrameRead = tuple[bool, "np.ndarray | None", float]


@dataclass(frozen=True)
class AudioBlock:
    """A block of mono audio as it arrived from the input.

    Attributes
    ----------
    samples : (n,) float32, full scale ±1.
    t_host_s : host-clock time at which the block arrived, seconds.
    latency_s : input latency: the block's last sample was captured ``latency_s`` before
        ``t_host_s`` (as sounddevice reports it; 0 for a played take).
    """
    samples: np.ndarray
    t_host_s: float
    latency_s: float = 0.0


class CameraSource(Protocol):
    name: str
    ended: bool

    def open(self) -> None: ...
    def read(self) -> FrameRead: ...
    def close(self) -> None: ...


class AudioSource(Protocol):
    name: str
    sample_rate_hz: int
    ended: bool
    error: str

    def start(self, on_block: Callable[[AudioBlock], None]) -> None: ...
    def stop(self) -> None: ...


# ------------------------------------------------------------------------------ real devices

class OpenCVCamera:
    """A camera OpenCV opens by index (a USB camera, or one side-by-side stereo camera).

    Parameters
    ----------
    index : OpenCV device index (0–9 usually).
    width, height : requested frame size, pixels (a side-by-side camera delivers 2×width).
    fps : requested frame rate, Hz.
    """

    def __init__(self, index: int, *, width: int = 640, height: int = 480, fps: float = 30.0) -> None:
        self.index, self.width, self.height, self.fps = int(index), int(width), int(height), float(fps)
        self.name = f"camera {self.index}"
        self.ended = False
        self._capture: cv2.VideoCapture | None = None

    def open(self) -> None:

        capture = cv2.VideoCapture(self.index)
        if not capture.isOpened():
            raise FacelabError(f"camera {self.index} cannot be opened by OpenCV "
                               f"(see `facelab record --list-devices`)", field="camera")
        # cv2's stubs lack VideoWriter_fourcc
        capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))  # type: ignore[attr-defined]
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        capture.set(cv2.CAP_PROP_FPS, self.fps)
        self._capture = capture

    def read(self) -> FrameRead:
        if self._capture is None:
            return False, None, time.monotonic()
        ok, frame = self._capture.read()
        return bool(ok), (frame if ok else None), time.monotonic()

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


def _sounddevice():
    """Import sounddevice, turning a missing PortAudio into a clear FacelabError."""
    try:
        import sounddevice  # deferred: optional, needs the PortAudio library
    except OSError as exc:  # PortAudio library not found
        raise FacelabError(f"audio capture is unavailable: {exc} (install libportaudio2)",
                           field="audio") from None
    return sounddevice


class SoundDeviceMicrophone:
    """A sounddevice input device, mono, delivering blocks from PortAudio's callback thread.

    Parameters
    ----------
    device : sounddevice device index or name; None: the default input device.
    sample_rate_hz : capture rate, Hz.
    block_size : frames per block (small blocks give a finer audio clock).
    """

    def __init__(self, device: int | str | None = None, *, sample_rate_hz: int = 48000,
                 block_size: int = 480) -> None:
        self.device, self.sample_rate_hz, self.block_size = device, int(sample_rate_hz), int(block_size)
        self.name = f"audio input {device!r}" if device is not None else "default audio input"
        self.ended, self.error = False, ""
        self.overflows = 0
        self._stream: Any = None    # a sounddevice.InputStream while started (sounddevice: no stubs)

    def _check_device(self, sd) -> None:
        inputs = [d for d in sd.query_devices() if d["max_input_channels"] > 0]
        if not inputs:
            raise FacelabError("no audio input device found (sounddevice lists none); connect a "
                               "microphone or record from a take with --virtual", field="audio")
        try:
            sd.check_input_settings(device=self.device, channels=1, samplerate=self.sample_rate_hz)
        except (ValueError, sd.PortAudioError) as exc:
            raise FacelabError(f"audio input {self.device!r} cannot record mono at "
                               f"{self.sample_rate_hz} Hz: {exc}", field="audio") from None

    def start(self, on_block: Callable[[AudioBlock], None]) -> None:
        sd = _sounddevice()
        self._check_device(sd)

        def callback(indata, frames, time_info, status) -> None:
            if status.input_overflow:
                self.overflows += 1
            latency = self._stream.latency if self._stream is not None else 0.0
            on_block(AudioBlock(indata[:, 0].astype(np.float32), time.monotonic(), float(latency)))

        def finished() -> None:
            if self._stream is not None and not self._stopping:
                self.error = f"{self.name} stopped delivering audio"

        self._stopping = False
        try:
            self._stream = sd.InputStream(device=self.device, channels=1, dtype="float32",
                                          samplerate=self.sample_rate_hz, blocksize=self.block_size,
                                          latency="low", callback=callback, finished_callback=finished)
            self._stream.start()
        except sd.PortAudioError as exc:
            raise FacelabError(f"{self.name} cannot be opened: {exc}", field="audio") from None

    def stop(self) -> None:
        self._stopping = True
        if self._stream is not None:
            self._stream.stop()
            self._stream.close()
            self._stream = None


# ------------------------------------------------------------------------------ device lists

@dataclass(frozen=True)
class DeviceList:
    """What ``--list-devices`` found: ``cameras`` as (index, width, height) and ``audio_inputs``
    as (index, name, input channels, default rate Hz)."""
    cameras: tuple[tuple[int, int, int], ...]
    audio_inputs: tuple[tuple[int, str, int, float], ...]
    audio_problem: str = ""


def list_devices(*, max_camera_index: int = 9) -> DeviceList:
    """Probe the cameras OpenCV opens at indices 0…``max_camera_index`` and sounddevice's inputs."""

    cameras = []
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        for index in range(max_camera_index + 1):
            capture = cv2.VideoCapture(index)
            if capture.isOpened():
                cameras.append((index, int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                                int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))))
            capture.release()
    finally:
        cv2.utils.logging.setLogLevel(level)
    inputs, problem = [], ""
    try:
        sd = _sounddevice()
        inputs = [(i, str(d["name"]), int(d["max_input_channels"]), float(d["default_samplerate"]))
                  for i, d in enumerate(sd.query_devices()) if d["max_input_channels"] > 0]
    except FacelabError as exc:
        problem = exc.message
    return DeviceList(tuple(cameras), tuple(inputs), problem)


def describe_devices(devices: DeviceList) -> str:
    """The text ``facelab record --list-devices`` prints."""
    lines = ["Cameras (OpenCV indices 0-9):"]
    lines += [f"  {i}: {w}x{h}" for i, w, h in devices.cameras] or ["  none found"]
    lines.append("Audio inputs (sounddevice):")
    lines += [f"  {i}: {name} ({ch} ch, {rate:g} Hz)" for i, name, ch, rate in devices.audio_inputs]
    if not devices.audio_inputs:
        lines.append(f"  none found{': ' + devices.audio_problem if devices.audio_problem else ''}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ virtual take

class _TakeClock:
    """The host clock a played take shares between its cameras and microphone.

    Real time: ``time.monotonic()``, with audio sample 0 at the first ``start()``. As fast as
    possible: a simulated clock on which audio sample 0 is at ``origin_s``.
    """

    def __init__(self, realtime: bool, origin_s: float = 1000.0) -> None:
        self.realtime = realtime
        self._origin = None if realtime else origin_s
        self._lock = threading.Lock()

    def origin(self) -> float:
        with self._lock:
            if self._origin is None:
                self._origin = time.monotonic()
            return self._origin

    def wait_until(self, t_host_s: float) -> float:
        """Sleep until ``t_host_s`` (real time) and return the time it is now."""
        if not self.realtime:
            return t_host_s
        delay = t_host_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        return time.monotonic()


class VirtualCamera:
    """One camera of a played take: frame k arrives at its frames.csv time on the take's clock.

    At real-time pace, frames whose time passed before the camera was read are skipped, as a
    real camera's are. ``fail_after`` frames makes it fail like a lost camera (for tests).
    """

    def __init__(self, path: Path, times_s: np.ndarray, clock: _TakeClock, *, name: str,
                 fail_after: int | None = None) -> None:
        self.path, self.times_s, self._clock = path, times_s, clock
        self.name, self.fail_after = name, fail_after
        self.ended = False
        self._capture: cv2.VideoCapture | None = None
        self._next, self._delivered = 0, 0
        steps = np.diff(times_s)
        self._half_period_s = 0.5 * float(np.median(steps)) if len(steps) else 0.0

    def open(self) -> None:

        self._capture = cv2.VideoCapture(str(self.path))
        if not self._capture.isOpened():
            raise FacelabError("cannot be opened by OpenCV as a video", path=self.path)

    def read(self) -> FrameRead:
        origin = self._clock.origin()
        if self.fail_after is not None and self._delivered >= self.fail_after:
            return False, None, origin
        if self._capture is None:                   # not opened, or closed
            return False, None, origin
        if self._clock.realtime:
            now = time.monotonic() - origin
            while self._next < len(self.times_s) and self.times_s[self._next] < now - self._half_period_s:
                self._capture.grab()
                self._next += 1
        ok, frame = self._capture.read() if self._next < len(self.times_s) else (False, None)
        if not ok:
            self.ended = self._next >= len(self.times_s)
            return False, None, origin
        t = self._clock.wait_until(origin + float(self.times_s[self._next]))
        self._next += 1
        self._delivered += 1
        return True, frame, t

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class VirtualMicrophone:
    """The microphone of a played take: ``audio.wav`` in blocks, each arriving when its last
    sample is due on the take's clock, from the source's own thread."""

    def __init__(self, path: Path, clock: _TakeClock, *, block_size: int) -> None:

        self.path, self._clock, self.block_size = path, clock, int(block_size)
        self.name = f"virtual microphone ({path.name})"
        self.ended, self.error = False, ""
        check_audio_header(path)          # a header saying 1 Hz or 10^12 samples: refused first
        try:
            self._audio, self.sample_rate_hz = soundfile.read(str(path), dtype="float32",
                                                             always_2d=True)
        except (RuntimeError, soundfile.LibsndfileError) as exc:
            raise FacelabError(f"cannot be read as audio: {exc}", path=path) from None
        self._audio = np.ascontiguousarray(self._audio[:, 0])
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, on_block: Callable[[AudioBlock], None]) -> None:
        def play() -> None:
            origin = self._clock.origin()
            for start in range(0, len(self._audio), self.block_size):
                if self._stop.is_set():
                    return
                block = self._audio[start:start + self.block_size]
                t = self._clock.wait_until(origin + (start + len(block)) / self.sample_rate_hz)
                on_block(AudioBlock(block, t, 0.0))
            self.ended = True

        self._thread = threading.Thread(target=play, name="virtual-microphone", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None


class VirtualTake:
    """A recorded take played back as two cameras and a microphone on one shared clock.

    Parameters
    ----------
    folder : a recording folder with ``left.mkv``, ``right.mkv``, ``audio.wav``, ``frames.csv``.
    realtime : True: play at real-time pace on ``time.monotonic()``; False: as fast as possible
        on a simulated clock (capture times are then exactly the take's frames.csv times).
    block_size : audio frames per block.
    """

    def __init__(self, folder: str | PathLike, *, realtime: bool = True, block_size: int = 512) -> None:

        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FacelabError("take folder does not exist", path=self.folder)
        self.frame_times_s = read_frames_csv(self.folder / "frames.csv")
        self.video_paths = tuple(self.folder / name for name in VIDEO_NAMES)
        for path in self.video_paths:
            if not path.is_file():
                raise FacelabError("video file does not exist", path=path)
        self.clock = _TakeClock(realtime)
        self.audio_path = self.folder / AUDIO_NAME
        self.block_size = block_size

    def cameras(self, *, fail_after: tuple[int | None, int | None] = (None, None)
                ) -> tuple[VirtualCamera, VirtualCamera]:
        """The left and right cameras; ``fail_after`` frames per camera simulates a lost camera."""
        left, right = (VirtualCamera(path, self.frame_times_s[:, side], self.clock,
                                     name=f"virtual {('left', 'right')[side]} camera",
                                     fail_after=fail_after[side])
                       for side, path in enumerate(self.video_paths))
        return left, right

    def side_by_side_camera(self) -> SideBySideCamera:
        """One camera whose frames hold the left and right images side by side."""
        return SideBySideCamera(*self.cameras())

    def microphone(self) -> VirtualMicrophone:
        return VirtualMicrophone(self.audio_path, self.clock, block_size=self.block_size)


class SideBySideCamera:
    """Joins two camera sources into one side-by-side source (left half | right half), stamped
    with the left camera's time; what a one-piece stereo camera delivers."""

    def __init__(self, left: CameraSource, right: CameraSource) -> None:
        self.left, self.right = left, right
        self.name = f"side-by-side ({left.name} | {right.name})"

    @property
    def ended(self) -> bool:
        return self.left.ended or self.right.ended

    def open(self) -> None:
        self.left.open()
        self.right.open()

    def read(self) -> FrameRead:
        ok_left, left, t = self.left.read()
        ok_right, right, _ = self.right.read() if ok_left else (False, None, t)
        if not (ok_left and ok_right) or left is None or right is None:
            return False, None, t
        return True, np.hstack([left, right]), t

    def close(self) -> None:
        self.left.close()
        self.right.close()
