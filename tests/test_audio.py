"""Tests of pipeline.core.audio: loading, resampling, errors for bad files, the clipping warning."""
from __future__ import annotations

import numpy as np
import pytest
import soundfile
from scipy.signal import resample_poly

from pipeline.core.audio import (
    CLIP_WARN_FRACTION,
    Audio,
    ClippingWarning,
    Features,
    check_audio_header,
    load_audio,
    resample,
)
from pipeline.core.errors import FacelabError


def tone(rate_hz: int, seconds: float, freq_hz: float, amplitude: float = 0.5) -> np.ndarray:
    t = np.arange(int(round(rate_hz * seconds))) / rate_hz
    return amplitude * np.sin(2 * np.pi * freq_hz * t)


def test_22050_to_16000_is_the_exact_rational_ratio(tmp_path, rng):
    x = rng.uniform(-0.9, 0.9, 22050)
    path = tmp_path / "a.wav"
    soundfile.write(path, x, 22050, subtype="DOUBLE")
    audio = load_audio(path)
    assert audio.rate_hz == 16000 and audio.samples.dtype == np.float64
    assert audio.path == path and audio.clipped_fraction == 0.0
    np.testing.assert_array_equal(audio.samples, resample_poly(x, 320, 441))
    assert audio.samples.shape == (16000,)
    assert audio.duration_s == pytest.approx(1.0)


def test_resampled_tone_keeps_its_frequency(tmp_path):
    path = tmp_path / "tone.wav"
    soundfile.write(path, tone(44100, 1.0, 440.0), 44100, subtype="PCM_16")
    audio = load_audio(path)
    expected = tone(16000, 1.0, 440.0)
    inner = slice(200, -200)                                  # away from the filter's edges
    np.testing.assert_allclose(audio.samples[inner], expected[inner], atol=2e-3)


def test_native_rate_and_none_keep_the_samples(tmp_path, rng):
    x = (0.2 * rng.standard_normal(8000)).astype(np.float32)
    path = tmp_path / "f.wav"
    soundfile.write(path, x, 16000, subtype="FLOAT")
    np.testing.assert_array_equal(load_audio(path).samples, x.astype(np.float64))
    kept = load_audio(path, rate_hz=None)
    assert kept.rate_hz == 16000
    np.testing.assert_array_equal(kept.samples, x.astype(np.float64))
    other = tmp_path / "g.wav"
    soundfile.write(other, x, 22050, subtype="FLOAT")
    assert load_audio(other, rate_hz=None).rate_hz == 22050


def test_int16_samples_scale_to_full_scale_one(tmp_path):
    pcm = np.array([0, 16384, -16384, 32767, -32768] + [0] * 5000, dtype=np.int16)
    path = tmp_path / "i.wav"
    soundfile.write(path, pcm, 16000, subtype="PCM_16")
    audio = load_audio(path)
    np.testing.assert_array_equal(audio.samples[:5], pcm[:5] / 32768.0)
    assert audio.clipped_fraction == pytest.approx(2 / pcm.shape[0])   # below 0.1 %: no warning


def test_resample_function_matches_scipy(rng):
    x = rng.standard_normal(1000)
    np.testing.assert_array_equal(resample(x, from_hz=48000, to_hz=16000),
                                  resample_poly(x, 1, 3))
    np.testing.assert_array_equal(resample(x, from_hz=16000, to_hz=16000), x)
    with pytest.raises(FacelabError, match="to_hz"):
        resample(x, from_hz=16000, to_hz=0)
    with pytest.raises(FacelabError, match="from_hz"):
        resample(x, from_hz=22050.5, to_hz=16000)


def test_clipping_warns_and_reports_the_fraction(tmp_path):
    x = np.clip(tone(16000, 1.0, 200.0, amplitude=1.5), -1.0, 1.0)
    path = tmp_path / "loud.wav"
    soundfile.write(path, x, 16000, subtype="PCM_16")
    with pytest.warns(ClippingWarning, match="loud.wav"):
        audio = load_audio(path)
    pcm = soundfile.read(path, dtype="int16")[0]
    expected = np.count_nonzero((pcm == 32767) | (pcm == -32768)) / pcm.shape[0]
    assert audio.clipped_fraction == pytest.approx(expected)
    assert audio.clipped_fraction > CLIP_WARN_FRACTION


def test_stereo_is_refused_naming_the_file(tmp_path, rng):
    path = tmp_path / "stereo.wav"
    soundfile.write(path, 0.1 * rng.standard_normal((1000, 2)), 16000)
    with pytest.raises(FacelabError, match="mono") as info:
        load_audio(path)
    assert info.value.path == str(path)


def test_empty_file_is_refused(tmp_path):
    path = tmp_path / "empty.wav"
    soundfile.write(path, np.zeros(0), 16000)
    with pytest.raises(FacelabError, match="no samples") as info:
        load_audio(path)
    assert "empty.wav" in str(info.value)


@pytest.mark.parametrize("content", [b"", b"this is not audio at all" * 10, b"RIFF\x00\x00"])
def test_unreadable_file_is_refused(tmp_path, content):
    path = tmp_path / "broken.wav"
    path.write_bytes(content)
    with pytest.raises(FacelabError, match="cannot read") as info:
        load_audio(path)
    assert "broken.wav" in str(info.value)


def test_missing_file_and_bad_rate(tmp_path):
    with pytest.raises(FacelabError, match="not found"):
        load_audio(tmp_path / "nothing.wav")
    path = tmp_path / "ok.wav"
    soundfile.write(path, np.zeros(100), 16000)
    with pytest.raises(FacelabError, match="rate_hz"):
        load_audio(path, rate_hz=-5)


def test_features_checks_shapes_and_names_columns():
    features = Features(times_s=np.array([0.0125, 0.0225]), values=np.zeros((2, 3)), kind="lsf")
    assert features.column_names == ("lsf1", "lsf2", "lsf3")
    with pytest.raises(ValueError, match="times_s"):
        Features(times_s=np.zeros(3), values=np.zeros((2, 3)), kind="lsf")
    audio = Audio(samples=np.zeros(32000), rate_hz=16000)
    assert audio.duration_s == 2.0 and audio.path is None


# --- header checks before reading (issue #16) --------------------------------------------------

def _wav_with_rate(path, rate_hz: int) -> None:
    """A 32 KB PCM WAV whose header says ``rate_hz`` (byte rate too)."""
    soundfile.write(path, np.zeros(16000), 8000, subtype="PCM_16")
    data = bytearray(path.read_bytes())
    data[24:28] = rate_hz.to_bytes(4, "little")
    data[28:32] = (2 * rate_hz).to_bytes(4, "little")
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("rate_hz", [1, 3999, 384001])
def test_a_header_rate_outside_the_range_is_refused_before_reading(tmp_path, monkeypatch, rate_hz):
    """A 1 Hz header would make resampling to 16 kHz allocate 16 000 times the samples."""
    path = tmp_path / "odd.wav"
    _wav_with_rate(path, rate_hz)
    assert soundfile.info(str(path)).samplerate == rate_hz
    monkeypatch.setattr(soundfile, "read", lambda *a, **k: pytest.fail("the samples were read"))
    with pytest.raises(FacelabError, match=f"sample rate is {rate_hz} Hz") as info:
        load_audio(path)
    assert info.value.path == str(path)
    with pytest.raises(FacelabError, match="4000–384000 Hz"):
        check_audio_header(path)


def test_many_channels_are_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "wide.wav"
    soundfile.write(path, np.zeros(16000), 8000, subtype="PCM_16")
    data = bytearray(path.read_bytes())
    data[22:24] = (300).to_bytes(2, "little")
    path.write_bytes(bytes(data))
    monkeypatch.setattr(soundfile, "read", lambda *a, **k: pytest.fail("the samples were read"))
    with pytest.raises(FacelabError, match="300 channels"):
        load_audio(path)


def test_a_sample_count_the_file_cannot_hold_is_refused(tmp_path, monkeypatch):
    """libsndfile clips a WAV's count to the file; the check guards readers that do not."""
    path = tmp_path / "a.wav"
    soundfile.write(path, np.zeros(1000), 16000, subtype="PCM_16")
    real = soundfile.info(str(path))

    class Claims:                                     # what a lying header would report
        channels, samplerate, subtype, frames = 1, 16000, "PCM_16", 10 ** 9 // 16
    monkeypatch.setattr(soundfile, "info", lambda *a, **k: Claims())
    with pytest.raises(FacelabError, match="cut short"):
        check_audio_header(path)
    Claims.frames, Claims.subtype = 10 ** 9, "VORBIS"
    with pytest.raises(FacelabError, match="at most 14400 s"):
        check_audio_header(path)
    Claims.frames, Claims.subtype = real.frames, real.subtype
    assert check_audio_header(path) == (16000, 1000)
