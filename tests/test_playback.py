"""The animation clock and the pitch-keeping time stretch of :mod:`pipeline.mpeg4.playback`.

References: the F0 of a stretched tone and of a voiced pulse train, measured independently by
the autocorrelation peak (scipy.signal.correlate); the clock against a fake monotonic timer and a
fake audio stream that pulls samples like a device.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import correlate

from pipeline.core.errors import FacelabError
from pipeline.mpeg4.playback import TIMER_NOTE, PlaybackClock, time_stretch

RATE = 22050


def f0_autocorrelation(x: np.ndarray, rate: int, lo: float = 60, hi: float = 500) -> float:
    x = x - x.mean()
    ac = correlate(x, x, mode="full")[len(x) - 1:]
    a, b = int(rate / hi), int(rate / lo)
    lag = a + int(np.argmax(ac[a:b]))
    y0, y1, y2 = ac[lag - 1: lag + 2]
    lag = lag + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)      # parabolic refinement
    return rate / lag


def voiced(rng, f0: float, seconds: float) -> np.ndarray:
    """A glottal-like pulse train through a two-formant resonator, plus a little noise."""
    from scipy.signal import lfilter
    n = int(seconds * RATE)
    pulses = np.zeros(n)
    pulses[(np.arange(0, seconds, 1 / f0) * RATE).astype(int)] = 1.0
    y = pulses
    for formant, bw in ((700, 110), (1200, 130)):
        r = np.exp(-np.pi * bw / RATE)
        y = lfilter([1 - r], [1, -2 * r * np.cos(2 * np.pi * formant / RATE), r * r], y)
    return y / np.abs(y).max() + 0.003 * rng.standard_normal(n)


@pytest.mark.parametrize("speed", [1.0, 0.75, 0.5, 0.25])
def test_stretch_keeps_pitch_of_a_tone_and_scales_duration(speed):
    t = np.arange(int(0.8 * RATE)) / RATE
    x = 0.5 * np.sin(2 * np.pi * 233.0 * t)
    y = time_stretch(x, rate_hz=RATE, speed=speed)
    assert len(y) == round(len(x) / speed)
    middle = y[len(y) // 4: 3 * len(y) // 4]
    assert abs(f0_autocorrelation(middle, RATE) / 233.0 - 1) < 0.02
    # energy is kept (no gaps, no doubling): RMS within 10 %
    assert abs(np.sqrt(np.mean(middle ** 2)) / np.sqrt(np.mean(x ** 2)) - 1) < 0.1


@pytest.mark.parametrize("f0", [110.0, 190.0])
def test_stretch_keeps_pitch_of_voiced_speech(rng, f0):
    x = voiced(rng, f0, 0.6)
    y = time_stretch(x, rate_hz=RATE, speed=0.4)
    assert abs(len(y) / RATE - 0.6 / 0.4) < 2 / RATE
    assert abs(f0_autocorrelation(y[RATE // 4: -RATE // 4], RATE) / f0 - 1) < 0.02


def test_stretch_refuses_bad_speed():
    with pytest.raises(FacelabError, match="speed"):
        time_stretch(np.zeros(100), rate_hz=RATE, speed=2.0)


class FakeTime:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.mark.parametrize("speed", [1.0, 0.5, 0.25])
def test_timer_clock_advances_at_the_chosen_speed(speed):
    now = FakeTime()
    clock = PlaybackClock(duration_s=10.0, samples=np.zeros(RATE), open_stream=None, now=now)
    assert clock.mode == "timer" and clock.note == TIMER_NOTE
    clock.set_speed(speed)
    clock.play()
    now.t += 2.0
    assert clock.position_s() == pytest.approx(2.0 * speed)
    clock.pause()
    now.t += 5.0
    assert clock.position_s() == pytest.approx(2.0 * speed)
    clock.seek(1.0)
    clock.play()
    now.t += 1.0
    assert clock.position_s() == pytest.approx(1.0 + speed)


def test_timer_clock_loops_a_selection_and_stops_at_the_end():
    now = FakeTime()
    clock = PlaybackClock(duration_s=3.0, open_stream=None, now=now)
    clock.set_loop(1.0, 1.5)
    clock.play()
    now.t += 0.7                                      # 1.0 + 0.7 → wraps to 1.2
    assert clock.position_s() == pytest.approx(1.2)
    clock.set_loop(None)
    now.t += 10.0
    assert clock.position_s() == pytest.approx(3.0) and not clock.playing


def test_no_sound_device_falls_back_to_the_timer_with_a_note():
    def broken(rate, callback):
        raise OSError("PortAudio library not found")

    clock = PlaybackClock(duration_s=1.0, samples=np.zeros(RATE), open_stream=broken)
    assert clock.mode == "timer" and "PortAudio" in clock.note


class FakeStream:
    """Pulls blocks from the clock's callback like a sound device, with an output latency."""

    def __init__(self, rate, callback, latency=0.0):
        self.callback, self.played, self.running = callback, [], False
        self.latency = latency

    def start(self):
        self.running = True

    def stop(self):
        self.running = False

    def close(self):
        self.running = False

    def pull(self, n):
        self.played.append(self.callback(n))


def audio_clock(x, *, latency=0.0, now=None):
    streams = []

    def opener(rate, callback):
        streams.append(FakeStream(rate, callback, latency))
        return streams[-1]

    clock = PlaybackClock(duration_s=len(x) / RATE, samples=x, rate_hz=RATE, open_stream=opener,
                          now=now or FakeTime())
    return clock, streams


def test_audio_clock_follows_samples_heard_and_plays_stretched_audio():
    t = np.arange(RATE) / RATE
    x = 0.5 * np.sin(2 * np.pi * 200 * t)
    now = FakeTime()
    clock, streams = audio_clock(x, now=now)
    assert clock.mode == "audio" and clock.note == ""
    clock.set_speed(0.5)
    clock.play()
    for _ in range(10):                     # a device asks for a block as the last one ends
        streams[0].pull(1024)
        now.t += 1024 / RATE
    assert clock.position_s() == pytest.approx(10 * 1024 / RATE * 0.5)
    played = np.concatenate(streams[0].played)
    np.testing.assert_allclose(played, clock.stretched()[:len(played)], atol=1e-6)
    assert abs(f0_autocorrelation(played[2048:], RATE) / 200 - 1) < 0.02


def test_audio_clock_moves_smoothly_within_a_block_and_lags_by_the_latency():
    x = np.zeros(RATE)
    now = FakeTime()
    latency = 0.05
    clock, streams = audio_clock(x, latency=latency, now=now)
    clock.play()
    block = 2048                            # 93 ms: much longer than a display frame
    positions = []
    for _ in range(6):
        streams[0].pull(block)
        for _ in range(4):
            positions.append((now.t, clock.position_s()))
            now.t += block / RATE / 4
    times, pos = np.array(positions).T
    # heard = delivered before the last request + time since, less the latency (clipped at 0)
    expected = np.clip(times - times[0] - latency, 0, None)
    np.testing.assert_allclose(pos, expected, atol=1e-9)
    # the device stalls: the clock waits at the end of what it was given, less the latency
    now.t += 1.0
    assert clock.position_s() == pytest.approx(6 * block / RATE - latency)


def test_audio_clock_seek_holds_until_the_new_samples_are_heard():
    now = FakeTime()
    clock, streams = audio_clock(np.zeros(2 * RATE), latency=0.02, now=now)
    clock.play()
    streams[0].pull(512)
    now.t += 512 / RATE
    clock.seek(1.0)
    assert clock.position_s() == pytest.approx(1.0)
    streams[0].pull(512)                     # the first samples from 1.0 s …
    now.t += 0.01                            # … are not heard before the latency
    assert clock.position_s() == pytest.approx(1.0)
    now.t += 0.012                           # 22 ms after the request: 2 ms heard
    assert clock.position_s() == pytest.approx(1.0 + 0.002)
