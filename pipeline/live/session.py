"""Audio sources for live synthesis, the live session that collects a take, and saving it.

Consumes a microphone (``sounddevice.InputStream``, mono float32 at 16 kHz) or a WAV file played
through the same callback path (:class:`VirtualInput`, in real time or as fast as it can);
produces blocks of samples for ``callback(samples)`` (float32 (n,), called from the audio
thread) and :class:`InputStatus` values for ``status_callback`` (input overflow, the device
lost, the file ended). :class:`LiveSession` queues the blocks cheaply on the audio thread and
synthesizes them on the consumer's thread (:meth:`LiveSession.process`), keeping the audio and
frames. :func:`save_live_take` writes a take folder, every file atomically:

``live.wav`` (the audio, 16 kHz float), ``live.fap`` (the synthesized FAPs, FAPU of the model's
neutral face, at the synthesizer's frame rate), ``live.c3d`` (the synthesized head-frame
positions of the model's layout markers, mm) and ``live.toml``::

    format = "facelab-live-take/1"
    kind = "synthesized"          # the face was synthesized from the audio, not measured
    duration_s, rate_hz, fps, n_frames, lookahead_s
    audio = "live.wav"; fap = "live.fap"; c3d = "live.c3d"
    overflows = 0; lost = false; notes = [...]     # what went wrong while capturing
"""
from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
import soundfile
import tomli_w

from pipeline.core.atomic import atomic_path, write_text_atomic
from pipeline.core.audio import load_audio
from pipeline.core.errors import FacelabError
from pipeline.formats.common import format_string
from pipeline.formats.fap import write_fap
from pipeline.formats.faps import FapSequence
from pipeline.formats.trajectories import Trajectories, write_c3d
from pipeline.live.streaming import LiveFrame, frames_to_arrays

#: The kind of the take manifest: ``format = "facelab-live-take/1"``.
KIND = "live-take"
RATE_HZ = 16000


@dataclass(frozen=True)
class InputStatus:
    """Something that happened to an input.

    Attributes
    ----------
    kind : ``"overflow"`` (samples were dropped), ``"lost"`` (the device stopped delivering),
        ``"ended"`` (a file played to its end).
    message : what to tell the user.
    time_s : input-clock time it was noticed, s (samples delivered / rate).
    """
    kind: str
    message: str
    time_s: float


def _check_block(block_s: float, rate_hz: int) -> int:
    if not (np.isfinite(block_s) and block_s > 0):
        raise FacelabError(f"block_s is {block_s!r}; expected > 0 s", field="block_s")
    return max(int(round(block_s * rate_hz)), 1)


def _sounddevice():
    try:
        import sounddevice  # deferred: optional, needs the PortAudio library
    except OSError as exc:                          # PortAudio library not found
        raise FacelabError(f"no microphone found: audio input is unavailable ({exc}; install "
                           "libportaudio2)", field="input") from None
    return sounddevice


class MicrophoneInput:
    """A ``sounddevice.InputStream`` delivering mono float32 blocks (see :func:`open_input`)."""

    def __init__(self, stream, *, rate_hz: int, name: str, status_callback=None) -> None:
        self._stream, self.rate_hz, self.name = stream, rate_hz, name
        self._status = status_callback
        self.samples_delivered = 0
        self.overflows = 0
        self.lost = False
        self._stopping = False

    def _report(self, kind: str, message: str) -> None:
        if self._status is not None:
            self._status(InputStatus(kind, message, self.samples_delivered / self.rate_hz))

    def start(self) -> None:
        self._stream.start()

    def stop(self) -> None:
        """Stop and close the stream (safe to call twice, and after the device is gone)."""
        self._stopping = True
        try:
            self._stream.stop()
            self._stream.close()
        except Exception:                       # noqa: BLE001 - a lost device may refuse
            pass

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def open_input(device: int | str | None = None, *, rate_hz: int = RATE_HZ, block_s: float = 0.01,
               callback: Callable[[np.ndarray], None],
               status_callback: Callable[[InputStatus], None] | None = None) -> MicrophoneInput:
    """Open a microphone as a mono float32 input stream (not started: call ``start()``).

    Parameters
    ----------
    device
        sounddevice device index or name; None: the default input.
    rate_hz
        Sample rate, Hz (16 kHz, what the live synthesizer takes).
    block_s
        Block length, s (10 ms).
    callback
        ``callback(samples)`` with float32 (n,) samples, on the audio thread: keep it cheap.
    status_callback
        ``status_callback(InputStatus)``: input overflow, device lost.

    Raises
    ------
    FacelabError
        "no microphone found ..." when sounddevice lists no input device (or PortAudio is
        missing); a device that cannot record mono at ``rate_hz``.
    """
    sd = _sounddevice()
    block = _check_block(block_s, rate_hz)
    try:
        devices = sd.query_devices()
    except sd.PortAudioError as exc:
        raise FacelabError(f"no microphone found: {exc}", field="input") from None
    if not any(d["max_input_channels"] > 0 for d in devices):
        raise FacelabError("no microphone found (sounddevice lists no input device); connect "
                           "one, or play a recording with --file", field="input")
    try:
        sd.check_input_settings(device=device, channels=1, samplerate=rate_hz, dtype="float32")
    except (ValueError, sd.PortAudioError) as exc:
        raise FacelabError(f"input {device!r} cannot record mono at {rate_hz} Hz: {exc}",
                           field="input") from None
    holder: list[MicrophoneInput] = []

    def on_audio(indata, frames, time_info, status) -> None:
        mic = holder[0]
        if status.input_overflow:
            mic.overflows += 1
            mic._report("overflow", "input overflow: some audio was dropped (the computer "
                                    "did not keep up)")
        samples = np.array(indata[:, 0], dtype=np.float32)
        mic.samples_delivered += samples.shape[0]
        callback(samples)

    def on_finished() -> None:
        mic = holder[0]
        if not mic._stopping:
            mic.lost = True
            mic._report("lost", f"{mic.name} stopped delivering audio (unplugged?); what was "
                                "captured is kept")

    name = f"input {device!r}" if device is not None else "the default input"
    try:
        stream = sd.InputStream(device=device, channels=1, dtype="float32", samplerate=rate_hz,
                                blocksize=block, latency="low", callback=on_audio,
                                finished_callback=on_finished)
    except sd.PortAudioError as exc:
        raise FacelabError(f"{name} cannot be opened: {exc}", field="input") from None
    holder.append(MicrophoneInput(stream, rate_hz=rate_hz, name=name,
                                  status_callback=status_callback))
    return holder[0]


class VirtualInput:
    """A WAV file played through the input callback path (tests, benchmarks, no sound card).

    Parameters
    ----------
    wav_path
        The recording (any rate; resampled to ``rate_hz``; channels averaged).
    realtime
        Pace the blocks at real time (True) or deliver them as fast as the callback returns.
    block_s
        Block length, s.
    callback, status_callback
        As for :func:`open_input`; ``"ended"`` is reported after the last block.
    rate_hz
        Delivered sample rate, Hz.

    Notes
    -----
    ``run()`` plays in the calling thread and returns at the end (or after ``stop()``);
    ``start()`` plays on a background thread, ``wait()`` joins it.
    """

    def __init__(self, wav_path: str | PathLike, *, realtime: bool = True, block_s: float = 0.01,
                 callback: Callable[[np.ndarray], None] | None = None,
                 status_callback: Callable[[InputStatus], None] | None = None,
                 rate_hz: int = RATE_HZ) -> None:

        self.path = Path(wav_path)
        if not self.path.is_file():
            raise FacelabError("the recording to play does not exist", path=self.path)
        self.samples = load_audio(self.path, rate_hz=rate_hz).samples.astype(np.float32)
        self.rate_hz, self.realtime = int(rate_hz), bool(realtime)
        self.block = _check_block(block_s, rate_hz)
        self.callback, self.status_callback = callback, status_callback
        self.name = self.path.name
        self.samples_delivered = 0
        self.overflows = 0
        self.lost = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def duration_s(self) -> float:
        return self.samples.shape[0] / self.rate_hz

    def run(self) -> None:
        """Deliver every block (paced at real time when ``realtime``), then report "ended"."""
        if self.callback is None:
            raise FacelabError("VirtualInput needs a callback", field="callback")
        started = time.monotonic()
        for first in range(0, self.samples.shape[0], self.block):
            if self._stop.is_set():
                return
            if self.realtime:
                due = started + (first + self.block) / self.rate_hz
                delay = due - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
            block = self.samples[first:first + self.block]
            self.samples_delivered += block.shape[0]
            self.callback(block)
        if self.status_callback is not None:
            self.status_callback(InputStatus("ended", f"{self.name} played to its end",
                                             self.samples_delivered / self.rate_hz))

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name=f"virtual input {self.name}",
                                        daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        """Join the playing thread; True when it has finished."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class LiveSession:
    """Audio blocks in (any thread), synthesized frames out (the consumer's thread).

    Parameters
    ----------
    synthesizer : a :class:`pipeline.live.streaming.LiveSynthesizer`.
    max_seconds : stop taking audio after this much (None: no limit).

    Attributes
    ----------
    frames : every :class:`~pipeline.live.streaming.LiveFrame` produced, in order.
    statuses : every :class:`InputStatus` received.
    ended : True once the input reported "ended" or "lost", or ``max_seconds`` was reached.
    """

    def __init__(self, synthesizer, *, max_seconds: float | None = None) -> None:
        self.synthesizer = synthesizer
        self.max_samples = None if max_seconds is None else int(round(max_seconds * synthesizer.rate_hz))
        self.frames: list[LiveFrame] = []
        self.statuses: list[InputStatus] = []
        self.ended = False
        self._blocks: list[np.ndarray] = []
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._queued = 0
        self._finished = False

    # called on the audio thread ---------------------------------------------------------
    def callback(self, samples: np.ndarray) -> None:
        """Queue a block (cheap; safe from the audio thread)."""
        if self.max_samples is not None:
            room = self.max_samples - self._queued
            if room <= 0:
                self.ended = True
                return
            samples = samples[:room]
        self._queued += samples.shape[0]
        self._queue.put(np.asarray(samples, dtype=np.float32).copy())

    def status_callback(self, status: InputStatus) -> None:
        self.statuses.append(status)
        if status.kind in ("ended", "lost"):
            self.ended = True

    # called on the consumer's thread ----------------------------------------------------
    def process(self, *, timeout_s: float = 0.0) -> list[LiveFrame]:
        """Synthesize every queued block (waiting up to ``timeout_s`` for the first); return the
        new frames."""
        out: list[LiveFrame] = []
        try:
            block = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            return out
        while True:
            self._blocks.append(block)
            out += self.synthesizer.push(block)
            try:
                block = self._queue.get_nowait()
            except queue.Empty:
                break
        self.frames += out
        return out

    def finish(self) -> list[LiveFrame]:
        """Process what is queued and flush the synthesizer (once); return the new frames."""
        if self._finished:
            return []
        out = self.process()
        last = self.synthesizer.flush()
        self.frames += last
        self._finished = True
        return out + last

    @property
    def pending(self) -> bool:
        """True while queued blocks wait for :meth:`process`."""
        return not self._queue.empty()

    @property
    def audio(self) -> np.ndarray:
        """(n,) float32, the audio processed so far."""
        return np.concatenate(self._blocks) if self._blocks else np.zeros(0, dtype=np.float32)

    @property
    def duration_s(self) -> float:
        return sum(b.shape[0] for b in self._blocks) / self.synthesizer.rate_hz


def save_live_take(session: LiveSession, out_dir: str | PathLike, model, *, name: str = "live",
                   notes: tuple[str, ...] = ()) -> Path:
    """Write a live take (module docstring) into ``out_dir``; return the manifest's path.

    Raises
    ------
    FacelabError
        Nothing was captured.
    """


    synth = session.synthesizer
    audio = session.audio
    if audio.shape[0] == 0:
        raise FacelabError("nothing was captured; no take written", path=out_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = frames_to_arrays(session.frames)
    wav, fap, c3d = out / f"{name}.wav", out / f"{name}.fap", out / f"{name}.c3d"
    with atomic_path(wav) as tmp:
        soundfile.write(str(tmp), audio, synth.rate_hz, subtype="FLOAT", format="WAV")
    files = {"audio": wav.name}
    if session.frames:
        fps = synth.fps
        write_fap(FapSequence(fps=fps, values=arrays["faps"], mask=synth.fap_mask.copy()), fap,
                  name=name)
        write_c3d(Trajectories(tuple(model.layout_names), arrays["positions_mm"], fps), c3d)
        files |= {"fap": fap.name, "c3d": c3d.name}
    overflows = sum(s.kind == "overflow" for s in session.statuses)
    lost = any(s.kind == "lost" for s in session.statuses)
    manifest = {"format": format_string(KIND), "kind": "synthesized",
                "description": "live take: audio captured and the face synthesized from it "
                               "(recognised phones, causal smoothing); not a measurement",
                "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "duration_s": float(audio.shape[0] / synth.rate_hz), "rate_hz": synth.rate_hz,
                "fps": float(synth.fps), "n_frames": len(session.frames),
                "lookahead_s": float(synth.lookahead_s), **files,
                "overflows": int(overflows), "lost": bool(lost),
                "notes": [s.message for s in session.statuses if s.kind != "ended"] + list(notes)}
    path = out / f"{name}.toml"
    write_text_atomic(path, tomli_w.dumps(manifest))
    return path
