"""Audio loading and resampling for the speech front end, and the per-frame feature product.

Consumes a mono WAV (or any file libsndfile reads: PCM 16/24/32-bit or float; FORMATS.md §3
and §6) at any sample rate; produces an :class:`Audio`: float64 samples in [-1, 1] resampled
to the analysis rate (16 kHz by default, the paper's section 3.2) with
``scipy.signal.resample_poly`` at the exact rational ratio (22 050 Hz → 16 000 Hz is
320/441). The fraction of samples at full scale is measured on the file's own samples,
before resampling; more than :data:`CLIP_WARN_FRACTION` of them gives a Python warning
(:class:`ClippingWarning`), since clipped speech distorts the LPC spectrum.

:class:`Features` is what the feature extractors (``pipeline.speech.lsf``, ``pipeline.speech.mfcc``)
produce: one row of values per analysis frame, with the frame centre times.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
import soundfile
from scipy.signal import resample_poly

from pipeline.core.errors import FacelabError

#: The analysis sample rate of the paper (section 3.2), Hz.
ANALYSIS_RATE_HZ = 16000
#: A sample with ``|x| >= CLIP_LEVEL`` counts as clipped (int16 full scale is 32767/32768).
CLIP_LEVEL = 1.0 - 1.5 / 32768.0
#: More than this fraction of clipped samples gives a :class:`ClippingWarning`.
CLIP_WARN_FRACTION = 0.001
#: Sample rates an audio file may have, Hz (a header saying 1 Hz would make resampling to
#: 16 kHz allocate 16 000 times the file's samples).
MIN_RATE_HZ, MAX_RATE_HZ = 4000, 384000
#: Longest audio file read, seconds (4 hours).
MAX_DURATION_S = 4 * 3600.0
#: Bytes per sample of the uncompressed sample formats, to check a header's count against the file.
_SAMPLE_BYTES = {"PCM_S8": 1, "PCM_U8": 1, "PCM_16": 2, "PCM_24": 3, "PCM_32": 4, "FLOAT": 4,
                 "DOUBLE": 8, "ULAW": 1, "ALAW": 1}


class ClippingWarning(UserWarning):
    """The audio has many samples at full scale: the recording level was too high."""


@dataclass(frozen=True)
class Audio:
    """Mono audio at the analysis rate.

    Attributes
    ----------
    samples : (n,) float64 samples, full scale ±1
    rate_hz : sample rate of ``samples``, Hz
    path : the file it was read from, or None for audio made in memory
    clipped_fraction : fraction of the file's samples (before resampling) at full scale
    """
    samples: np.ndarray
    rate_hz: int
    path: Path | None = None
    clipped_fraction: float = 0.0

    @property
    def duration_s(self) -> float:
        """Length of the audio, s."""
        return self.samples.shape[0] / self.rate_hz


@dataclass(frozen=True)
class Features:
    """Per-frame acoustic features.

    Attributes
    ----------
    times_s : (F,) frame centre times, s, on the audio clock (t = 0 at the first sample)
    values : (F, D) one feature vector per frame (LSFs in radians for ``kind="lsf"``)
    kind : ``"lsf"`` or ``"mfcc"``: names the columns ``lsf1 ... lsfD`` / ``mfcc1 ... mfccD``
    """
    times_s: np.ndarray
    values: np.ndarray
    kind: str

    def __post_init__(self) -> None:
        if self.times_s.ndim != 1 or self.values.ndim != 2 \
                or self.values.shape[0] != self.times_s.shape[0]:
            raise ValueError(f"Features: times_s {self.times_s.shape} and values "
                             f"{self.values.shape} must be (F,) and (F, D)")

    @property
    def column_names(self) -> tuple[str, ...]:
        """``("lsf1", ..., "lsfD")``: the CSV column names of ``values``."""
        return tuple(f"{self.kind}{k + 1}" for k in range(self.values.shape[1]))


def resample(samples: np.ndarray, *, from_hz: int, to_hz: int) -> np.ndarray:
    """Resample ``samples`` (n,) from ``from_hz`` to ``to_hz`` by polyphase filtering.

    The ratio is exact (``to_hz / gcd : from_hz / gcd``); scipy's default Kaiser window
    (β = 5) anti-aliasing filter is used. Returns float64 of length ``ceil(n * to / from)``.
    """
    from_hz, to_hz = _check_rate(from_hz, "from_hz"), _check_rate(to_hz, "to_hz")
    samples = np.asarray(samples, dtype=np.float64)
    if from_hz == to_hz or samples.shape[0] == 0:
        return samples.copy()

    g = math.gcd(from_hz, to_hz)
    return resample_poly(samples, to_hz // g, from_hz // g)


def _check_rate(rate, name: str) -> int:
    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or rate <= 0:
        raise FacelabError(f"{name} must be a positive whole number of Hz, got {rate!r}")
    return int(rate)


def check_audio_header(path: str | PathLike) -> tuple[int, int]:
    """Check what an audio file's header says before any sample is read.

    Returns
    -------
    (sample_rate_hz, n_samples)

    Raises
    ------
    FacelabError
        The file is missing or unreadable as audio, has more than one channel, holds no samples,
        has a rate outside :data:`MIN_RATE_HZ`–:data:`MAX_RATE_HZ`, lasts longer than
        :data:`MAX_DURATION_S`, or (uncompressed formats) declares more samples than it holds.
    """
    path = Path(path)
    if not path.is_file():
        raise FacelabError("audio file not found", path=path)
    try:
        info = soundfile.info(str(path))
        size = path.stat().st_size
    except (RuntimeError, soundfile.LibsndfileError, TypeError, ValueError, OSError) as exc:
        raise FacelabError(f"cannot read the audio: {exc}", path=path) from None
    if info.channels != 1:
        raise FacelabError(f"has {info.channels} channels; facelab needs mono audio", path=path)
    if info.frames <= 0:
        raise FacelabError("is empty (no samples)", path=path)
    if not MIN_RATE_HZ <= info.samplerate <= MAX_RATE_HZ:
        raise FacelabError(f"says its sample rate is {info.samplerate} Hz; facelab reads "
                           f"{MIN_RATE_HZ}–{MAX_RATE_HZ} Hz", path=path)
    if info.frames > MAX_DURATION_S * info.samplerate:
        raise FacelabError(f"says it holds {info.frames} samples ({info.frames / info.samplerate:.0f} s); "
                           f"facelab reads at most {MAX_DURATION_S:.0f} s", path=path)
    width = _SAMPLE_BYTES.get(info.subtype)
    if width is not None and info.frames * width > size:
        raise FacelabError(f"says it holds {info.frames} samples of {width} bytes, but the file has "
                           f"{size} bytes (cut short?)", path=path)
    return int(info.samplerate), int(info.frames)


def load_audio(path: str | PathLike, *, rate_hz: int | None = ANALYSIS_RATE_HZ) -> Audio:
    """Read a mono audio file and resample it to ``rate_hz``.

    Parameters
    ----------
    path
        A WAV file (any format libsndfile reads), one channel.
    rate_hz
        The sample rate to return, Hz (16 kHz, the paper's); None keeps the file's rate.

    Returns
    -------
    Audio
        Samples (n,) float64 at ``rate_hz``.

    Raises
    ------
    FacelabError
        The file is missing, unreadable, has more than one channel, holds no samples, or its
        header fails :func:`check_audio_header` (checked before the samples are read).

    Warns
    -----
    ClippingWarning
        More than 0.1 % of the samples are at full scale.
    """

    path = Path(path)
    if rate_hz is not None:
        rate_hz = _check_rate(rate_hz, "rate_hz")
    check_audio_header(path)
    try:
        data, file_rate = soundfile.read(str(path), dtype="float64", always_2d=True)
    except (RuntimeError, soundfile.LibsndfileError, TypeError, ValueError, MemoryError) as error:
        raise FacelabError(f"cannot read the audio: {error}", path=path) from None
    if data.shape[1] != 1:
        raise FacelabError(f"audio must be mono (one channel), this file has {data.shape[1]}",
                           path=path)
    if data.shape[0] == 0:
        raise FacelabError("the audio file holds no samples", path=path)
    samples = data[:, 0]
    if not np.all(np.isfinite(samples)):
        raise FacelabError("the audio holds NaN or infinite samples", path=path)
    clipped = float(np.count_nonzero(np.abs(samples) >= CLIP_LEVEL)) / samples.shape[0]
    if clipped > CLIP_WARN_FRACTION:
        warnings.warn(f"{path}: {100 * clipped:.2f} % of the samples are at full scale "
                      "(clipped); the features of those frames are distorted",
                      ClippingWarning, stacklevel=2)
    target = int(file_rate) if rate_hz is None else rate_hz
    return Audio(samples=resample(samples, from_hz=int(file_rate), to_hz=target),
                 rate_hz=target, path=path, clipped_fraction=clipped)
