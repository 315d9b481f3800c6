"""Exact random access to the frames of a recording's videos, with a cache and prefetching.

Consumes the videos of a recording (FORMATS.md §3: lossless ``.mkv`` from ``facelab record``
and the demo, :data:`pipeline.core.video_encoding.LOSSLESS`; FFV1 from older recordings; any
container FFmpeg reads); produces frame ``k`` of a video as a BGR uint8 image (H, W, 3) — the
same pixels as reading the video from the start.

Two decoders (and :class:`FrameStream` for reading a whole video in order, with decoding
threads):

- ``pyav`` (PyAV, ``import av``): seeks to the frame's timestamp and decodes from the key
  frame at or before it; on intra-only codecs (FFV1 ``-g 1``, HuffYUV) that is one decode,
  about 3 ms for 640×480 here.
- ``opencv`` (``cv2.VideoCapture``, the fallback where PyAV is missing): its
  ``CAP_PROP_POS_FRAMES`` seek always decodes about 16 frames before the one asked for
  (about 60–80 ms here), so frames a little ahead are reached by reading on instead.

:class:`StereoFrames` serves frame pairs from an LRU cache; once a frame is shown,
:meth:`StereoFrames.prefetch` has a background thread decode the frames around it (next and
previous alternately, with decoders of its own) so that stepping or scrubbing slowly in either
direction finds them ready.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.core.errors import FacelabError

log = logging.getLogger(__name__)

BACKENDS = ("auto", "pyav", "opencv")
#: a frame at most this far ahead of the OpenCV decoder is reached by reading on, not by
#: seeking (OpenCV's seek decodes about 16 frames itself)
OPENCV_READ_ON_FRAMES = 12
#: the same for PyAV, whose seek costs about one decode on intra-only codecs
PYAV_READ_ON_FRAMES = 2


def pyav_available() -> bool:
    """True when PyAV (``import av``) can be imported."""
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def read_frame(capture: cv2.VideoCapture, frame: int, path) -> np.ndarray:
    """Decode frame ``frame`` of an open OpenCV capture (reads on, or seeks with
    ``CAP_PROP_POS_FRAMES``); (H, W, 3) BGR uint8."""
    position = int(capture.get(cv2.CAP_PROP_POS_FRAMES))
    if 0 < frame - position <= OPENCV_READ_ON_FRAMES:   # near ahead: decoding on beats a seek
        for _ in range(frame - position):
            capture.grab()
    elif position != frame:
        capture.set(cv2.CAP_PROP_POS_FRAMES, frame)
    ok, image = capture.read()
    if not ok:
        raise FacelabError(f"has no frame {frame} that OpenCV can decode", path=path)
    return image


class _OpenCVDecoder:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.capture = cv2.VideoCapture(str(path))
        if not self.capture.isOpened():
            raise FacelabError("cannot be opened by OpenCV as a video", path=path)

    def read(self, frame: int) -> np.ndarray:
        return read_frame(self.capture, frame, self.path)

    def read_next(self) -> np.ndarray | None:
        ok, image = self.capture.read()
        return image if ok else None

    def skip_next(self) -> bool:
        return bool(self.capture.grab())

    def close(self) -> None:
        self.capture.release()


class _PyAVDecoder:
    def __init__(self, path: Path, *, threads: int = 1) -> None:
        import av  # deferred: optional, PyAV

        self.path, self._error = path, av.FFmpegError
        try:
            self.container = av.open(str(path))
        except av.FFmpegError as error:
            raise FacelabError(f"cannot be opened as a video ({error})", path=path) from None
        if not self.container.streams.video:
            self.container.close()
            raise FacelabError("has no video stream", path=path)
        self.stream = self.container.streams.video[0]
        if threads != 1:                  # frame and slice threads (0: one per core)
            self.stream.thread_type = "AUTO"
            self.stream.thread_count = threads
        rate = self.stream.average_rate or self.stream.guessed_rate or self.stream.base_rate
        if not rate or not self.stream.time_base:
            self.container.close()
            raise FacelabError("has no frame rate or time base, so frame k cannot be found",
                               path=path)
        self._frames_per_tick = float(self.stream.time_base * rate)
        self._start = int(self.stream.start_time or 0)
        self._decoded: Iterator[Any] | None = None   # the decode iterator (of av.VideoFrame) after the last seek
        self._next = -1                # index of the frame it yields next (-1: unknown)
        self._used = False             # read or read_next has been called

    def _index(self, av_frame) -> int:
        pts = av_frame.pts if av_frame.pts is not None else av_frame.dts
        return int(round((pts - self._start) * self._frames_per_tick))

    def read(self, frame: int) -> np.ndarray:
        self._used = True
        try:
            if self._decoded is None or not 0 <= frame - self._next <= PYAV_READ_ON_FRAMES:
                target = self._start + int(round(frame / self._frames_per_tick))
                self.container.seek(target, stream=self.stream, backward=True, any_frame=False)
                self._decoded, self._next = self.container.decode(self.stream), -1
            for av_frame in self._decoded:
                index = self._index(av_frame)
                if index >= frame:
                    self._next = index + 1
                    if index > frame:
                        break
                    return av_frame.to_ndarray(format="bgr24")
        except self._error as error:
            self._decoded = None
            raise FacelabError(f"frame {frame} cannot be decoded ({error})", path=self.path) \
                from None
        self._decoded = None
        raise FacelabError(f"has no frame {frame}", path=self.path)

    def _decode_next(self):
        """The next av.VideoFrame in decoding order (frame 0 first); None at the end."""
        if self._decoded is None:
            if self._used:                 # past the end, or after an error
                return None
            self._decoded, self._next = self.container.decode(self.stream), 0
        self._used = True
        try:
            av_frame = next(self._decoded, None)
        except self._error as error:
            self._decoded = None
            raise FacelabError(f"frame {self._next} cannot be decoded ({error})",
                               path=self.path) from None
        if av_frame is None:
            self._decoded = None
        else:
            self._next = self._index(av_frame) + 1
        return av_frame

    def read_next(self) -> np.ndarray | None:
        av_frame = self._decode_next()
        return None if av_frame is None else av_frame.to_ndarray(format="bgr24")

    def skip_next(self) -> bool:
        return self._decode_next() is not None

    def close(self) -> None:
        self.container.close()


def _open_decoder(path: Path, backend: str, threads: int = 1) -> _PyAVDecoder | _OpenCVDecoder:
    """PyAV's decoder where ``backend`` allows it and PyAV reads the file, else OpenCV's."""
    if backend not in BACKENDS:
        raise FacelabError(f"is {backend!r}; expected one of {', '.join(BACKENDS)}",
                           field="backend")
    if not path.is_file():
        raise FacelabError("not found", path=path)
    if backend == "pyav" and not pyav_available():
        raise FacelabError("is 'pyav', but PyAV ('import av') is not installed",
                           field="backend")
    if backend == "pyav" or (backend == "auto" and pyav_available()):
        try:
            return _PyAVDecoder(path, threads=threads)
        except FacelabError:
            if backend == "pyav":
                raise
            log.debug("PyAV cannot read %s; using OpenCV", path, exc_info=True)
    return _OpenCVDecoder(path)


class VideoFrames:
    """Frame ``k`` of one video, exactly, in any order (thread-safe: one read at a time).

    Parameters
    ----------
    path
        The video file.
    backend
        One of :data:`BACKENDS`: ``auto`` uses PyAV where it is installed, else OpenCV.
    """

    def __init__(self, path, *, backend: str = "auto") -> None:
        self.path = Path(path)
        self._decoder = _open_decoder(self.path, backend)
        self.backend = "pyav" if isinstance(self._decoder, _PyAVDecoder) else "opencv"
        self._lock = threading.Lock()

    def read(self, frame: int) -> np.ndarray:
        """(H, W, 3) BGR uint8 image of frame ``frame`` (0-based)."""
        frame = int(frame)
        if frame < 0:
            raise FacelabError(f"is {frame}; frames count from 0", field="frame")
        with self._lock:
            return self._decoder.read(frame)

    def close(self) -> None:
        with self._lock:
            self._decoder.close()


class FrameStream:
    """The frames of one video in order, from its start or from a seek (not thread-safe).

    For reading a whole video: PyAV decodes with ``threads`` threads (frame and slice threading,
    so multi-slice FFV1 and HuffYUV decode on several cores; 0: one per core), OpenCV
    (``cv2.VideoCapture``) where PyAV is missing or cannot read the file. Tracking
    (:mod:`pipeline.tracking.streams`) still reads with OpenCV: on the 2-core machine, where both
    cameras' tracking keeps both cores busy, reading with this took 6–17 % more CPU per frame
    pair and was slower (``benchmarks/bench_codec.py`` compares the decoders alone).

    Parameters
    ----------
    path
        The video file.
    threads
        PyAV decoding threads (1: none; 0: one per core).
    backend
        One of :data:`BACKENDS`.
    """

    def __init__(self, path, *, threads: int = 0, backend: str = "auto") -> None:
        if threads < 0:
            raise FacelabError(f"is {threads}; expected 0 (one per core) or more",
                               field="threads")
        self.path, self.threads, self._backend = Path(path), int(threads), backend
        self._decoder = _open_decoder(self.path, backend, self.threads)
        self.backend = "pyav" if isinstance(self._decoder, _PyAVDecoder) else "opencv"
        self._pending: np.ndarray | None = None        # the frame a seek landed on

    def read(self) -> np.ndarray | None:
        """The next (H, W, 3) BGR uint8 frame; None after the last one."""
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        return self._decoder.read_next()

    def skip(self) -> bool:
        """Decode the next frame without converting it; False after the last one."""
        if self._pending is not None:
            self._pending = None
            return True
        return self._decoder.skip_next()

    def seek(self, frame: int) -> None:
        """Make :meth:`read` give frame ``frame`` next (PyAV: by timestamp, exact on intra-only
        codecs; OpenCV: ``CAP_PROP_POS_FRAMES``, which some codecs miss — check what matters)."""
        if isinstance(self._decoder, _PyAVDecoder):
            self._pending = self._decoder.read(int(frame))
        else:
            self._pending = None
            self._decoder.capture.set(cv2.CAP_PROP_POS_FRAMES, int(frame))

    def restart(self) -> None:
        """Read from frame 0 again, decoding from the start of the file (no seek)."""
        self._decoder.close()
        self._pending = None
        self._decoder = _open_decoder(self.path, self.backend, self.threads)

    def close(self) -> None:
        self._decoder.close()


class StereoFrames:
    """Frame pairs of a recording's two videos: LRU cache, parallel decoding, prefetching.

    Parameters
    ----------
    left_path, right_path
        The two videos.
    n_frames
        Frames in the take (prefetching stops at its ends); None: unknown.
    cache_size
        Frame pairs kept (about 1.8 MB each at 640×480).
    prefetch_frames
        Frames :meth:`prefetch` decodes ahead of and behind a frame (0: none).
    backend
        One of :data:`BACKENDS`.
    """

    def __init__(self, left_path, right_path, *, n_frames: int | None = None,
                 cache_size: int = 48, prefetch_frames: int = 8, backend: str = "auto") -> None:
        if cache_size < 2 * prefetch_frames + 2:
            raise FacelabError(f"is {cache_size}; it must hold the prefetched frames "
                               f"(at least {2 * prefetch_frames + 2})", field="cache_size")
        self.paths = (Path(left_path), Path(right_path))
        self.n_frames = n_frames
        self.cache: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self.cache_size, self.prefetch_frames = int(cache_size), int(prefetch_frames)
        self.videos: list[VideoFrames] = []
        self._behind: list[VideoFrames] = []           # the prefetcher's own decoders
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._idle = threading.Event()                 # set while no foreground read runs
        self._idle.set()
        self._wanted: int | None = None
        self._generation = 0
        self._closed = False
        self._busy = False                             # the prefetcher is working
        try:
            self.videos = [VideoFrames(p, backend=backend) for p in self.paths]
            if prefetch_frames:
                self._behind = [VideoFrames(p, backend=backend) for p in self.paths]
        except FacelabError:
            self.close()
            raise
        self.backend = self.videos[0].backend
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="facelab-decode")
        self._thread = None
        if prefetch_frames:
            self._thread = threading.Thread(target=self._prefetch_loop, daemon=True,
                                            name="facelab-prefetch")
            self._thread.start()

    def get(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) BGR images of ``frame``; a miss is decoded now, both cameras at once
        (and stops any prefetching, which :meth:`prefetch` restarts)."""
        frame = int(frame)
        with self._lock:
            if self._closed:
                raise FacelabError("the frame reader is closed", path=self.paths[0])
            pair = self.cache.get(frame)
            if pair is not None:
                self.cache.move_to_end(frame)
                return pair
            self._generation += 1                      # the prefetcher drops what it was doing
            self._idle.clear()
        try:
            futures = [self._pool.submit(v.read, frame) for v in self.videos]
            left, right = (f.result() for f in futures)
            pair = (left, right)
        finally:
            self._idle.set()
        with self._lock:
            self._store(frame, pair)
        return pair

    def prefetch(self, frame: int) -> None:
        """Decode the frames around ``frame`` in the background (call it once the frame is
        shown, so that prefetching does not compete with drawing it)."""
        if not self.prefetch_frames:
            return
        with self._wake:
            if not self._closed:
                self._wanted = int(frame)
                self._wake.notify()

    def is_cached(self, frame: int) -> bool:
        with self._lock:
            return int(frame) in self.cache

    def clear(self) -> None:
        """Empty the cache and stop prefetching (until the next miss)."""
        with self._lock:
            self.cache.clear()
            self._wanted = None
            self._generation += 1

    def wait_prefetched(self, timeout_s: float = 5.0) -> None:
        """Block until the prefetcher is idle (for tests and benchmarks)."""

        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                if self._wanted is None and not self._busy:
                    return
            time.sleep(0.002)

    def _store(self, frame: int, pair) -> None:          # caller holds the lock
        self.cache[frame] = pair
        self.cache.move_to_end(frame)
        while len(self.cache) > self.cache_size:
            self.cache.popitem(last=False)

    def _order(self, centre: int) -> list[int]:
        last = self.n_frames - 1 if self.n_frames is not None else None
        order = []
        for step in range(1, self.prefetch_frames + 1):
            for f in (centre + step, centre - step):
                if f >= 0 and (last is None or f <= last):
                    order.append(f)
        return order

    def _prefetch_loop(self) -> None:
        while True:
            with self._wake:
                while self._wanted is None and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                # the wait above ends only once a frame is wanted or the reader is closed
                assert self._wanted is not None
                centre, generation, self._wanted = self._wanted, self._generation, None
                self._busy = True
            try:
                self._prefetch(centre, generation)
            except Exception:
                log.debug("prefetching around frame %d failed", centre, exc_info=True)
            finally:
                with self._lock:
                    self._busy = False

    def _prefetch(self, centre: int, generation: int) -> None:
        ends: set[int] = set()                     # directions that ran off the video (+1 / -1)
        for f in self._order(centre):
            self._idle.wait()                      # a foreground read goes first
            with self._lock:
                if self._closed or generation != self._generation:
                    return
                if f in self.cache:
                    continue
            direction = 1 if f > centre else -1
            if direction in ends:
                continue
            try:
                pair = tuple(v.read(f) for v in self._behind)
            except FacelabError:
                ends.add(direction)
                continue
            with self._lock:
                if self._closed:
                    return
                if f not in self.cache:
                    self._store(f, pair)

    def close(self) -> None:
        """Stop the prefetcher and release the decoders (idempotent)."""
        with self._wake:
            self._closed = True
            self._wake.notify_all()
        thread = getattr(self, "_thread", None)
        if thread is not None:
            thread.join()
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=True)
        for video in self.videos + self._behind:
            video.close()
        self.videos, self._behind = [], []
