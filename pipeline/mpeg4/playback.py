"""The Face tab's animation clock and its slowed-down audio.

Consumes an utterance's audio (mono samples at a rate) and its duration, and produces the
playback position in seconds of the utterance at any moment: :class:`PlaybackClock`. While a
sound device plays, the audio clock drives the position: the sample being heard, i.e. the
samples delivered to the device before its latest request, plus the time since that request,
less the device's output latency (so the animation matches what is heard, not what was
buffered, and moves smoothly between the device's blocks); without one a monotonic timer does,
and :attr:`PlaybackClock.note` says so, for the GUI to show. Speeds 0.25×–1× slow the audio
without changing its pitch by :func:`time_stretch` (WSOLA: waveform-similarity overlap-add),
and a selection can loop.

No Qt here: the GUI polls :meth:`PlaybackClock.position_s` from a timer.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Literal

import numpy as np
from scipy.signal import correlate
from scipy.signal.windows import hann

from pipeline.core.errors import FacelabError

MIN_SPEED, MAX_SPEED = 0.25, 1.0
TIMER_NOTE = "No sound device: the animation runs on a timer, without sound."


def _check_speed(speed: float) -> float:
    speed = float(speed)
    if not (np.isfinite(speed) and MIN_SPEED - 1e-9 <= speed <= MAX_SPEED + 1e-9):
        raise FacelabError(f"speed is {speed!r}; expected {MIN_SPEED}–{MAX_SPEED}",
                           field="speed")
    return speed


def time_stretch(samples: np.ndarray, *, rate_hz: int, speed: float = 1.0,
                 frame_s: float = 0.046, tolerance_s: float = 0.012) -> np.ndarray:
    """Play ``samples`` at ``speed`` (slower when < 1) without changing the pitch (WSOLA).

    Frames of ``frame_s`` are overlap-added with a periodic Hann window at half-frame
    synthesis hops; each frame is read from near its nominal place ``k · hop · speed`` in the
    input, shifted within ``± tolerance_s`` to the position whose waveform best continues the
    previous frame (maximum cross-correlation), so periods line up and no phasiness or pitch
    change appears.

    Parameters
    ----------
    samples : (n,) float, mono audio.
    rate_hz : sample rate, Hz.
    speed : 0.25–1.0; output duration = input duration / speed.
    frame_s, tolerance_s : frame length and search tolerance, s.

    Returns
    -------
    (round(n / speed),) float64.
    """
    speed = _check_speed(speed)
    x = np.asarray(samples, dtype=float)
    if x.ndim != 1:
        raise FacelabError(f"samples have shape {x.shape}; expected (n,) mono", field="audio")
    n_out = int(round(len(x) / speed))
    if speed == 1.0 or len(x) == 0:
        return x.copy()
    n = max(2 * int(round(frame_s * rate_hz / 2)), 16)
    hop = n // 2
    tol = max(int(round(tolerance_s * rate_hz)), 1)
    window = hann(n, sym=False)
    pad = n + 2 * tol
    xp = np.concatenate([np.zeros(pad), x, np.zeros(pad + n + int(hop / speed) + 2 * tol)])
    n_frames = n_out // hop + 2
    y = np.zeros(n_frames * hop + n)
    previous = pad
    for k in range(n_frames):
        nominal = pad + int(round(k * hop * speed))
        if k == 0:
            start = nominal
        else:
            target = xp[previous + hop: previous + hop + n]
            region = xp[nominal - tol: nominal + tol + n]
            score = correlate(region, target, mode="valid")
            start = nominal - tol + int(np.argmax(score)) if np.any(score) else nominal
        y[k * hop: k * hop + n] += window * xp[start: start + n]
        previous = start
    # the first half frame only got one window half: the input's first sample sits at hop
    return y[hop: hop + n_out] if len(y) >= hop + n_out else np.pad(y[hop:], (0, n_out))


class AudioStream:
    """What :class:`PlaybackClock` needs from an output stream: ``start``, ``stop``, ``close``.

    ``open_stream(rate_hz, callback)`` returns one; the device calls ``callback(n) ->
    (n,) float32`` for the next ``n`` samples. ``latency`` (optional, s): the time from a
    callback's return to its first sample being heard (PortAudio's output latency).
    """

    latency: float = 0.0

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...


def sounddevice_stream(rate_hz: int, callback: Callable[[int], np.ndarray]) -> AudioStream:
    """An output stream on the default sound device; raises ``OSError`` (or PortAudio's
    error) when there is none."""
    import sounddevice  # deferred: optional, needs the PortAudio library

    if not any(d.get("max_output_channels", 0) > 0 for d in sounddevice.query_devices()):
        raise OSError("no sound output device")

    def fill(out, frames, _time, _status):
        out[:, 0] = callback(frames)

    return sounddevice.OutputStream(samplerate=rate_hz, channels=1, dtype="float32",
                                    callback=fill)


OpenStream = Callable[[int, Callable[[int], np.ndarray]], AudioStream]
"""``open_stream(rate_hz, callback) -> AudioStream``, e.g. :func:`sounddevice_stream`."""


class PlaybackClock:
    """Position of the animation, s, driven by the audio device or a timer.

    Parameters
    ----------
    duration_s : length of the utterance, s.
    samples, rate_hz : its audio (None: timer only, no note).
    open_stream : ``(rate_hz, callback) -> AudioStream``; default :func:`sounddevice_stream`;
        None forces the timer.
    now : monotonic time source, s (tests pass a fake).
    """

    def __init__(self, *, duration_s: float, samples: np.ndarray | None = None,
                 rate_hz: int = 22050,
                 open_stream: OpenStream | Literal["default"] | None = "default",
                 now: Callable[[], float] = time.monotonic) -> None:
        if not (np.isfinite(duration_s) and duration_s >= 0):
            raise FacelabError(f"duration is {duration_s!r} s; expected ≥ 0", field="duration")
        self.duration_s = float(duration_s)
        self.samples = None if samples is None else np.asarray(samples, dtype=float)
        self.rate_hz = int(rate_hz)
        self._open: OpenStream | None = sounddevice_stream if open_stream == "default" else open_stream
        self._now = now
        self.speed = 1.0
        self.loop: tuple[float, float] | None = None
        self.playing = False
        self._anchor_pos = 0.0      # position when the clock was last (re)started, s
        self._anchor_time = 0.0     # timer time then / audio samples delivered then
        self._stream: AudioStream | None = None
        self._stretched: dict[float, np.ndarray] = {}
        self._read_at = 0           # next sample of the stretched audio to deliver
        self._delivered = 0
        self._last_fill = (0, 0.0, 0)   # (samples delivered before it, time, size) of the
        self.latency_s = 0.0            # latest device request; the device's output latency
        self.mode = "timer"
        self.note = "" if self.samples is None else TIMER_NOTE
        if self.samples is not None and self._open is not None:
            try:
                self._stream = self._open(self.rate_hz, self._fill)
                self.mode, self.note = "audio", ""
                latency = getattr(self._stream, "latency", 0.0)
                self.latency_s = float(latency) if isinstance(latency, (int, float)) else 0.0
            except Exception as error:          # noqa: BLE001 - no PortAudio, no device: the timer runs
                self._stream = None
                self.note = f"{TIMER_NOTE} ({error})"

    # --- the clock ---------------------------------------------------------------------------
    def position_s(self) -> float:
        """Current position, s, in [0, duration] (or inside the loop)."""
        if not self.playing:
            return self._anchor_pos
        if self.mode == "audio":
            elapsed = max(self.heard_samples() - self._anchor_time, 0.0) / self.rate_hz \
                * self.speed
        else:
            elapsed = (self._now() - self._anchor_time) * self.speed
        return self._wrap(self._anchor_pos + elapsed)

    def heard_samples(self) -> float:
        """Samples of the device's output heard by now: those delivered before its latest
        request, plus the time since then (at most that request's size), less its latency."""
        before, at, n = self._last_fill
        since = min(max(self._now() - at, 0.0) * self.rate_hz, n)
        return before + since - self.latency_s * self.rate_hz

    def _wrap(self, pos: float) -> float:
        if self.loop is not None:
            a, b = self.loop
            if pos >= b and b > a:
                pos = a + (pos - a) % (b - a)
            return pos
        if pos >= self.duration_s:
            self.playing = False
            self._anchor_pos = self.duration_s
            self._halt_stream()
            return self.duration_s
        return pos

    def play(self) -> None:
        if self.playing:
            return
        if self._anchor_pos >= self.duration_s and self.loop is None:
            self._anchor_pos = 0.0
        self._restart()
        self.playing = True
        if self._stream is not None:
            self._stream.start()

    def pause(self) -> None:
        if self.playing:
            self._anchor_pos = self.position_s()
            self.playing = False
            self._halt_stream()

    def seek(self, position_s: float) -> None:
        """Jump to ``position_s`` (clipped to the utterance)."""
        pos = float(np.clip(position_s, 0.0, self.duration_s))
        self._anchor_pos = pos
        self._restart()

    def set_speed(self, speed: float) -> None:
        """0.25–1.0; the audio is time-stretched, its pitch kept."""
        speed = _check_speed(speed)
        self._anchor_pos = self.position_s()
        self.speed = speed
        self._restart()

    def set_loop(self, start_s: float | None, end_s: float | None = None) -> None:
        """Loop [start, end) while playing; ``None`` ends looping."""
        if start_s is None or end_s is None:
            self.loop = None
            return
        a, b = sorted((float(np.clip(start_s, 0, self.duration_s)),
                       float(np.clip(end_s, 0, self.duration_s))))
        if b - a <= 0:
            raise FacelabError(f"the loop {start_s!r}–{end_s!r} s is empty", field="loop")
        self._anchor_pos = self.position_s()
        self.loop = (a, b)
        if not a <= self._anchor_pos < b:
            self._anchor_pos = a
        self._restart()

    def close(self) -> None:
        self.playing = False
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    # --- audio -------------------------------------------------------------------------------
    def _restart(self) -> None:
        # audio: the samples delivered from now on are heard latency_s after their request
        self._anchor_time = self._delivered if self.mode == "audio" else self._now()
        self._read_at = int(round(self._anchor_pos / self.speed * self.rate_hz))

    def _halt_stream(self) -> None:
        if self._stream is not None:
            self._stream.stop()

    def stretched(self) -> np.ndarray:
        """The whole utterance's audio at the current speed (cached per speed)."""
        if self.samples is None:
            raise FacelabError("the clock has no audio to stretch (it was made without samples)",
                               field="samples")
        if self.speed not in self._stretched:
            self._stretched[self.speed] = time_stretch(self.samples, rate_hz=self.rate_hz,
                                                       speed=self.speed)
        return self._stretched[self.speed]

    def _fill(self, n: int) -> np.ndarray:
        """The next ``n`` samples for the device (silence when paused or past the end)."""
        out = np.zeros(n, dtype=np.float32)
        self._last_fill = (self._delivered, self._now(), n)
        if not self.playing or self.samples is None:
            self._delivered += n
            return out
        audio = self.stretched()
        done = 0
        while done < n:
            end = len(audio)
            if self.loop is not None:
                end = int(round(self.loop[1] / self.speed * self.rate_hz))
            take = min(n - done, max(end - self._read_at, 0))
            out[done: done + take] = audio[self._read_at: self._read_at + take]
            done += take
            self._read_at += take
            if done < n:
                if self.loop is None:
                    break
                self._read_at = int(round(self.loop[0] / self.speed * self.rate_hz))
        self._delivered += n
        return out
