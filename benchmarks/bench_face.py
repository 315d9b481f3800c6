"""Face playback and video export speed (the MPEG-4 issue: playback >= 30 fps at 640x480 under
Xvfb with software OpenGL while the audio plays, audio/animation drift <= 20 ms over 60 s;
video export >= 2x real time).

Playback: a fresh Python starts its own Xvfb (PyVirtualDisplay), opens a
:class:`widgets.face_view.FaceView` whose 3-D view is 640x480 on the ``xcb`` platform (Mesa's
software OpenGL), and plays a 60 s animation (``--quick``: 10 s) in the Face tab's loop
(``interpolated``; the older nearest-frame loop, ``tab``, a 30 ms coarse timer showing the
nearest 25 fps FAP frame, is kept in the child for comparison): a 20 ms precise timer shows
the face at the clock's position plus the view's
:attr:`~widgets.face_view.FaceView.render_latency_s`, interpolated between FAP frames
(:func:`pipeline.mpeg4.video_export.frames_between`). Two clocks: the timer clock (this machine has
no sound card) and the audio clock fed by a simulated sound device, a thread that pulls
512-sample blocks from the clock's callback at the real sample rate and plays each one block
later (its ``latency``), so the audio path runs as it would while the audio plays. A VTK observer
on the render window's ``EndEvent`` (after the buffer swap) counts the frames drawn and reads
the clock then; drift is |animation time shown - clock position when drawn| (for the device,
the position it has played by its own timeline at that moment, not the clock's estimate).

Export: :func:`pipeline.mpeg4.video_export.export_video` of a 60 s animation (``--quick``: 20 s) with
its audio, in a fresh Python: one track front at 480x480, and two tracks side by side (front
and profile of each, 1920x480, as the demo writes); speed = animation seconds per wall second,
imports excluded.

The animation is synthetic and seeded: open_jaw and the lip FAPs follow smoothed noise at
syllable rate (about 4 Hz), as speech does.
"""
from __future__ import annotations

import json

from benchmarks import common
from benchmarks.common import Row

FPS_TARGET, DRIFT_TARGET_MS, EXPORT_TARGET = 30.0, 20.0, 2.0

_ANIMATION = r"""
import numpy as np
from pipeline.mpeg4.fapu import N_FAPS, FapSequence
from pipeline.mpeg4.video_export import FaceAnimation
from scipy.ndimage import gaussian_filter1d

def speech_like(seconds, fps=25.0, rate=22050, seed=8):
    rng = np.random.default_rng(seed)
    n = int(seconds * fps) + 1
    values = np.zeros((n, N_FAPS))
    mask = np.zeros(N_FAPS, bool)
    jaw = np.clip(gaussian_filter1d(rng.standard_normal(n), 1.5) * 900, 0, None)
    values[:, 2] = jaw                                    # open_jaw
    for fap, gain in ((51, -0.25), (52, -0.4), (53, 0.15), (54, 0.15), (17, 0.2)):
        values[:, fap - 1] = gain * jaw + 40 * gaussian_filter1d(rng.standard_normal(n), 2)
        mask[fap - 1] = True
    mask[2] = True
    t = np.arange(int(seconds * rate)) / rate
    audio = 0.2 * np.sin(2 * np.pi * 150 * t) * (1 + np.interp(t, np.arange(n) / fps, jaw) / 900)
    return FaceAnimation({"synthesized": FapSequence(fps, values, mask)}, audio, rate, "bench")
"""

_PLAYBACK = r"""
import json, os, sys, threading, time
from pyvirtualdisplay import Display
display = Display(visible=False, size=(1280, 1024), color_depth=24)
display.start()
os.environ["QT_QPA_PLATFORM"] = "xcb"
import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtWidgets import QApplication
app = QApplication(sys.argv)
ANIMATION
from pipeline.mpeg4.face_model import load_mike
from pipeline.mpeg4.fap_decoder import FapDecoder
from pipeline.mpeg4.playback import PlaybackClock
from pipeline.mpeg4.video_export import face_vertices, frame_at, frames_between
from widgets.face_view import FaceView

SECONDS, TICK_MS, PROPOSED_TICK_MS, BLOCK = DURATION, 30, 20, 512
animation = speech_like(SECONDS)
seq = animation.tracks["synthesized"]
face = load_mike()
decoder = FapDecoder(face)
displacements = face_vertices(decoder, seq) - decoder.neutral_mm

class Device:
    # A sound device: pulls BLOCK samples every BLOCK / rate seconds from the clock's callback.
    def __init__(self, rate, callback):
        self.rate, self.callback, self.running, self.pulled = rate, callback, False, 0
        self.started_at = None
    def start(self):
        self.running = True
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()
    def run(self):
        self.started_at = time.monotonic()
        while self.running:
            due = self.started_at + self.pulled / self.rate
            time.sleep(max(0.0, due - time.monotonic()))
            self.callback(BLOCK)
            self.pulled += BLOCK
    @property
    def latency(self):
        # block k is pulled at k * BLOCK / rate and played one block later (double buffering)
        return BLOCK / self.rate
    def played_s(self):
        # what has reached the speaker by now, s of audio
        if self.started_at is None:
            return 0.0
        return max(time.monotonic() - self.started_at - self.latency, 0.0)
    def stop(self):
        self.running = False
    close = stop

def run(mode):
    devices = []
    opener = None if mode == "timer" else \
        (lambda r, cb: devices.append(Device(r, cb)) or devices[-1])
    clock = PlaybackClock(duration_s=animation.duration_s, samples=animation.samples,
                          rate_hz=animation.rate_hz, open_stream=opener)
    assert clock.mode == mode, (clock.mode, clock.note)
    view = FaceView(face, title="bench")
    view.show()
    view.resize(640, 480)
    app.processEvents()
    extra = 480 - view.plotter.interactor.height()
    view.resize(640, 480 + extra)
    for _ in range(20):
        app.processEvents()
        time.sleep(0.01)
    window = view.plotter.render_window
    size = tuple(window.GetSize())
    state = {"shown": None}
    frame_buffer = np.empty_like(decoder.neutral_mm)
    drawn, render_ms = [], []
    def position():
        return devices[0].played_s() if devices else clock.position_s()
    def on_start(*_):
        state["t0"] = time.perf_counter()
    def on_end(*_):
        if state["shown"] is not None and clock.playing:
            drawn.append((time.perf_counter(), state["shown"], position()))
            render_ms.append(1e3 * (time.perf_counter() - state["t0"]))
    window.AddObserver("StartEvent", on_start)
    window.AddObserver("EndEvent", on_end)
    def tick():
        try:
            # the proposed loop shows the face at the time it will be on screen
            ahead = view.render_latency_s if LOOP == "interpolated" else 0.0
            show(clock.position_s() + ahead)
        except BaseException as error:      # a failing tick ends the run, and the child
            state["error"] = error
            app.quit()
        if not clock.playing:
            app.quit()
    def show(t):
        if LOOP == "interpolated":      # the face at the clock's time, between FAP frames
            state["shown"] = t
            frames_between(displacements, seq.fps, t, out=frame_buffer)
            np.add(frame_buffer, decoder.neutral_mm, out=frame_buffer)
            view.set_vertices(frame_buffer)
        else:                           # the Face tab today: the nearest FAP frame
            state["shown"] = frame_at(seq, t) / seq.fps
            view.set_vertices(decoder.neutral_mm + displacements[frame_at(seq, t)])
    timer = QTimer()
    if LOOP == "interpolated":
        timer.setTimerType(Qt.TimerType.PreciseTimer)
    timer.setInterval(TICK_MS if LOOP == "tab" else PROPOSED_TICK_MS)
    timer.timeout.connect(tick)
    clock.play()
    timer.start()
    app.exec()
    timer.stop()
    clock.close()
    if "error" in state:
        raise state["error"]
    t, shown, pos = (np.array(c) for c in zip(*drawn))
    drift = np.abs(shown - pos) * 1e3
    keep = pos < animation.duration_s - 0.05
    view.close()
    return {"fps": float((len(t) - 1) / (t[-1] - t[0])), "drift_max_ms": float(drift[keep].max()),
            "drift_p95_ms": float(np.percentile(drift[keep], 95)), "frames": int(len(t)),
            "drift_p99_ms": float(np.percentile(drift[keep], 99)),
            "over_target": int((drift[keep] > 20.0).sum()), "render_ms_max": float(max(render_ms)),
            "gap_ms_max": float(1e3 * np.diff(t).max()),
            "render_ms_median": float(np.median(render_ms)), "size": list(size),
            "seconds": float(t[-1] - t[0])}

out = {mode: run(mode) for mode in ("timer", "audio")}
display.stop()
print(json.dumps(out))
"""

_EXPORT = r"""
import json, os, sys, tempfile, time
ANIMATION
from pipeline.mpeg4.face_model import load_mike
from pipeline.mpeg4.fap_decoder import FapDecoder
from pipeline.mpeg4.video_export import FaceAnimation, export_video
one = speech_like(DURATION)
two = FaceAnimation({"measured": speech_like(DURATION, seed=9).tracks["synthesized"],
                     "synthesized": one.tracks["synthesized"]}, one.samples, one.rate_hz, "two")
face = load_mike()
FapDecoder(face)                                  # imports and caches warm
folder = tempfile.mkdtemp(prefix="bench-face-")
out = {}
for name, animation, view in (("front", one, "front"), ("side-by-side", two, "side-by-side")):
    path = os.path.join(folder, name + ".mp4")
    started = time.perf_counter()
    export_video(animation, path, face=face, view=view, size=(480, 480))
    wall = time.perf_counter() - started
    out[name] = {"wall_s": wall, "speed": animation.duration_s / wall,
                 "bytes": os.path.getsize(path), "seconds": animation.duration_s}
print(json.dumps(out))
"""


def _child(code: str, duration: float, loop: str = "tab") -> dict:
    code = (code.replace("ANIMATION", _ANIMATION).replace("DURATION", repr(float(duration)))
            .replace("LOOP", repr(loop)))
    common.run_child(code)
    return json.loads(common.LAST_STDOUT.strip().splitlines()[-1])


def _uptime() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def run(quick: bool) -> list[Row]:
    seconds = 10.0 if quick else 60.0
    rows = []
    for loop in ("interpolated",):          # the Face tab's loop (app/tabs/face.py tick)
        load = _uptime()
        result = _child(_PLAYBACK, seconds, loop)
        for mode, r in result.items():
            what = (f"face playback, {mode} clock, {loop} loop, {r['size'][0]}x{r['size'][1]}, "
                    f"{r['seconds']:.0f} s, load {load}")
            rows += [Row(f"{what}: frames drawn per second", r["fps"], "fps",
                         f">= {FPS_TARGET:.0f}", r["fps"] >= FPS_TARGET),
                     Row(f"{what}: drift max", r["drift_max_ms"], "ms",
                         f"<= {DRIFT_TARGET_MS:.0f}", r["drift_max_ms"] <= DRIFT_TARGET_MS),
                     Row(f"{what}: drift 95th percentile", r["drift_p95_ms"], "ms",
                         f"<= {DRIFT_TARGET_MS:.0f}", r["drift_p95_ms"] <= DRIFT_TARGET_MS),
                     Row(f"{what}: drift 99th percentile", r["drift_p99_ms"], "ms"),
                     Row(f"{what}: frames over {DRIFT_TARGET_MS:.0f} ms drift",
                         r["over_target"], f"of {r['frames']}"),
                     Row(f"{what}: longest render + swap", r["render_ms_max"], "ms"),
                     Row(f"{what}: render + swap, median", r["render_ms_median"], "ms")]
    load = _uptime()
    result = _child(_EXPORT, 20.0 if quick else 60.0)
    for name, what in (("front", "one track front, 480x480"),
                       ("side-by-side", "two tracks front + profile, 1920x480")):
        r = result[name]
        rows.append(Row(f"video export, {what}, with audio, {r['seconds']:.0f} s animation, "
                        f"load {load}: speed", r["speed"], "x real time",
                        f">= {EXPORT_TARGET:g}", r["speed"] >= EXPORT_TARGET))
    return rows
