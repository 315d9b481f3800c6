"""Lossless video files of BGR frames: the one encoding facelab writes (recorder and demo lab).

Consumes BGR uint8 frames (H, W, 3), all of one size; produces a video file (FORMATS.md §3:
``left.mkv``/``right.mkv``) that FFmpeg, PyAV and OpenCV decode back to exactly the same pixels.
The file is written under a temporary name beside its final one and renamed once it is complete
and its frame count checked (:func:`pipeline.core.atomic.atomic_path`); a streaming writer (the
recorder, whose killed run must still leave the frames it wrote) writes under the final name.

:data:`LOSSLESS` is the chosen encoding, measured by ``benchmarks/bench_codec.py`` on demo
frames (interleaved rounds on this 2-core machine) against FFV1 (cv2's one slice, and PyAV's
multi-slice configurations) and lossless H.264: HuffYUV (``HFYU``, RGB32 with left prediction,
written by OpenCV) decodes 6–11 times faster than every FFV1 configuration and 3–4 times faster
than lossless H.264, for about 25 % more disk than FFV1 (362 against 283–296 KB a 640×480
frame). Tracking keeps both cores busy, so FFV1's decoding threads cannot buy that back (a
demo take in FFV1 tracks with about 2.7 times the CPU per frame pair). No lossless encoding can bring the
default demo under 1 GB: its sensor noise alone carries about 4.9 bits a pixel (2 GB).
:data:`FFV1_SLICED` (Golomb-Rice coder, 16 slices: the fastest FFV1 measured, 20 % smaller
than HuffYUV) is the alternative where disk matters more than decoding; any :class:`VideoCodec`
can be passed instead.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from fractions import Fraction
from os import PathLike
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import FacelabError

LIBRARIES = ("opencv", "pyav")


@dataclass(frozen=True)
class VideoCodec:
    """A lossless encoding of BGR frames: the library that writes it and its settings.

    Parameters
    ----------
    label
        Short name for tables and messages (``"huffyuv"``).
    library
        ``"opencv"`` (``cv2.VideoWriter``: ``codec`` is a FourCC, which fixes the pixel format)
        or ``"pyav"`` (``codec`` is an FFmpeg encoder name, ``pix_fmt`` its input format).
    codec
        FourCC (OpenCV) or FFmpeg encoder (PyAV).
    pix_fmt
        PyAV only: the encoder's pixel format; it must hold BGR uint8 exactly (``bgr0``,
        ``gbrp``, ``bgr24``), never a YUV format.
    options
        PyAV only: encoder options as (name, value) pairs (``("slices", "16")``).
    threads
        PyAV only: encoder threads (0: FFmpeg chooses).
    """
    label: str
    library: str
    codec: str
    pix_fmt: str = "bgr24"
    options: tuple[tuple[str, str], ...] = ()
    threads: int = 1

    def __post_init__(self) -> None:
        if self.library not in LIBRARIES:
            raise FacelabError(f"is {self.library!r}; expected one of {', '.join(LIBRARIES)}",
                               field="library")
        if self.library == "opencv" and len(self.codec) != 4:
            raise FacelabError(f"is {self.codec!r}; OpenCV needs a four-character code",
                               field="codec")
        if self.threads < 0:
            raise FacelabError(f"is {self.threads}; expected 0 (automatic) or more",
                               field="threads")


#: HuffYUV as OpenCV writes it (RGB32, left prediction): the demo lab's codec until now.
HUFFYUV = VideoCodec("huffyuv", library="opencv", codec="HFYU")
#: FFV1 as ``facelab record`` wrote it until now (OpenCV: one slice, so one decoding thread).
FFV1_OPENCV = VideoCodec("ffv1-opencv", library="opencv", codec="FFV1")
#: FFV1 version 3, 16 slices (decoded in parallel), Golomb-Rice coder, slice CRCs, intra only.
FFV1_SLICED = VideoCodec("ffv1-16-slices", library="pyav", codec="ffv1", pix_fmt="bgr0",
                         options=(("level", "3"), ("slices", "16"), ("slicecrc", "1"),
                                  ("coder", "0"), ("context", "0"), ("g", "1")), threads=2)
#: The encoding facelab writes (see the module docstring for the measurements behind it).
LOSSLESS = HUFFYUV


class LosslessVideoWriter:
    """Writes BGR frames to one lossless video file; :meth:`close` checks and publishes it.

    Parameters
    ----------
    path
        The video file to write (its suffix picks the container: ``.mkv``).
    fps
        Frame rate, Hz.
    codec
        The encoding (default :data:`LOSSLESS`).
    atomic
        True: write a temporary file beside ``path`` and rename it onto ``path`` when
        :meth:`close` has found every frame in it; nothing is left on failure. False: write
        ``path`` itself as frames come (a killed process leaves the frames written so far).

    The frame size is the first frame's; every later frame must have it. Use as a context
    manager, or call :meth:`close` (success) or :meth:`abort` (discard) yourself.
    """

    def __init__(self, path: str | PathLike, *, fps: float, codec: VideoCodec = LOSSLESS,
                 atomic: bool = True) -> None:
        if not fps > 0:
            raise FacelabError(f"is {fps}; expected a positive frame rate", field="fps")
        self.path, self.fps, self.codec = Path(path), float(fps), codec
        self.frames_written = 0
        self.size: tuple[int, int] | None = None          # (width, height) of the first frame
        self._stack: contextlib.ExitStack | None = contextlib.ExitStack()
        try:
            self._target = (self._stack.enter_context(atomic_path(self.path)) if atomic
                            else self.path)
            if not atomic:
                self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise FacelabError(f"cannot be written ({_describe(error)})", path=self.path) \
                from None
        self._sink: _OpenCVSink | _PyAVSink | None = None

    def write(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) BGR uint8 frame."""
        if self._stack is None:
            raise FacelabError("is closed; no more frames can be written", path=self.path)
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise FacelabError(f"frame {self.frames_written} has shape {frame.shape} and dtype "
                               f"{frame.dtype}; expected (H, W, 3) uint8 BGR", path=self.path)
        size = (frame.shape[1], frame.shape[0])
        if self._sink is None:
            self.size = size
            self._sink = self._open(size)
        elif size != self.size:
            width, height = self.size or size
            raise FacelabError(f"frame {self.frames_written} is {size[0]}×{size[1]}; the video "
                               f"is {width}×{height}", path=self.path)
        try:
            self._sink.write(np.ascontiguousarray(frame))
        except Exception as error:  # noqa: BLE001 - FFmpeg's errors (disk full) vary by library
            raise FacelabError(f"frame {self.frames_written} cannot be written ({error})",
                               path=self.path) from None
        self.frames_written += 1

    def _open(self, size: tuple[int, int]) -> _OpenCVSink | _PyAVSink:
        if self.codec.library == "opencv":
            return _OpenCVSink(self._target, self.path, self.fps, size, self.codec)
        return _PyAVSink(self._target, self.path, self.fps, size, self.codec)

    def close(self) -> int:
        """Finish the file, check that it holds every frame written, publish it; the frame count.

        Raises
        ------
        FacelabError
            When no frame was written, or the file holds fewer frames than were written (a
            full disk); with ``atomic`` nothing is left at ``path`` then.
        """
        if self._stack is None:
            return self.frames_written
        try:
            sink, self._sink = self._sink, None
            if sink is not None:
                sink.close()
            if not self.frames_written:
                raise FacelabError("no frame was written", path=self.path)
            found = count_frames(self._target)
            if found != self.frames_written:
                raise FacelabError(f"holds {found} of the {self.frames_written} frames "
                                   f"written (is the disk full?)", path=self.path)
        except BaseException as error:
            self._discard(error)
            raise
        stack, self._stack = self._stack, None
        try:
            stack.close()                                  # the rename
        except OSError as error:
            raise FacelabError(f"cannot be written ({_describe(error)})", path=self.path) \
                from None
        return self.frames_written

    def abort(self) -> None:
        """Stop writing; with ``atomic`` the temporary file is removed and ``path`` left as it was."""
        if self._stack is not None:
            self._discard(FacelabError("aborted", path=self.path))

    def _discard(self, error: BaseException) -> None:
        sink, self._sink = self._sink, None
        if sink is not None:
            with contextlib.suppress(Exception):
                sink.close()
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.__exit__(type(error), error, error.__traceback__)   # removes the temporary file

    def __enter__(self) -> LosslessVideoWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        if error is None:
            self.close()
        else:
            self._discard(error)


def _describe(error: OSError) -> str:
    """``"Permission denied: /data/x"``: what went wrong and where."""
    what = error.strerror or str(error)
    return f"{what}: {error.filename}" if error.filename else what


class _OpenCVSink:
    def __init__(self, target: Path, path: Path, fps: float, size: tuple[int, int],
                 codec: VideoCodec) -> None:
        # cv2's stubs lack VideoWriter_fourcc (it is there at run time, as in every OpenCV 4)
        fourcc = cv2.VideoWriter_fourcc(*codec.codec)  # type: ignore[attr-defined]
        self.writer = cv2.VideoWriter(str(target), fourcc, fps, size)
        if not self.writer.isOpened():
            self.writer.release()
            raise FacelabError(f"cannot be written: OpenCV cannot open a {codec.codec} writer "
                               f"for it", path=path)

    def write(self, frame: np.ndarray) -> None:
        self.writer.write(frame)           # drops a frame silently on failure: close() counts

    def close(self) -> None:
        self.writer.release()


class _PyAVSink:
    def __init__(self, target: Path, path: Path, fps: float, size: tuple[int, int],
                 codec: VideoCodec) -> None:
        import av  # deferred: optional dependency (PyAV), needed only by PyAV encodings

        self._av = av
        try:
            self.container = av.open(str(target), "w")
        except (av.FFmpegError, OSError) as error:
            raise FacelabError(f"cannot be written ({error})", path=path) from None
        try:
            if av.Codec(codec.codec, "w").type != "video":
                raise ValueError(f"{codec.codec!r} is not a video encoder")
            stream = self.container.add_stream(
                codec.codec, rate=Fraction(fps).limit_denominator(1001),
                options=dict(codec.options))
            if not isinstance(stream, av.VideoStream):
                raise ValueError(f"{codec.codec!r} is not a video encoder")
            stream.width, stream.height = size
            stream.pix_fmt = codec.pix_fmt
            stream.codec_context.thread_count = codec.threads
        except (av.FFmpegError, ValueError) as error:
            self.container.close()
            raise FacelabError(f"cannot be written as {codec.label} ({error})", path=path) \
                from None
        self.stream = stream

    def write(self, frame: np.ndarray) -> None:
        for packet in self.stream.encode(self._av.VideoFrame.from_ndarray(frame, format="bgr24")):
            self.container.mux(packet)

    def close(self) -> None:
        try:
            for packet in self.stream.encode():
                self.container.mux(packet)
        finally:
            self.container.close()


def write_video(path: str | PathLike, frames, *, fps: float, codec: VideoCodec = LOSSLESS) -> int:
    """Write ``frames`` (an iterable of (H, W, 3) BGR uint8) to ``path`` atomically; the count."""
    with LosslessVideoWriter(path, fps=fps, codec=codec) as writer:
        for frame in frames:
            writer.write(frame)
    return writer.frames_written


def count_frames(path: str | PathLike) -> int:
    """Frames of a video, counted exactly: its video packets (PyAV), else by decoding (OpenCV).

    Raises
    ------
    FacelabError
        When the file cannot be opened as a video.
    """
    path = Path(path)
    try:
        import av  # deferred: optional dependency (PyAV); OpenCV counts without it
    except ImportError:
        return _count_by_decoding(path)
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise FacelabError("has no video stream", path=path)
            return sum(1 for packet in container.demux(container.streams.video[0])
                       if packet.size)
    except av.FFmpegError as error:
        raise FacelabError(f"cannot be read as a video ({error})", path=path) from None


def _count_by_decoding(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise FacelabError("cannot be opened by OpenCV as a video", path=path)
        count = 0
        while capture.grab():
            count += 1
        return count
    finally:
        capture.release()
