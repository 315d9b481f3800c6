"""``facelab live`` and ``facelab synthesize --no-transcript``, run in-process."""
from __future__ import annotations

import os
import shutil
import signal
import threading
import tomllib

import numpy as np
import pytest

from app.cli import main as cli
from pipeline.codebook.model import save_model
from pipeline.formats.corpus import read_corpus
from pipeline.formats.textgrid import check_alignment, read_textgrid
from pipeline.formats.trajectories import read_c3d
from pipeline.speech.hmm import save_hmm
from tests.fixtures.recognition import small_setup


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A model and an aligner saved side by side, and a test utterance's wav (alone)."""
    root = tmp_path_factory.mktemp("livecli")
    corpus_dir, model, hmm = small_setup(root)
    save_model(model, root / "model" / "codebook")
    save_hmm(hmm, root / "model" / "aligner")
    corpus = read_corpus(corpus_dir)
    wav = root / "speech.wav"
    shutil.copyfile(corpus.utterance_paths("spk01", corpus.test_ids[0]).wav, wav)
    return {"model": root / "model" / "codebook", "corpus": corpus_dir, "wav": wav,
            "fps": model.fps}


def test_live_from_a_file_prints_status_and_saves_the_take(files, tmp_path, capsys):
    take = tmp_path / "take"
    rc = cli(["live", "--file", str(files["wav"]), "--fast", "--model", str(files["model"]),
              "--save", str(take), "--every", "0.1"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    lines = [ln for ln in out.out.splitlines() if ln.startswith("t ")]
    assert lines and all("dB" in ln and "latency" in ln and "phone" in ln for ln in lines)
    manifest = tomllib.loads((take / "live.toml").read_text())
    assert manifest["n_frames"] > 0 and manifest["lost"] is False
    assert read_c3d(take / "live.c3d").positions_mm.shape[0] == manifest["n_frames"]


def test_live_seconds_limits_the_capture(files, tmp_path, capsys):
    take = tmp_path / "take"
    rc = cli(["live", "--file", str(files["wav"]), "--fast", "--model", str(files["model"]),
              "--seconds", "0.5", "--save", str(take)])
    assert rc == 0
    manifest = tomllib.loads((take / "live.toml").read_text())
    assert manifest["duration_s"] == pytest.approx(0.5)
    assert manifest["n_frames"] == int(0.5 * files["fps"]) + 1
    assert "0.50 s captured" in capsys.readouterr().out


def test_ctrl_c_stops_and_keeps_what_was_captured(files, tmp_path, capsys, monkeypatch):
    from pipeline.live.session import VirtualInput

    take = tmp_path / "take"
    timers = []
    start = VirtualInput.start

    def start_then_interrupt(self):           # Ctrl-C 0.5 s after the input started
        start(self)
        timers.append(threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT)))
        timers[-1].start()

    monkeypatch.setattr(VirtualInput, "start", start_then_interrupt)
    try:
        rc = cli(["live", "--file", str(files["wav"]), "--model", str(files["model"]),
                  "--save", str(take)])
    finally:
        for timer in timers:
            timer.cancel()
    out = capsys.readouterr().out
    assert rc == 0 and "stopped with Ctrl-C" in out
    manifest = tomllib.loads((take / "live.toml").read_text())
    import soundfile
    assert 0.2 < manifest["duration_s"] < soundfile.info(str(files["wav"])).duration
    assert "stopped with Ctrl-C" in manifest["notes"]


def test_live_without_a_microphone_says_so(files, monkeypatch, capsys):
    import sounddevice

    monkeypatch.setattr(sounddevice, "query_devices", lambda *a, **k: [])
    rc = cli(["live", "--model", str(files["model"])])
    assert rc == 2 and "no microphone found" in capsys.readouterr().err


def test_live_without_a_model_or_aligner_says_what_to_give(files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli(["live", "--file", str(files["wav"])]) == 2
    assert "--model" in capsys.readouterr().err
    alone = tmp_path / "alone"
    alone.mkdir()
    for suffix in (".json", ".npz"):
        shutil.copyfile(files["model"].with_suffix(suffix), alone / f"codebook{suffix}")
    assert cli(["live", "--file", str(files["wav"]), "--model", str(alone / "codebook")]) == 2
    assert "--aligner" in capsys.readouterr().err


def test_synthesize_without_a_transcript(files, tmp_path, capsys):
    wav = tmp_path / "speech.wav"
    shutil.copyfile(files["wav"], wav)
    out = tmp_path / "out"
    assert cli(["synthesize", str(files["model"]), str(wav), "--out", str(out)]) == 2
    assert "--no-transcript" in capsys.readouterr().err
    rc = cli(["synthesize", str(files["model"]), str(wav), "--out", str(out), "--no-transcript",
              "--bigram", str(files["corpus"])])
    assert rc == 0, capsys.readouterr().err
    grid = read_textgrid(tmp_path / "out.recognised.TextGrid")
    check_alignment(grid)
    assert any(iv.label not in ("sil", "sp") for iv in grid.phones)
    assert (files["model"].parent / "phone_bigram.json").is_file()
    traj = read_c3d(tmp_path / "out.c3d")
    rows = np.loadtxt(tmp_path / "out.pcs.csv", delimiter=",", skiprows=1)
    assert traj.positions_mm.shape[0] == rows.shape[0] > 0
