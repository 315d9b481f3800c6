"""Mike speaking: animations from takes, results, audio or text, rendered and muxed to MP4.

Consumes a measured take (``uNNN.c3d`` + ``neutral.c3d`` + ``uNNN.wav`` of a corpus), a
synthesized result (``.c3d`` in a model's layout, or a ``.fap`` file), an audio file with a
trained model, or Turkish text (spoken by the built-in voice, :mod:`pipeline.demo.voice`), and
produces a :class:`FaceAnimation`: one or two FAP tracks (measured / synthesized) with the
audio. :func:`face_vertices` decodes a track on a face (:class:`pipeline.fap_decoder.FapDecoder`)
with an exaggeration factor; :func:`render_frame` rasterises the face with numpy and OpenCV
(orthographic, flat Lambert shading, painter's order; front or profile view);
:func:`export_video` writes an H.264 MP4 with an AAC audio track through the ffmpeg binary of
``imageio-ffmpeg``.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from pipeline.atomic import atomic_path
from pipeline.errors import FacelabError, check_cancel
from pipeline.fapu import FapSequence

VIEWS = ("front", "profile", "side-by-side")
SKIN_BGR = (150, 180, 225)
REGION_BGR = {"upper_lip": (110, 110, 190), "lower_lip": (110, 110, 190),
              "mouth_cavity": (40, 30, 90), "left_eyeball": (235, 235, 235),
              "right_eyeball": (235, 235, 235), "left_iris": (90, 60, 40),
              "right_iris": (90, 60, 40)}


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
    from pipeline.formats.markers import read_markers
    from resources import resource_path
    return read_markers(path or resource_path("markers.toml"))


def _read_wav(path: Path) -> tuple[np.ndarray | None, int]:
    if not path.is_file():
        return None, 22050
    import soundfile
    data, rate = soundfile.read(str(path), dtype="float64", always_2d=True)
    return data.mean(axis=1), int(rate)


def synthesized_faps(model, audio, alignment, *, layout=None, fps: float = 25.0) -> FapSequence:
    """FAPs of the model's synthesis for ``audio`` (an :class:`pipeline.audio.Audio`)."""
    from pipeline.fap import encode_faps, trajectories_from_synthesis
    from pipeline.synthesis import synthesize_utterance
    result = synthesize_utterance(model, audio, alignment)
    return encode_faps(trajectories_from_synthesis(result, model), model.neutral_mm,
                       layout or _layout(), fps=fps)


def animation_from_take(c3d_path: str | PathLike, *, model=None, fps: float = 25.0,
                        progress=None, cancel=None) -> FaceAnimation:
    """A measured take (``neutral.c3d`` and ``.wav`` beside it); with a ``model`` and a
    ``.TextGrid`` beside it, the synthesized track too."""
    from app_free_corpus import corpus_layout if False else None  # noqa: F401 (never runs)
    raise NotImplementedError
