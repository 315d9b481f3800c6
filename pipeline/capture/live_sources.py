"""Live capture sources: what the Record tab previews and records from, chosen by the user.

Consumes a :class:`CaptureChoice` (a recorded take played as a virtual camera pair and microphone,
two cameras, or one side-by-side camera, with a sounddevice input); produces the camera and
microphone sources of :mod:`pipeline.capture.sources` for a recorder or a preview, a camera tap
that keeps the latest frame (:class:`TapCamera`) and the preview's own looping sources
(:class:`LiveSources`, with the microphone level in dBFS).
"""
from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

import numpy as np

from pipeline.capture.sources import (
    AudioBlock,
    AudioSource,
    CameraSource,
    FrameRead,
    OpenCVCamera,
    SoundDeviceMicrophone,
    VirtualTake,
)
from pipeline.core.errors import FacelabError

log = logging.getLogger(__name__)

VIRTUAL, PAIR, SIDE_BY_SIDE = "virtual", "pair", "side_by_side"


@dataclass(frozen=True)
class CaptureChoice:
    """What to record from: ``mode`` (virtual take, two cameras, one side-by-side camera),
    camera indices, the sounddevice input (None = default) and the virtual take folder."""
    mode: str = VIRTUAL
    left: int = 0
    right: int = 1
    audio: int | None = None
    take: str = ""
    fps: float = 30.0

    def make_sources(self, *, realtime: bool = True) -> tuple[tuple[CameraSource, ...], AudioSource]:
        """(cameras, microphone) for a recorder or a preview."""
        if self.mode == VIRTUAL:
            if not self.take:
                raise FacelabError("no take is chosen to play as the virtual camera", field="take")
            take = VirtualTake(self.take, realtime=realtime)
            return take.cameras(), take.microphone()
        microphone = SoundDeviceMicrophone(self.audio)
        if self.mode == SIDE_BY_SIDE:
            return (OpenCVCamera(self.left, width=1280, fps=self.fps),), microphone
        if self.left == self.right:
            raise FacelabError(f"left and right are both camera {self.left}", field="cameras")
        return (OpenCVCamera(self.left, fps=self.fps), OpenCVCamera(self.right, fps=self.fps)), microphone


def split_pair(frames) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) of two frames, or of one side-by-side frame."""
    if len(frames) == 1:
        half = frames[0].shape[1] // 2
        return frames[0][:, :half], frames[0][:, half:2 * half]
    return frames[0], frames[1]


class TapCamera:
    """A camera source that keeps a copy of the latest frame it delivered, for the preview."""

    def __init__(self, camera: CameraSource) -> None:
        self.camera, self.name = camera, camera.name
        self._latest: np.ndarray | None = None
        self._lock = threading.Lock()

    @property
    def ended(self) -> bool:
        return self.camera.ended

    def open(self) -> None:
        self.camera.open()

    def read(self) -> FrameRead:
        ok, frame, t = self.camera.read()
        if ok:
            with self._lock:
                self._latest = frame
        return ok, frame, t

    def latest(self) -> np.ndarray | None:
        with self._lock:
            return self._latest

    def close(self) -> None:
        self.camera.close()


class LiveSources:
    """Sources the preview reads itself while nothing is recorded; a played take loops."""

    def __init__(self, choice: CaptureChoice) -> None:
        self.choice = choice
        self.level_dbfs = -math.inf
        self._cameras: tuple[CameraSource, ...] = ()
        self._microphone: AudioSource | None = None

    def open(self) -> None:
        self._cameras, microphone = self.choice.make_sources(realtime=True)
        self._microphone = microphone
        for camera in self._cameras:
            camera.open()
        try:
            microphone.start(self._on_block)
        except FacelabError as error:      # preview without audio; recording will say why
            log.info("Preview without audio: %s", error)
            self._microphone = None

    def _on_block(self, block: AudioBlock) -> None:
        rms = float(np.sqrt(np.mean(np.square(block.samples, dtype=np.float64))))
        self.level_dbfs = 20 * math.log10(rms) if rms > 0 else -math.inf

    def read_pair(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The next (left, right) frame pair; None when a camera gave none (a played take that
        ran out then starts again)."""
        frames = []
        for camera in self._cameras:
            ok, frame, _ = camera.read()
            if not ok or frame is None:
                if camera.ended:            # the played take ran out: play it again
                    self.close()
                    self.open()
                return None
            frames.append(frame)
        return split_pair(frames)

    def close(self) -> None:
        for camera in self._cameras:
            camera.close()
        if self._microphone is not None:
            self._microphone.stop()
        self._cameras, self._microphone = (), None
