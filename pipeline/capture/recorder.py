"""Synchronized stereo + audio recording, streamed to a recording folder (FORMATS.md §3).

Consumes camera sources and an audio source (:mod:`pipeline.capture.sources`: real devices or a
played take); produces a recording folder: ``left.mkv`` and ``right.mkv`` (lossless,
:data:`pipeline.core.video_encoding.LOSSLESS`, streamed under their own names), ``audio.wav``
(PCM, streamed with ``soundfile.SoundFile`` and flushed periodically), ``frames.csv`` (every
frame pair's capture time on the audio clock, rewritten periodically) and ``recording.toml``
(written first with ``complete = false``, so a crash leaves an honest manifest, and rewritten at
the end with ``complete`` and a ``note`` saying why a recording stopped early).

Threads: each camera is read in its own thread; the audio source calls back from its own; one
encoder thread writes video and one writer thread writes audio. A frame is stamped on the audio
clock the moment it arrives (:class:`AudioClock`); frame pairs go to the encoder through a
bounded queue, and when it is full the pair is dropped and counted, never blocking capture.
"""
from __future__ import annotations

import math
import queue
import shutil
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
import soundfile

from pipeline.capture.sources import AudioBlock, AudioSource, CameraSource
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn
from pipeline.core.video_encoding import LOSSLESS, LosslessVideoWriter, VideoCodec
from pipeline.formats.recording import (
    AUDIO_NAME,
    MANIFEST,
    VIDEO_NAMES,
    RecordingManifest,
    write_frames_csv,
    write_manifest,
)

IN_PROGRESS_NOTE = "the recorder did not finish (it was killed or crashed while recording)"
_OWN_FILES = (MANIFEST, AUDIO_NAME, "frames.csv", "utterances.csv") + VIDEO_NAMES


class AudioClock:
    """Maps host-clock times to the audio clock (seconds since the first audio sample).

    Every block gives an estimate of the host time of audio sample 0: ``t_host − latency −
    n_end / rate``. Arrival jitter only ever makes a block late, so the earliest estimate of
    the last ``window_s`` seconds is used.
    """

    def __init__(self, sample_rate_hz: int, *, window_s: float = 2.0) -> None:
        self.sample_rate_hz = int(sample_rate_hz)
        self.window_s = float(window_s)
        self.n_samples = 0
        self._recent: deque[tuple[float, float]] = deque()
        self._origin: float | None = None
        self._lock = threading.Lock()

    def add_block(self, n_samples: int, t_host_s: float, latency_s: float = 0.0) -> int:
        """Count a block of ``n_samples`` that arrived at ``t_host_s``; return the total count."""
        with self._lock:
            self.n_samples += int(n_samples)
            origin = t_host_s - latency_s - self.n_samples / self.sample_rate_hz
            self._recent.append((t_host_s, origin))
            while self._recent and self._recent[0][0] < t_host_s - self.window_s:
                self._recent.popleft()
            self._origin = min(o for _, o in self._recent)
            return self.n_samples

    @property
    def started(self) -> bool:
        return self._origin is not None

    def audio_time(self, t_host_s: float) -> float | None:
        """Audio-clock time (s) of host time ``t_host_s``; None before the first block."""
        with self._lock:
            return None if self._origin is None else t_host_s - self._origin


@dataclass(frozen=True)
class RecorderStatus:
    """What a GUI shows while recording: audio-clock time (s), frame pairs written and dropped,
    the level of the latest audio block (dBFS) and, once stopped, whether it completed and why."""
    elapsed_s: float
    frames_written: int
    frames_dropped: int
    audio_level_dbfs: float
    running: bool
    complete: bool
    note: str


@dataclass(frozen=True)
class RecordingResult:
    """A finished (or cut short) recording: its folder, (N, 2) frame-pair times on the audio
    clock (s), frame pairs dropped, audio length (s), and ``complete``/``note`` as in the manifest."""
    folder: Path
    frame_times_s: np.ndarray
    frames_dropped: int
    audio_duration_s: float
    complete: bool
    note: str

    @property
    def n_frames(self) -> int:
        return int(self.frame_times_s.shape[0])


class VideoPairWriter:
    """Writes frame pairs to ``left.mkv`` and ``right.mkv`` (:data:`LOSSLESS`) from the first pair.

    The files are written under their own names as frames come (not atomically), so a killed
    recorder still leaves every frame it wrote (FORMATS.md §3); :meth:`close` checks that each
    holds every frame written. The right image is encoded on a helper thread while the left one
    is (the encoders release the GIL), so a pair takes about one frame's encoding time.
    """

    def __init__(self, folder: Path, *, fps: float, codec: VideoCodec = LOSSLESS) -> None:

        self.folder, self.fps, self.codec = Path(folder), float(fps), codec
        self._writers: list[LosslessVideoWriter] | None = None
        self._shape: tuple[int, ...] = ()                # (H, W, 3) of the first pair
        self._helper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="encoder-right")

    def write(self, left: np.ndarray, right: np.ndarray) -> None:

        if self._writers is None:
            self._shape = left.shape
            self._writers = [LosslessVideoWriter(self.folder / name, fps=self.fps,
                                                 codec=self.codec, atomic=False)
                             for name in VIDEO_NAMES]
        for frame in (left, right):         # checked before either is written: same counts
            if frame.shape != self._shape:
                raise FacelabError(f"a camera changed its frame size from {self._shape[1]}×"
                                   f"{self._shape[0]} to {frame.shape[1]}×{frame.shape[0]}",
                                   path=self.folder)
        pending = self._helper.submit(self._writers[1].write, right)
        try:
            self._writers[0].write(left)
        finally:
            pending.result()

    def close(self) -> None:
        """Finish both files; raises :class:`FacelabError` when one lacks frames written."""
        self._helper.shutdown(wait=True)
        writers, self._writers = self._writers or [], None
        errors = []
        for writer in writers:
            try:
                writer.close()
            except FacelabError as error:
                errors.append(error)
        if errors:
            raise errors[0]


class Recorder:
    """Record stereo video and audio into ``out_dir`` (see the module docstring).

    Parameters
    ----------
    out_dir : recording folder to write; must not exist or be empty unless ``overwrite``.
    cameras : (left, right) sources, or one side-by-side source whose frames hold the left
        image in their left half and the right image in their right half.
    microphone : the audio source; its sample count is the clock of every frame time.
    speaker, calibration, markers, text : manifest fields (paths relative to ``out_dir``).
    fps : nominal camera rate, Hz (manifest, video files, pairing tolerance of half a period).
    duration_s : stop after this much audio (s); None: until :meth:`stop` or the sources end.
    queue_size : frame pairs the encoder queue holds before pairs are dropped.
    camera_latency_s : subtracted from every frame's arrival time (exposure-to-delivery delay).
    flush_interval_s : how often audio.wav is flushed and frames.csv rewritten, s.
    min_free_bytes : stop (incomplete, "disk full") when the disk has less free space.
    device_timeout_s : a camera without a frame, or audio without a block, for this long is lost.
    video_writer : factory ``(folder, fps=) -> writer`` with ``write(left, right)`` and ``close()``.
    """

    def __init__(self, out_dir: str | PathLike, *, cameras: Sequence[CameraSource],
                 microphone: AudioSource, speaker: str = "spk01",
                 calibration: str = "calibration.yaml", markers: str = "markers.toml",
                 text: str = "", fps: float = 30.0, duration_s: float | None = None,
                 queue_size: int = 32, camera_latency_s: float = 0.0,
                 flush_interval_s: float = 1.0, min_free_bytes: int = 100_000_000,
                 device_timeout_s: float = 2.0, overwrite: bool = False,
                 video_writer: Callable = VideoPairWriter) -> None:
        if len(cameras) not in (1, 2):
            raise FacelabError(f"got {len(cameras)} cameras; expected 2 (left, right) or 1 "
                               f"(side by side)", field="cameras")
        if not fps > 0 or (duration_s is not None and not duration_s > 0) or queue_size < 1:
            raise FacelabError(f"fps {fps}, duration {duration_s} s and queue size {queue_size} "
                               f"must be positive", field="recorder")
        self.folder = Path(out_dir)
        self.cameras, self.microphone = tuple(cameras), microphone
        self.manifest = RecordingManifest(speaker=speaker, fps=float(fps), calibration=calibration,
                                          markers=markers, text=text)
        self.duration_s, self.camera_latency_s = duration_s, float(camera_latency_s)
        self.flush_interval_s, self.min_free_bytes = float(flush_interval_s), int(min_free_bytes)
        self.device_timeout_s, self.overwrite = float(device_timeout_s), overwrite
        self._video_writer = video_writer
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._audio_queue: queue.Queue = queue.Queue()
        self._clock = AudioClock(microphone.sample_rate_hz)
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._pending: tuple[deque, deque] = (deque(), deque())
        self._times: list[tuple[float, float]] = []
        self._written = self._dropped = self._audio_written = 0
        self._level_dbfs = -math.inf
        self._end: tuple[bool, str] | None = None
        self._video_error = ""
        self._running = False
        self._audio_done = False
        self._cameras_done = [False] * len(self.cameras)
        self._last_frame = [0.0] * len(self.cameras)
        self._last_block = 0.0

    # ------------------------------------------------------------------ control and status

    def stop(self, note: str = "") -> None:
        """End the recording as complete (the user's Stop); ``note`` goes into the manifest."""
        self._finish(True, note)

    def status(self) -> RecorderStatus:
        end = self._end or (True, "")
        return RecorderStatus(elapsed_s=self._clock.n_samples / self._clock.sample_rate_hz,
                              frames_written=self._written, frames_dropped=self._dropped,
                              audio_level_dbfs=self._level_dbfs, running=self._running,
                              complete=end[0], note=end[1])

    def _finish(self, complete: bool, note: str) -> None:
        """Record why the recording ends (the first reason wins) and tell every thread."""
        with self._lock:
            if self._end is None:
                self._end = (complete, note)
        self._stopping.set()

    # ------------------------------------------------------------------ the run

    def run(self, *, progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> RecordingResult:
        """Record until the duration, :meth:`stop`, ``cancel()``, a lost device or the sources' end.

        A cancel or Ctrl-C ends the recording with ``complete = false`` and keeps what was
        written; a KeyboardInterrupt is re-raised after the folder is finalised.

        Raises
        ------
        FacelabError
            When the folder or a device cannot be opened (nothing is left behind then).
        """
        created = self._prepare_folder()
        audio_file = self._open_audio(created)
        audio_thread = threading.Thread(target=self._write_audio, args=(audio_file,),
                                        name="audio-writer")
        audio_thread.start()
        self._running = True
        try:
            self._start_devices()
        except BaseException:
            self._finish(False, "could not start")
            self._shutdown(audio_thread, None, [])
            self._remove_outputs(created)
            raise
        encoder = threading.Thread(target=self._encode, name="encoder")
        capture = [threading.Thread(target=self._capture, args=(side,), daemon=True,
                                    name=f"camera-{side}") for side in range(len(self.cameras))]
        for thread in [encoder, *capture]:
            thread.start()
        interrupted = False
        try:
            self._supervise(progress, cancel)
        except KeyboardInterrupt:
            interrupted = True
            self._finish(False, "interrupted (Ctrl-C)")
        except BaseException as exc:
            self._finish(False, f"recorder error: {exc}")
            raise
        finally:
            self._shutdown(audio_thread, encoder, capture)
        result = self._finalize()
        if interrupted:
            raise KeyboardInterrupt
        return result

    def _prepare_folder(self) -> bool:
        folder = self.folder
        if folder.exists() and not folder.is_dir():
            raise FacelabError("exists and is not a folder", path=folder)
        created = not folder.exists()
        if not created and any(folder.iterdir()):
            if not self.overwrite:
                raise FacelabError("is not empty; choose a new folder or allow overwriting",
                                   path=folder)
            for name in _OWN_FILES:
                (folder / name).unlink(missing_ok=True)
        folder.mkdir(parents=True, exist_ok=True)
        write_manifest(self._manifest(False, IN_PROGRESS_NOTE), folder)
        write_frames_csv(folder / "frames.csv", np.empty((0, 2)))
        return created

    def _manifest(self, complete: bool, note: str) -> RecordingManifest:
        m = self.manifest
        return RecordingManifest(speaker=m.speaker, fps=m.fps, calibration=m.calibration,
                                 markers=m.markers, text=m.text, complete=complete, note=note)

    def _open_audio(self, created: bool):

        try:
            return soundfile.SoundFile(str(self.folder / AUDIO_NAME), "w", channels=1,
                                       samplerate=self.microphone.sample_rate_hz, subtype="PCM_16")
        except (RuntimeError, soundfile.LibsndfileError) as exc:
            self._remove_outputs(created)
            raise FacelabError(f"cannot be written: {exc}", path=self.folder / AUDIO_NAME) from None

    def _remove_outputs(self, created: bool) -> None:
        for name in _OWN_FILES:
            (self.folder / name).unlink(missing_ok=True)
        if created:
            shutil.rmtree(self.folder, ignore_errors=True)

    def _start_devices(self) -> None:
        self.microphone.start(self._on_audio)
        deadline = time.monotonic() + self.device_timeout_s
        while not self._clock.started:
            if time.monotonic() > deadline or self.microphone.error:
                raise FacelabError(f"{self.microphone.name} delivered no audio within "
                                   f"{self.device_timeout_s:g} s {self.microphone.error}".rstrip(),
                                   field="audio")
            time.sleep(0.005)
        for camera in self.cameras:
            camera.open()
        self._last_frame = [time.monotonic()] * len(self.cameras)

    def _supervise(self, progress, cancel) -> None:
        next_disk_check = 0.0
        while not self._stopping.wait(0.02):
            now = time.monotonic()
            if cancel is not None and cancel():
                self._finish(False, "cancelled")
            elif self.microphone.error:
                self._finish(False, self.microphone.error)
            elif all(self._cameras_done) and (self._audio_done or self.microphone.ended):
                self._finish(True, "")
            elif not self.microphone.ended and not self._audio_done and \
                    now - self._last_block > self.device_timeout_s:
                self._finish(False, f"{self.microphone.name} delivered no audio for "
                                    f"{self.device_timeout_s:g} s")
            for side, camera in enumerate(self.cameras):
                if not self._cameras_done[side] and now - self._last_frame[side] > self.device_timeout_s:
                    self._finish(False, f"{camera.name} delivered no frame for "
                                        f"{self.device_timeout_s:g} s (camera lost)")
            if now >= next_disk_check:
                next_disk_check = now + 1.0
                free = shutil.disk_usage(self.folder).free
                if free < self.min_free_bytes:
                    self._finish(False, f"disk full: {free / 1e6:.0f} MB left on the disk of "
                                        f"{self.folder}")
            if progress is not None:
                status = self.status()
                fraction = status.elapsed_s / self.duration_s if self.duration_s else 0.0
                progress(min(fraction, 1.0), f"{status.elapsed_s:.1f} s, {status.frames_written} "
                                             f"frames, {status.frames_dropped} dropped")

    def _shutdown(self, audio_thread, encoder, capture) -> None:
        """Stop the devices, let the writers drain their queues, close everything."""
        self._stopping.set()
        try:
            self.microphone.stop()
        finally:
            self._audio_queue.put(None)
            for thread in capture:  # a camera stuck in read() is abandoned (daemon thread)
                thread.join(timeout=self.device_timeout_s)
            while encoder is not None and encoder.is_alive():
                try:
                    self._queue.put(None, timeout=0.05)
                    break
                except queue.Full:
                    continue
            for thread in (encoder, audio_thread):
                if thread is not None:
                    thread.join()
            for camera in self.cameras:
                camera.close()
            self._running = False

    def _finalize(self) -> RecordingResult:
        complete, note = self._end or (True, "")
        if self._video_error and self._video_error not in note:   # found after the end
            complete, note = False, f"{note}; {self._video_error}".lstrip("; ")
        times = np.array(self._times[:self._written], dtype=float).reshape(-1, 2)
        if not complete and times.shape[0] == 0:
            note = f"{note}; no frame was recorded"
        if self._dropped:
            note = f"{note}; {self._dropped} frame pairs dropped".lstrip("; ")
        write_frames_csv(self.folder / "frames.csv", times)
        write_manifest(self._manifest(complete, note), self.folder)
        self._end = (complete, note)
        return RecordingResult(folder=self.folder, frame_times_s=times, frames_dropped=self._dropped,
                               audio_duration_s=self._audio_written / self.microphone.sample_rate_hz,
                               complete=complete, note=note)

    # ------------------------------------------------------------------ audio

    def _on_audio(self, block: AudioBlock) -> None:
        """Audio source callback: advance the clock and hand the samples to the writer."""
        self._last_block = time.monotonic()
        if self._stopping.is_set() or self._audio_done:
            return
        samples = block.samples
        total = self._clock.add_block(len(samples), block.t_host_s, block.latency_s)
        if self.duration_s is not None:
            limit = int(round(self.duration_s * self._clock.sample_rate_hz))
            if total >= limit:
                samples = samples[:len(samples) - (total - limit)]
                self._audio_done = True
        if len(samples):
            rms = float(np.sqrt(np.mean(np.square(samples, dtype=np.float64))))
            self._level_dbfs = 20 * math.log10(rms) if rms > 0 else -math.inf
            self._audio_queue.put(samples)

    def _write_audio(self, audio_file) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        try:
            with audio_file:
                while (samples := self._audio_queue.get()) is not None:
                    audio_file.write(samples)
                    self._audio_written += len(samples)
                    if time.monotonic() >= next_flush:
                        audio_file.flush()
                        next_flush = time.monotonic() + self.flush_interval_s
        except Exception as exc:  # noqa: BLE001 - disk full, device error: stop, keep what is written
            self._finish(False, f"writing audio.wav failed: {exc}")

    # ------------------------------------------------------------------ video

    def _capture(self, side: int) -> None:
        camera, last_t, delivered = self.cameras[side], -math.inf, 0
        while not self._stopping.is_set():
            ok, frame, t_capture = camera.read()
            if not ok or frame is None:      # a source gives a frame exactly when ok
                if camera.ended:
                    break
                self._finish(False, f"{camera.name} was lost after {delivered} frames (read failed)")
                return
            delivered += 1
            self._last_frame[side] = time.monotonic()
            t = self._clock.audio_time(t_capture - self.camera_latency_s)
            if t is None or t < 0 or t <= last_t:
                continue
            limit = self._time_limit()
            if limit is not None and t >= limit:
                break
            last_t = t
            if len(self.cameras) == 1:
                half = frame.shape[1] // 2
                self._enqueue(t, t, frame[:, :half], frame[:, half:2 * half])
            else:
                self._pair(side, t, frame)
        self._cameras_done[side] = True

    def _time_limit(self) -> float | None:
        """Audio time (s) at which cameras stop: the duration, or the end of an ended source."""
        limits = [] if self.duration_s is None else [self.duration_s]
        if self.microphone.ended:
            limits.append(self._clock.n_samples / self._clock.sample_rate_hz)
        return min(limits) if limits else None

    def _pair(self, side: int, t: float, frame: np.ndarray) -> None:
        """Match left and right frames whose times differ by at most half a period."""
        tolerance = 0.5 / self.manifest.fps
        with self._lock:
            pending = self._pending
            pending[side].append((t, frame))
            while pending[0] and pending[1]:
                (t_left, left), (t_right, right) = pending[0][0], pending[1][0]
                if abs(t_left - t_right) <= tolerance:
                    pending[0].popleft()
                    pending[1].popleft()
                    self._enqueue(t_left, t_right, left, right)
                else:  # the older frame has no partner: drop it
                    pending[0 if t_left < t_right else 1].popleft()
                    self._dropped += 1
            for other in pending:
                while len(other) > max(self._queue.maxsize, 2 * self.manifest.fps):
                    other.popleft()
                    self._dropped += 1

    def _enqueue(self, t_left: float, t_right: float, left: np.ndarray, right: np.ndarray) -> None:
        try:
            self._queue.put_nowait((t_left, t_right, left, right))
        except queue.Full:
            self._dropped += 1

    def _encode(self) -> None:
        writer = self._video_writer(self.folder, fps=self.manifest.fps)
        next_flush = time.monotonic() + self.flush_interval_s
        try:
            while (item := self._queue.get()) is not None:
                t_left, t_right, left, right = item
                writer.write(left, right)
                self._times.append((t_left, t_right))
                self._written += 1
                if time.monotonic() >= next_flush:
                    write_frames_csv(self.folder / "frames.csv", np.array(self._times))
                    next_flush = time.monotonic() + self.flush_interval_s
        except Exception as exc:  # noqa: BLE001 - disk full, a changed frame size: stop, keep what is written
            self._finish(False, f"writing video failed: {exc}")
        finally:
            try:
                writer.close()
            except FacelabError as exc:          # a file lacks frames: say so in the manifest
                self._video_error = f"writing video failed: {exc}"
                self._finish(False, self._video_error)


def record(out_dir: str | PathLike, *, cameras: Sequence[CameraSource], microphone: AudioSource,
           progress: ProgressFn | None = None, cancel: CancelFn | None = None, **options) -> RecordingResult:
    """Record into ``out_dir`` with a :class:`Recorder` (``options`` are its keyword arguments)."""
    return Recorder(out_dir, cameras=cameras, microphone=microphone, **options).run(
        progress=progress, cancel=cancel)
