"""``facelab record``: synchronized stereo video and audio into a recording folder."""
from __future__ import annotations

import argparse
import os
import signal
from pathlib import Path

from app.commands import progress_bar
from pipeline.core.errors import FacelabError


def _relative(path: Path | None, folder: Path, default: str) -> str:
    """``path`` as the manifest stores it: relative to the recording folder."""
    if path is None:
        return default
    return Path(os.path.relpath(path.resolve(), folder.resolve())).as_posix()


def _sources(args: argparse.Namespace):
    from pipeline.capture.sources import (
        OpenCVCamera,
        SoundDeviceMicrophone,
        VirtualTake,
    )  # deferred: CLI start-up, facelab --help loads no stage

    if args.virtual is not None:
        take = VirtualTake(args.virtual, realtime=not args.fast)
        cameras = (take.side_by_side_camera(),) if args.side_by_side else take.cameras()
        return cameras, take.microphone()
    width = 2 * args.width if args.side_by_side else args.width
    cameras = (OpenCVCamera(args.left, width=width, height=args.height, fps=args.fps),)
    if not args.side_by_side:
        cameras += (OpenCVCamera(args.right, width=args.width, height=args.height, fps=args.fps),)
    device = int(args.audio) if args.audio is not None and args.audio.isdigit() else args.audio
    return cameras, SoundDeviceMicrophone(device, sample_rate_hz=args.rate)


def run(args: argparse.Namespace) -> int:
    from pipeline.capture.recorder import Recorder  # deferred: CLI start-up, facelab --help loads no stage
    from pipeline.capture.sources import (
        describe_devices,
        list_devices,
    )  # deferred: CLI start-up, facelab --help loads no stage

    if args.list_devices:
        print(describe_devices(list_devices()))
        return 0
    if args.out is None:
        raise FacelabError("--out REC_DIR is required (or use --list-devices)", field="record")
    cameras, microphone = _sources(args)
    recorder = Recorder(args.out, cameras=cameras, microphone=microphone, speaker=args.speaker,
                        calibration=_relative(args.calibration, args.out, "calibration.yaml"),
                        markers=_relative(args.markers, args.out, "markers.toml"),
                        text=args.text, fps=args.fps, duration_s=args.duration,
                        overwrite=args.force)
    # Without --duration Ctrl-C is the normal way to stop (complete); with it, Ctrl-C cuts short.
    interrupted = []
    previous = signal.getsignal(signal.SIGINT)
    if args.duration is None:
        signal.signal(signal.SIGINT, lambda *_: recorder.stop("stopped with Ctrl-C"))
    else:
        signal.signal(signal.SIGINT, lambda *_: interrupted.append(True))
    try:
        with progress_bar("recording") as progress:
            result = recorder.run(progress=progress, cancel=lambda: bool(interrupted))
    finally:
        signal.signal(signal.SIGINT, previous)
    state = "complete" if result.complete else "INCOMPLETE"
    print(f"{result.folder}: {state}, {result.n_frames} frame pairs, {result.frames_dropped} "
          f"dropped, {result.audio_duration_s:.2f} s of audio" + (f" ({result.note})" if result.note else ""))
    return 0 if result.complete else 1


def register(sub) -> None:
    p = sub.add_parser("record", help="record stereo video and audio into a recording folder",
                       description="Record two USB cameras (or one side-by-side stereo camera) "
                                   "and a microphone: lossless (HuffYUV) video, WAV audio and frames.csv with "
                                   "every frame's time on the audio clock. Without --duration, "
                                   "Ctrl-C stops the recording; with it, Ctrl-C cuts it short "
                                   "(complete = false). Exit status 1 when the recording is "
                                   "incomplete (everything written so far is kept).")
    p.add_argument("--out", type=Path, help="recording folder to write (REC_DIR)")
    p.add_argument("--left", type=int, default=0, help="OpenCV index of the left camera (default 0)")
    p.add_argument("--right", type=int, default=1, help="OpenCV index of the right camera (default 1)")
    p.add_argument("--side-by-side", action="store_true",
                   help="one stereo camera (--left) delivering both images side by side")
    p.add_argument("--audio", default=None,
                   help="sounddevice input device (index or name; default: the default input)")
    p.add_argument("--rate", type=int, default=48000, help="audio sample rate, Hz (default 48000)")
    p.add_argument("--fps", type=float, default=30.0, help="camera frame rate, Hz (default 30)")
    p.add_argument("--width", type=int, default=640, help="image width per camera (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height (default 480)")
    p.add_argument("--speaker", default="spk01", help="speaker id for the manifest")
    p.add_argument("--calibration", type=Path, help="rig calibration.yaml the manifest refers to")
    p.add_argument("--markers", type=Path, help="markers.toml the manifest refers to")
    p.add_argument("--text", default="", help="transcript of the take")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds of audio")
    p.add_argument("--list-devices", action="store_true",
                   help="list the cameras (indices 0-9) and audio inputs, then exit")
    p.add_argument("--virtual", type=Path, metavar="TAKE_DIR",
                   help="play a recorded take as cameras and microphone instead of devices")
    p.add_argument("--fast", action="store_true", help="with --virtual: as fast as possible")
    p.add_argument("--force", action="store_true", help="replace a recording already in --out")
    p.set_defaults(func=run)
