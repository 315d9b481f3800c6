"""``facelab say`` and :mod:`pipeline.speech.tts`: Turkish text → built-in voice → Mike.

References: the one-phone-per-letter rule of :func:`pipeline.speech.g2p.transcribe` for the voice's phone
sequence; the existing file-based path (``animation_from_audio`` on the written ``.wav`` and
``.TextGrid``) for the synthesized FAPs; the ``.fap`` reader; OpenCV and ffmpeg's own probe for
the video; an autocorrelation F0 estimate for the pitch control.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import soundfile

from app.cli import main
from pipeline.codebook.model import load_model, save_model, train_model
from pipeline.core.errors import CancelledError, FacelabError
from pipeline.formats.fap import read_fap
from pipeline.formats.textgrid import read_textgrid
from pipeline.mpeg4.text_to_face import animation_from_speech, say, write_say
from pipeline.speech.g2p import transcribe
from pipeline.speech.tts import make_voice, speak, text_words, voice_names
from tests.fixtures.av_corpus import make_corpus

TEXT = "Merhaba, bugün 3 kitap okudum."


@pytest.fixture(scope="module")
def model_path(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("say")
    corpus = make_corpus(root / "corpus", n_utts=8, n_speakers=1, seed=5)
    return save_model(train_model(corpus), root / "model" / "codebook").with_suffix("")


@pytest.fixture(scope="module")
def model(model_path):
    return load_model(model_path)


def median_f0_hz(samples: np.ndarray, rate_hz: int) -> float:
    """Median F0 of the voiced 40 ms frames by normalised autocorrelation (60–400 Hz)."""
    n = int(0.04 * rate_hz)
    lags = np.arange(rate_hz // 400, rate_hz // 60)
    f0 = []
    for start in range(0, len(samples) - n, n // 2):
        x = samples[start:start + n] - samples[start:start + n].mean()
        if np.sqrt(np.mean(x * x)) < 0.02:
            continue
        r = np.correlate(x, x, "full")[n - 1:]
        r = r / r[0]
        k = lags[np.argmax(r[lags])]
        if r[k] > 0.5:
            f0.append(rate_hz / k)
    return float(np.median(f0))


def test_voice_phones_follow_the_letters_of_the_normalised_words():
    speech = speak(TEXT)
    expected = [p for word in transcribe(TEXT).phones_per_word for p in word]
    got = [p.label for p in speech.phones if p.label not in ("sil", "sp")]
    assert got == expected                       # "3" spelled out as "üç", one phone per letter
    assert [w.text for w in speech.words] == list(text_words(TEXT))
    starts = np.array([p.start_s for p in speech.phones])
    ends = np.array([p.end_s for p in speech.phones])
    np.testing.assert_allclose(starts[1:], ends[:-1])           # tiles the audio
    assert starts[0] == 0 and ends[-1] == pytest.approx(speech.duration_s)


def test_rate_pitch_and_voice_change_the_speech():
    slow = speak("Bu akşam erken yatacağım", rate_wpm=100)
    fast = speak("Bu akşam erken yatacağım", rate_wpm=250)
    assert slow.duration_s > 1.6 * (fast.duration_s - 0.4) + 0.4
    low = speak("Bu akşam erken yatacağım", pitch=15)
    high = speak("Bu akşam erken yatacağım", pitch=85)
    f_low, f_high = (median_f0_hz(s.audio.astype(float), s.sample_rate) for s in (low, high))
    assert f_high > 1.2 * f_low
    female = speak("Bu akşam erken yatacağım", voice="f2")
    assert median_f0_hz(female.audio.astype(float), female.sample_rate) > 1.3 * f_low
    assert {"m1", "f5"} <= set(voice_names()) and voice_names()[0] == "m1"


@pytest.mark.parametrize("kwargs, field", [(dict(voice="robot9"), "voice"),
                                           (dict(rate_wpm=20), "rate"),
                                           (dict(pitch=140), "pitch")])
def test_bad_voice_settings_are_named(kwargs, field):
    with pytest.raises(FacelabError) as error:
        make_voice(**kwargs)
    assert error.value.field == field and str(list(kwargs.values())[0]) in str(error.value)


def test_written_wav_and_textgrid_resynthesize_like_the_animation(model, tmp_path):
    from pipeline.mpeg4.video_export import animation_from_audio, speech_alignment
    speech = speak("Şimdi bir deneme yapalım")
    animation = animation_from_speech(speech, model)
    written = write_say(animation, tmp_path / "s.wav", speech=speech)
    assert written == (tmp_path / "s.wav", tmp_path / "s.TextGrid")
    grid = read_textgrid(tmp_path / "s.TextGrid")
    reference = speech_alignment(speech)
    assert [p.label for p in grid.phones] == [p.label for p in reference.phones]
    np.testing.assert_allclose([p.end_s for p in grid.phones],
                               [p.end_s for p in reference.phones], atol=1e-6)
    samples, rate = soundfile.read(tmp_path / "s.wav")
    assert rate == speech.sample_rate and abs(samples - speech.audio).max() < 1e-4
    again = animation_from_audio(tmp_path / "s.wav", model).tracks["synthesized"]
    mine = animation.tracks["synthesized"]
    assert again.n_frames == mine.n_frames and np.array_equal(again.mask, mine.mask)
    for j in np.flatnonzero(mine.mask & (np.ptp(mine.values, axis=0) > 1)):
        assert np.corrcoef(again.values[:, j], mine.values[:, j])[0, 1] > 0.95


def test_cli_writes_fap_with_its_audio(model_path, tmp_path, capsys):
    out = tmp_path / "x.fap"
    assert main(["say", TEXT, "--model", str(model_path), "--voice", "f1", "--rate", "150",
                 "--pitch", "60", "--out", str(out)]) == 0
    assert "written" in capsys.readouterr().out
    seq, info = read_fap(out)
    samples, rate = soundfile.read(out.with_suffix(".wav"))
    duration = len(samples) / rate
    assert seq.fps == 25 and seq.n_frames == int(np.floor(duration * 25 + 1e-9)) + 1
    assert set(seq.fap_numbers) >= {3, 51, 52, 53, 54}
    assert np.ptp(seq.values[:, 2]) > 0 or np.ptp(seq.values[:, 51]) > 0   # the mouth moves
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.fap", "x.wav"]


def test_cli_writes_side_by_side_video_with_audio(model_path, tmp_path):
    import cv2
    import imageio_ffmpeg
    out = tmp_path / "x.mp4"
    assert main(["say", "Merhaba dünya", "--model", str(model_path), "--view", "side-by-side",
                 "--size", "240", "--out", str(out)]) == 0
    video = cv2.VideoCapture(str(out))
    width, frames = video.get(cv2.CAP_PROP_FRAME_WIDTH), video.get(cv2.CAP_PROP_FRAME_COUNT)
    video.release()
    assert width == 2 * 240 and frames > 25
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(out)],
                           capture_output=True, text=True)
    assert "Video: h264" in probe.stderr and "Audio: aac" in probe.stderr


@pytest.mark.parametrize("argv, message", [
    (["", "--out", "x.mp4"], "is empty"),
    (["Bugün quiz var", "--out", "x.mp4"], "word 'quiz' has a letter outside the Turkish "
                                           "alphabet: 'q'"),
    (["Merhaba", "--voice", "robot9", "--out", "x.mp4"], "'robot9'"),
    (["Merhaba", "--out", "x.avi"], "'.avi'"),
    (["Merhaba", "--out", "x.fap", "--no-model"], "--model"),
])
def test_cli_errors_are_named_and_write_nothing(model_path, tmp_path, capsys, argv, message,
                                                monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = list(argv)
    if "--no-model" in argv:
        argv.remove("--no-model")
    else:
        argv += ["--model", str(model_path)]
    assert main(["say", *argv]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_cancel_or_failure_leaves_no_half_written_output(model, tmp_path):
    animation = say("Merhaba dünya", model, voice="m3")
    calls = []

    def cancel_on_second_file() -> bool:
        calls.append(1)
        return len(calls) > 1

    with pytest.raises(CancelledError):
        write_say(animation, tmp_path / "c.fap", cancel=cancel_on_second_file)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FacelabError):
        write_say(animation, tmp_path / "c.mp4", size=(241, 240))     # odd size: H.264 refuses
    assert list(tmp_path.iterdir()) == []


def test_say_reports_progress_and_cancels(model):
    seen = []
    animation = say("Merhaba dünya", model, progress=lambda f, m="": seen.append(f))
    assert seen == sorted(seen) and seen[-1] == 1.0
    assert animation.tracks["synthesized"].n_frames > 10 and animation.rate_hz == 22050
    with pytest.raises(CancelledError):
        say("Merhaba dünya", model, cancel=lambda: True)
