"""Mike speaking: animations from takes, results, audio or text, rendered and muxed to MP4.

Consumes a measured take (``uNNN.c3d`` + ``neutral.c3d`` + ``uNNN.wav`` of a corpus), a
synthesized result (``.c3d`` in a model's layout, or a ``.fap`` file), an audio file with a
trained model (Turkish text goes through :mod:`pipeline.speech.tts`, which uses
:func:`speech_alignment` and :func:`synthesized_faps` here), and produces a
:class:`FaceAnimation`: one or two FAP tracks (measured / synthesized) with the audio.
:func:`face_vertices` decodes a track on a face (:class:`pipeline.mpeg4.fap_decoder.FapDecoder`)
with an exaggeration factor; :func:`frames_between` interpolates decoded frames at a
playback clock's time; :func:`render_frame` rasterises the face with numpy and OpenCV
(orthographic, flat Lambert shading, painter's order; front or profile view);
:func:`export_video` writes an H.264 MP4 with an AAC audio track through the ffmpeg binary of
``imageio-ffmpeg``.
"""
from __future__ import annotations

import queue
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import IO

import cv2
import imageio_ffmpeg
import numpy as np
import soundfile

from pipeline.codebook.synthesis import synthesize_utterance
from pipeline.core.atomic import atomic_path
from pipeline.core.audio import load_audio
from pipeline.core.errors import CancelFn, FacelabError, ProgressFn, check_cancel
from pipeline.formats.common import load_toml
from pipeline.formats.fap import read_fap
from pipeline.formats.faps import FapSequence
from pipeline.formats.markers import read_markers
from pipeline.formats.textgrid import Alignment, Interval, read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.mpeg4.face_model import load_mike, triangle_colors_rgb
from pipeline.mpeg4.fap_decoder import FapDecoder
from pipeline.mpeg4.fap_encoder import encode_faps, trajectories_from_synthesis
from resources import resource_path

VIEWS = ("front", "profile", "side-by-side")


@dataclass(frozen=True)
class FaceAnimation:
    """What the Face tab plays.

    Attributes
    ----------
    tracks : label (``"measured"``, ``"synthesized"``) → FAP sequence.
    samples : (n,) float audio in [-1, 1], or None.
    rate_hz : audio sample rate, Hz.
    title : what it is, for the window.
    """
    tracks: dict[str, FapSequence]
    samples: np.ndarray | None
    rate_hz: int
    title: str

    @property
    def duration_s(self) -> float:
        """Longest of the audio and the tracks, s."""
        times = [(s.n_frames - 1) / s.fps for s in self.tracks.values() if s.n_frames]
        if self.samples is not None:
            times.append(len(self.samples) / self.rate_hz)
        return float(max(times, default=0.0))


# --- sources -------------------------------------------------------------------------------
def _layout(path=None):
    return read_markers(path or resource_path("markers.toml"))


def _read_wav(path: Path) -> tuple[np.ndarray | None, int]:
    if not path.is_file():
        return None, 22050
    data, rate = soundfile.read(str(path), dtype="float64", always_2d=True)
    return data.mean(axis=1), int(rate)


def synthesized_faps(model, audio, alignment, *, layout=None, fps: float = 25.0) -> FapSequence:
    """FAPs of the model's synthesis for ``audio`` (an :class:`pipeline.core.audio.Audio`)."""
    result = synthesize_utterance(model, audio, alignment)
    return encode_faps(trajectories_from_synthesis(result, model), model.neutral_mm,
                       layout or _layout(), fps=fps)


def _corpus_layout(c3d: Path):
    """The marker layout of the corpus ``c3d`` sits in (FORMATS.md §6), else the shipped one."""
    folder = c3d.resolve().parent
    for _ in range(3):
        if (folder / "corpus.toml").is_file():
            data = load_toml(folder / "corpus.toml", kind="corpus")
            return _layout(folder / str(data.get("markers", "markers.toml")))
        folder = folder.parent
    return _layout()


def animation_from_take(c3d_path: str | PathLike, *, model=None, fps: float = 25.0,
                        progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> FaceAnimation:
    """A measured take: ``uNNN.c3d`` with ``neutral.c3d`` and ``uNNN.wav`` beside it.

    With a ``model`` and a ``uNNN.TextGrid`` beside the take, the model's synthesis for the
    take's audio is added as the ``synthesized`` track (measured and synthesized side by side).
    """
    path = Path(c3d_path)
    neutral = path.parent / "neutral.c3d"
    if not neutral.is_file():
        raise FacelabError("has no neutral.c3d beside it (the neutral face the FAPs are "
                           "measured from)", path=path)
    layout = _corpus_layout(path)
    tracks = {"measured": encode_faps(read_c3d(path), read_c3d(neutral), layout, fps=fps)}
    if progress is not None:
        progress(0.4, "measured FAPs")
    check_cancel(cancel)
    samples, rate = _read_wav(path.with_suffix(".wav"))
    grid = path.with_suffix(".TextGrid")
    if model is not None and samples is not None and grid.is_file():
        tracks["synthesized"] = synthesized_faps(model, load_audio(path.with_suffix(".wav")),
                                                 read_textgrid(grid), layout=layout, fps=fps)
    if progress is not None:
        progress(1.0, "loaded")
    return FaceAnimation(tracks, samples, rate, path.stem)


def animation_from_result(path: str | PathLike, *, model=None, audio_path=None,
                          fps: float = 25.0) -> FaceAnimation:
    """A synthesized result: a ``.fap`` file, or a ``.c3d`` of ``facelab synthesize`` (needs the
    ``model`` for its neutral face). The audio is ``audio_path`` or a ``.wav`` of the same stem."""
    path = Path(path)
    if path.suffix.lower() == ".fap":
        seq, _ = read_fap(path)
    elif path.suffix.lower() == ".c3d":
        if model is None:
            raise FacelabError("a synthesized .c3d needs its model (for the neutral face)",
                               path=path)
        seq = encode_faps(read_c3d(path), model.neutral_mm, _layout(), fps=fps)
    else:
        raise FacelabError(f"result format {path.suffix!r} is not .fap or .c3d", path=path)
    wav = Path(audio_path) if audio_path else path.with_suffix(".wav")
    samples, rate = _read_wav(wav)
    return FaceAnimation({"synthesized": seq}, samples, rate, path.stem)


def animation_from_audio(audio_path: str | PathLike, model, *, alignment=None,
                         fps: float = 25.0) -> FaceAnimation:
    """Synthesize from speech: ``alignment`` or the ``.TextGrid`` beside the audio."""
    path = Path(audio_path)
    if alignment is None:
        grid = path.with_suffix(".TextGrid")
        if not grid.is_file():
            raise FacelabError("has no .TextGrid beside it: give its phone alignment", path=path)
        alignment = read_textgrid(grid)
    seq = synthesized_faps(model, load_audio(path), alignment, fps=fps)
    samples, rate = _read_wav(path)
    return FaceAnimation({"synthesized": seq}, samples, rate, path.stem)


def speech_alignment(speech):
    """An :class:`~pipeline.formats.textgrid.Alignment` from a voice's tr29 phone timings."""
    phones = tuple(Interval(p.start_s, p.end_s, p.label) for p in speech.phones)
    words = tuple(Interval(w.start_s, w.end_s, w.text) for w in speech.words)
    return Alignment(phones=phones, words=words, duration_s=speech.duration_s)


# --- decoding ------------------------------------------------------------------------------
def face_vertices(decoder, seq: FapSequence, *, exaggeration: float = 1.0) -> np.ndarray:
    """(T, V, 3) vertices of ``decoder``'s face for ``seq``, displacements × ``exaggeration``."""
    vertices = decoder.deform(seq.values, mask=seq.mask)
    neutral = decoder.neutral_mm[None]
    return neutral + float(exaggeration) * (vertices - neutral)


def frame_at(seq: FapSequence, time_s: float) -> int:
    """Index of the frame shown at ``time_s`` (nearest, clipped)."""
    return int(np.clip(round(float(time_s) * seq.fps), 0, max(seq.n_frames - 1, 0)))


def frames_between(frames: np.ndarray, fps: float, time_s: float,
                   out: np.ndarray | None = None) -> np.ndarray:
    """``frames`` at ``time_s``, linearly interpolated between the two frames around it.

    For playback at a display rate other than the FAP rate: the face shown at the clock's time
    instead of the nearest frame's (which is up to half a frame, 20 ms at 25 fps, off).

    Parameters
    ----------
    frames : (T, ...) float, frame k at k / fps seconds (vertex displacements, (T, V, 3) mm).
    fps : frame rate, Hz.
    time_s : time, s; clipped to [0, (T - 1) / fps].
    out : optional (...) array to write the result into (no allocation per call).

    Returns
    -------
    (...) float: ``(1 - w) · frames[k] + w · frames[k + 1]`` with ``k + w = time_s · fps``.
    """
    last = len(frames) - 1
    x = min(max(float(time_s) * float(fps), 0.0), float(max(last, 0)))
    k = min(int(x), max(last - 1, 0))
    w = x - k if last > 0 else 0.0
    if out is None:
        out = np.empty(frames.shape[1:], dtype=float)
    if w == 0.0:
        out[...] = frames[k]
    else:
        np.multiply(frames[k], 1.0 - w, out=out)
        out += w * frames[k + 1]
    return out


# --- rendering -----------------------------------------------------------------------------
def vertex_colors(face) -> np.ndarray:
    """(F, 3) float BGR triangle colours: :func:`pipeline.mpeg4.face_model.triangle_colors_rgb`."""
    return triangle_colors_rgb(face)[:, ::-1].astype(float)


def _camera(face, view: str, size: tuple[int, int], scale: float | None, ss: int):
    """(image-x axis, sign, pixels per mm, centre mm, to-viewer unit vector) of a view."""
    neutral = np.asarray(face.vertices_mm)
    axis, sign = (0, 1.0) if view == "front" else (2, -1.0)
    span = max(np.ptp(neutral[:, axis]), np.ptp(neutral[:, 1])) * 1.1
    k = (scale or min(size) / span) * ss
    centre = (neutral.max(0) + neutral.min(0)) / 2
    to_viewer = np.zeros(3)
    to_viewer[2 if view == "front" else 0] = 1.0
    return axis, sign, k, centre, to_viewer


def render_frame(vertices_mm: np.ndarray, face, *, view: str = "front",
                 size: tuple[int, int] = (480, 480), colors: np.ndarray | None = None,
                 scale: float | None = None) -> np.ndarray:
    """Rasterise the face: (H, W, 3) uint8 BGR.

    Orthographic camera looking at the face (``front``: from +z; ``profile``: from the face's
    own left, +x), flat Lambert shading with a light from the viewer and above, triangles
    drawn far to near (painter's algorithm, back faces culled), 2×
    supersampled and area-averaged down. ``colors`` is (F, 3) BGR per triangle (default the
    face's display colours, :func:`pipeline.mpeg4.face_model.triangle_colors_rgb`); ``scale`` is
    pixels per mm (default: fit the face's neutral head).
    """
    if view not in ("front", "profile"):
        raise FacelabError(f"view is {view!r}; expected 'front' or 'profile'", field="view")
    w, h = size
    ss = 2
    v = np.asarray(vertices_mm, dtype=float)
    axis, sign, k, centre, to_viewer = _camera(face, view, size, scale, ss)
    tri = np.asarray(face.triangles)
    p = v[tri]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    light = to_viewer * 0.85 + np.array([0.0, 0.45, 0.0])
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.abs(normal @ light)
    colors = vertex_colors(face) if colors is None else np.asarray(colors, dtype=float)
    depth = p[:, :, 2 if view == "front" else 0].mean(axis=1)
    keep = normal @ to_viewer >= -0.05     # back faces: hidden, or behind the open back
    order = np.flatnonzero(keep)[np.argsort(depth[keep], kind="stable")]
    # fixed point with 3 fractional bits (cv2 shift) in the supersampled image
    u = sign * (v[:, axis] - centre[axis]) * k + w * ss / 2
    r = -(v[:, 1] - centre[1]) * k + h * ss / 2
    corners = np.round(np.stack([u, r], axis=1) * 8).astype(np.int32)[tri[order]]
    shaded = np.clip(colors[order] * shade[order, None], 0, 255).tolist()
    image = np.full((h * ss, w * ss, 3), 40, np.uint8)
    fill = cv2.fillConvexPoly
    for polygon, color in zip(corners, shaded):
        fill(image, polygon, color, cv2.LINE_8, 3)
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)


def render_view(vertices: dict[str, np.ndarray], face, *, view: str = "front",
                size: tuple[int, int] = (480, 480), colors=None) -> np.ndarray:
    """One frame of every track, side by side (``side-by-side``: front and profile of each)."""
    if view not in VIEWS:
        raise FacelabError(f"view is {view!r}; expected one of {', '.join(VIEWS)}", field="view")
    views = ("front", "profile") if view == "side-by-side" else (view,)
    tiles = []
    for label, verts in vertices.items():
        for one in views:
            tile = render_frame(verts, face, view=one, size=size, colors=colors)
            cv2.putText(tile, f"{label} {one}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (230, 230, 230), 1, cv2.LINE_AA)
            tiles.append(tile)
    return np.concatenate(tiles, axis=1)


# --- export --------------------------------------------------------------------------------
def ffmpeg_exe() -> str:
    """The ffmpeg binary shipped by ``imageio-ffmpeg``."""
    return imageio_ffmpeg.get_ffmpeg_exe()


#: x264 settings of the export: constant quality (CRF 20) with a fast preset. Measured on
#: 1920×480 side-by-side frames on 2 busy cores: ``superfast`` encodes 102 frames/s,
#: ``veryfast`` 57 and the default ``medium`` about 20; superfast files are about 3× larger
#: than veryfast's, still only about 1.3 Mbit/s.
X264_PARAMS = ("-preset", "superfast", "-crf", "20")


class _Encoder:
    """Frames to the ffmpeg binary (H.264 + the audio as AAC) from a worker thread.

    :meth:`put` queues a (H, W, 3) uint8 BGR frame and returns at once unless ``depth`` frames
    wait; the thread writes them to ffmpeg's stdin (the write releases the GIL), so rendering
    and encoding overlap. :meth:`finish` waits for ffmpeg and raises a :class:`FacelabError`
    with its message if it failed; ``abort=True`` stops it instead.
    """

    def __init__(self, target: Path, frame_size: tuple[int, int], *, fps: float,
                 audio_path: str | None, log_path: Path, depth: int = 8) -> None:

        width, height = frame_size
        command = [ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error", "-y",
                   "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{width}x{height}",
                   "-r", f"{fps:.6g}", "-i", "-"]
        if audio_path:
            command += ["-i", audio_path, "-map", "0:v:0", "-map", "1:a:0", "-c:a", "aac"]
        command += ["-c:v", "libx264", *X264_PARAMS, "-pix_fmt", "yuv420p", str(target)]
        self.log_path = log_path
        self.log = open(log_path, "wb")
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE,
                                        stdout=subprocess.DEVNULL, stderr=self.log)
        assert self.process.stdin is not None       # set by Popen: stdin was asked for as a PIPE
        self.to_ffmpeg: IO[bytes] = self.process.stdin
        self.queue: queue.Queue = queue.Queue(maxsize=depth)
        self.failed = False
        self.thread = threading.Thread(target=self._run, name="facelab-video-encoder",
                                       daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (frame := self.queue.get()) is not None:
            if not self.failed:
                try:
                    self.to_ffmpeg.write(np.ascontiguousarray(frame).data)
                except (BrokenPipeError, OSError):
                    self.failed = True         # ffmpeg quit: finish() reports why

    def put(self, frame: np.ndarray) -> None:
        if self.failed:
            self.finish()
        self.queue.put(frame)

    def finish(self, *, abort: bool = False) -> None:
        if self.thread.is_alive():
            if abort:
                self.failed = True
            self.queue.put(None)
            self.thread.join()
        try:
            self.to_ffmpeg.close()
        except OSError:
            self.failed = True
        if abort:
            self.process.kill()
        code = self.process.wait()
        self.log.close()
        if code != 0 and not abort:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
            raise FacelabError(f"ffmpeg failed while encoding (exit {code}): "
                               f"{lines[0] if lines else 'no message'}")


def export_video(animation: FaceAnimation, out_path: str | PathLike, *, face=None,
                 view: str = "front", exaggeration: float = 1.0, fps: float | None = None,
                 size: tuple[int, int] = (480, 480),
                 progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> Path:
    """Render every frame of ``animation`` on ``face`` (default Mike) and write an MP4.

    Frames are rendered on the calling thread (:func:`render_view`) while a worker thread
    feeds them to the ffmpeg binary of imageio-ffmpeg (H.264, :data:`X264_PARAMS`, 4:2:0; the
    audio as AAC).

    Parameters
    ----------
    animation : the tracks (all drawn side by side) and the audio (muxed as AAC).
    out_path : the ``.mp4`` to write (atomically; nothing is left on error or cancel).
    view : ``front``, ``profile`` or ``side-by-side``.
    exaggeration : scales the displacements from the neutral face.
    fps : video frame rate, Hz; default the first track's.
    size : (width, height) of one tile, pixels (even numbers, for H.264's 4:2:0).

    Returns
    -------
    The written path.
    """

    if view not in VIEWS:
        raise FacelabError(f"view is {view!r}; expected one of {', '.join(VIEWS)}", field="view")
    if not animation.tracks:
        raise FacelabError("the animation has no FAP track to render", field=animation.title)
    if size[0] % 2 or size[1] % 2:
        raise FacelabError(f"frame size {size} must be even for H.264", field="size")
    face = face or load_mike()
    decoder = FapDecoder(face)
    first = next(iter(animation.tracks.values()))
    fps = float(fps or first.fps)
    n = int(np.floor(animation.duration_s * fps + 1e-9)) + 1
    verts = {k: face_vertices(decoder, s, exaggeration=exaggeration)
             for k, s in animation.tracks.items()}
    colors = vertex_colors(face)
    out = Path(out_path)
    with tempfile.TemporaryDirectory(prefix="facelab-video-") as tmp, atomic_path(out) as target:
        wav = None
        if animation.samples is not None and len(animation.samples):
            wav = str(Path(tmp) / "audio.wav")
            soundfile.write(wav, np.clip(animation.samples, -1, 1), animation.rate_hz)
        encoder, finished = None, False
        try:
            for i in range(n):
                check_cancel(cancel)
                t = i / fps
                frame = render_view({k: v[frame_at(animation.tracks[k], t)]
                                     for k, v in verts.items()}, face, view=view, size=size,
                                    colors=colors)
                if encoder is None:
                    encoder = _Encoder(target, (frame.shape[1], frame.shape[0]), fps=fps,
                                       audio_path=wav, log_path=Path(tmp) / "ffmpeg.log")
                encoder.put(frame)
                if progress is not None and (i % 10 == 0 or i == n - 1):
                    progress((i + 1) / n, f"frame {i + 1}/{n}")
            finished = True
        finally:
            if encoder is not None:
                encoder.finish(abort=not finished)
    return out
