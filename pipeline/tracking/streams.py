"""Video decoding, the right camera's worker process and the collector of both cameras' samples
for :mod:`pipeline.tracking.stereo_tracker`.

Consumes video files (FORMATS.md §3) and a per-camera tracking function with its picklable job;
produces frames (decoded in a thread through a small bounded queue, forward, or backward in
seek-checked chunks) and, from the two cameras' sample batches, the (N, M, 2) positions,
(N, M) scores and (N, M) lost flags of each camera. The right camera runs in a fresh
interpreter (never a fork) started as ``python -c "from pipeline.tracking.streams import
_camera_worker_main as m; m()"``; its messages come back pickled on its stdout.

Nothing here knows how a marker is tracked: the tracking function (``track(job, emit, cancel)
-> frame count``, :func:`pipeline.tracking.stereo_tracker._track_camera`) is pickled by reference with its
job, and the worker imports it when it unpickles them.
"""
from __future__ import annotations

import os
import pickle
import queue
import subprocess
import sys
import tempfile
import threading
import traceback
import zlib
from pathlib import Path
from typing import IO

import cv2
import numpy as np

import pipeline
from pipeline.core.errors import CancelledError, FacelabError, check_cancel

_END = object()


# ------------------------------------------------------------------------------ decoding

def open_video(path: Path) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise FacelabError("cannot be opened by OpenCV as a video", path=path)
    return capture


def _fingerprint(frame: np.ndarray) -> int:
    """A checksum of a sparse pixel grid: tells whether a seek landed on the right frame."""
    return zlib.crc32(np.ascontiguousarray(frame[::7, ::9]).data)


def forward_frames(path: Path, start: int, fingerprints: list):
    """Frames ``start``, ``start + 1``, … to the end; the fingerprints of the skipped ones."""
    capture = open_video(path)
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                return
            if len(fingerprints) < start:
                fingerprints.append(_fingerprint(frame))
            else:
                yield frame
    finally:
        capture.release()


def backward_frames(path: Path, last: int, fingerprints: list, chunk: int):
    """Frames ``last``, ``last − 1``, … 0, decoded ``chunk`` at a time after a seek.

    Every frame is checked against the fingerprint of the forward reading; where a seek is
    not frame-exact (some codecs), the chunk is read again from the start of the video.
    """
    capture = open_video(path)
    exact_seek = True
    try:
        end = last
        while end >= 0:
            begin = max(end - chunk + 1, 0)
            frames = _read_range(capture, path, begin, end, fingerprints, exact_seek)
            if frames is None and exact_seek:
                exact_seek = False
                frames = _read_range(capture, path, begin, end, fingerprints, exact_seek)
            if frames is None:
                raise FacelabError(f"frames {begin}–{end} decode differently when read again",
                                   path=path)
            yield from reversed(frames)
            end = begin - 1
    finally:
        capture.release()


def _read_range(capture, path: Path, begin: int, end: int, fingerprints, seek: bool):
    if seek:
        capture.set(cv2.CAP_PROP_POS_FRAMES, begin)
    else:
        capture.open(str(path))
        for _ in range(begin):
            capture.grab()
    frames = []
    for k in range(begin, end + 1):
        ok, frame = capture.read()
        if not ok or _fingerprint(frame) != fingerprints[k]:
            return None
        frames.append(frame)
    return frames


class FrameReader(threading.Thread):
    """Runs a frame generator into a bounded queue (frames, then ``_END`` or the exception)."""

    def __init__(self, frames, size: int, name: str) -> None:
        super().__init__(daemon=True, name=f"decode {name}")
        self.source = frames
        self.frames: queue.Queue = queue.Queue(maxsize=size)
        self.stop = threading.Event()

    def _put(self, item) -> bool:
        while not self.stop.is_set():
            try:
                self.frames.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run(self) -> None:
        try:
            for frame in self.source:
                if not self._put(frame):
                    break
            else:
                self._put(_END)
        except Exception as error:  # noqa: BLE001 - handed to the consumer, which raises it
            self._put(error)
        finally:
            self.source.close()

    def __iter__(self):
        while True:
            item = self.frames.get()
            if item is _END:
                return
            if isinstance(item, Exception):
                raise item
            yield item

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=5.0)


# ------------------------------------------------------------------------------ worker process

def _camera_worker_main() -> None:
    """Entry of the worker process: a pickled ``(track, job)`` on stdin (``track`` a module-level
    function, pickled by reference, e.g. :func:`pipeline.tracking.stereo_tracker._track_camera` with its
    ``_CameraJob``); pickled messages
    (``("batch", packed)``, ``("done", n)``, ``("error", message, path, field)``,
    ``("crash", traceback)``, ``("cancelled",)``) on stdout. Closing stdin cancels it."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                                   # stray prints cannot corrupt the stream
    track, job = pickle.load(sys.stdin.buffer)
    stop = threading.Event()

    def watch() -> None:                            # the parent closed our stdin: stop
        while os.read(0, 4096):
            pass
        stop.set()

    threading.Thread(target=watch, daemon=True).start()

    def send(message) -> None:
        pickle.dump(message, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    try:
        send(("done", track(job, lambda *batch: send(("batch", pack_samples(*batch))), stop.is_set)))
    except CancelledError:
        send(("cancelled",))
    except FacelabError as error:
        send(("error", error.message, error.path, error.field))
    except Exception:  # noqa: BLE001 - a bug: its traceback is shown by the parent
        send(("crash", traceback.format_exc()))
    finally:
        out.close()


def pack_samples(first: int, direction: int, samples) -> tuple:
    """(frame indices (B,), then one stacked array per field of the B samples)."""
    frames = first + direction * np.arange(len(samples))
    return (frames, *(np.array(column) for column in zip(*samples)))


class _Worker:
    """The right camera's tracking in a fresh Python process (not forked: the caller may have
    threads, e.g. the GUI), its messages read by a thread into a queue. ``track(job, emit,
    cancel)`` must be a module-level function (it is pickled by reference)."""

    def __init__(self, track, job) -> None:
        root = str(Path(pipeline.__file__).resolve().parents[1])   # the folder holding pipeline/
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
        self.stderr = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            [sys.executable, "-c",
             "from pipeline.tracking.streams import _camera_worker_main as m; m()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.stderr, env=env)
        # Popen sets stdin and stdout because both were asked for as PIPEs
        assert self.process.stdin is not None and self.process.stdout is not None
        self.to_worker: IO[bytes] = self.process.stdin
        self.from_worker: IO[bytes] = self.process.stdout
        self.messages: queue.Queue = queue.Queue()
        pickle.dump((track, job), self.to_worker, protocol=pickle.HIGHEST_PROTOCOL)
        self.to_worker.flush()
        self.reader = threading.Thread(target=self._read, daemon=True, name="tracking worker")
        self.reader.start()

    def _read(self) -> None:
        try:
            while True:
                self.messages.put(pickle.load(self.from_worker))
        except (EOFError, OSError, pickle.UnpicklingError):
            self.messages.put(None)

    def poll(self, timeout: float):
        """The next message, None when the worker ended, or _END when there is none yet."""
        try:
            return self.messages.get(timeout=timeout) if timeout > 0 else \
                self.messages.get_nowait()
        except queue.Empty:
            return _END

    def died(self) -> RuntimeError:
        self.process.wait(timeout=5.0)
        self.stderr.seek(0)
        tail = self.stderr.read()[-3000:].decode(errors="replace")
        return RuntimeError(f"the tracking worker ended (exit code {self.process.returncode}) "
                            f"without its results:\n{tail}")

    def close(self) -> None:
        try:
            self.to_worker.close()                   # asks the worker to stop
        except OSError:
            pass
        try:
            self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.reader.join(timeout=5.0)
        self.from_worker.close()
        self.stderr.close()


# ------------------------------------------------------------------------------ both cameras

class SampleCollector:
    """Gathers both cameras' batches (one camera may run in a worker process)."""

    def __init__(self, expected: int, progress, connection=None) -> None:
        self.batches: tuple[list, list] = ([], [])
        self.done = [0, 0]
        self.counts: list[int | None] = [None, None]
        self.expected = max(expected, 1)
        self.progress = progress
        self.reported = 0.0
        self.connection = connection

    def add(self, camera: int, packed: tuple) -> None:
        self.batches[camera].append(packed)
        self.done[camera] += len(packed[0])
        if self.progress is not None:
            fraction = min(sum(self.done) / (2 * self.expected), 0.99)
            if fraction >= self.reported + 0.01:
                self.reported = fraction
                self.progress(fraction, f"frame {min(self.done)}")

    def poll(self, timeout: float = 0.0) -> None:
        """Take what the worker sent (waiting up to ``timeout`` s); raise its errors."""
        while self.connection is not None:
            message = self.connection.poll(timeout)
            timeout = 0.0
            if message is _END:
                return
            if message is None:
                if self.counts[1] is not None:       # the worker ended after its results
                    self.connection = None
                    return
                raise self.connection.died()
            kind = message[0]
            if kind == "batch":
                self.add(1, message[1])
            elif kind == "done":
                self.counts[1] = message[1]
            elif kind == "error":
                raise FacelabError(message[1], path=message[2], field=message[3])
            elif kind == "crash":
                raise RuntimeError(f"the tracking worker failed:\n{message[1]}")
            elif kind == "cancelled":
                raise CancelledError("cancelled")

    def result(self, n_markers: int, paths) -> tuple[tuple[np.ndarray, ...], ...]:
        """Per camera (positions (N, M, 2) px, scores (N, M), lost (N, M)); checks that both
        cameras had the same number of frames (``paths``: the two videos, for the message)."""
        n0, n1 = self.counts
        if n0 is None or n1 is None:
            raise RuntimeError("SampleCollector.result called before both cameras reported "
                               "their frame counts")
        if n0 != n1:
            short = int(n1 < n0)
            raise FacelabError(f"has {self.counts[short]} frames, but {paths[1 - short].name} has "
                               f"{self.counts[1 - short]} (left and right must have the same "
                               f"number of frames)", path=paths[short])
        out = []
        for camera in range(2):
            m = n_markers
            pos, score = np.full((n0, m, 2), np.nan), np.full((n0, m), np.nan)
            lost = np.ones((n0, m), dtype=bool)
            for frames, p, s, lo in self.batches[camera]:
                pos[frames], score[frames], lost[frames] = p, s, lo
            out.append((pos, score, lost))
        return tuple(out)


def track_in_parallel(track, jobs, collector: SampleCollector, cancel) -> None:
    """``track`` the left camera's job here and the right one's in a worker process, both
    streamed into ``collector`` (its ``result`` then gives the arrays)."""
    worker = _Worker(track, jobs[1])
    collector.connection = worker

    def emit(*batch):
        collector.add(0, pack_samples(*batch))
        collector.poll()

    try:
        collector.counts[0] = track(jobs[0], emit, cancel)
        while collector.counts[1] is None:
            check_cancel(cancel)
            collector.poll(timeout=0.1)
    finally:
        worker.close()
