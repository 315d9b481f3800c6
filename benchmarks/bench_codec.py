"""Benchmark the lossless video encodings facelab could write: size, encode and decode speed.

Run: ``.venv/bin/python benchmarks/bench_codec.py [--frames 120] [--rounds 3] [--study DIR]``.

On demo frames (rendered here by :class:`pipeline.demo.render.StereoRenderer`, or the first
frames of ``DIR/recordings/take01/left.mkv`` when a study is given), every candidate writes the
same frames through :class:`pipeline.core.video_encoding.LosslessVideoWriter` and is read back
sequentially with OpenCV (``cv2.VideoCapture``, the decoder tracking uses), with PyAV on one
thread and with PyAV's decoding threads (:class:`pipeline.core.video_frames.FrameStream`); every
decoding must give the original pixels. Candidates are measured in turn within
each round (other work on the machine then slows all of them alike) and the table gives the
median over rounds, the worst round and each figure's ratio to HuffYUV's in the same round.
Target (issues #15, #17): the default 40-sentence demo in at most 1 GB, decoding no slower than
HuffYUV. The chosen encoding (:data:`pipeline.core.video_encoding.LOSSLESS`) is listed first.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.video_encoding import (
    FFV1_OPENCV,
    FFV1_SLICED,
    HUFFYUV,
    LOSSLESS,
    LosslessVideoWriter,
    VideoCodec,
)
from pipeline.core.video_frames import FrameStream
from pipeline.demo import rig
from pipeline.demo.render import StereoRenderer
from pipeline.formats.markers import read_markers
from resources import resource_path

FPS = 30.0
#: Frame pairs of the default demo (40 sentences): 133 pairs a sentence, as measured on
#: ``facelab demo --utterances 5 --voices 0 --seed 31`` (665 pairs); two videos per pair.
PAIRS_PER_SENTENCE = 133
DEMO_SENTENCES = 40

CANDIDATES: tuple[VideoCodec, ...] = (
    HUFFYUV,
    FFV1_OPENCV,
    FFV1_SLICED,
    VideoCodec("ffv1-16-slices-range", library="pyav", codec="ffv1", pix_fmt="bgr0",
               options=(("level", "3"), ("slices", "16"), ("slicecrc", "1"), ("coder", "1"),
                        ("context", "0"), ("g", "1")), threads=2),
    VideoCodec("ffv1-4-slices-range", library="pyav", codec="ffv1", pix_fmt="bgr0",
               options=(("level", "3"), ("slices", "4"), ("slicecrc", "1"), ("coder", "1"),
                        ("context", "0"), ("g", "1")), threads=2),
    VideoCodec("x264rgb-qp0-ultrafast", library="pyav", codec="libx264rgb", pix_fmt="bgr24",
               options=(("qp", "0"), ("preset", "ultrafast"), ("g", "1")), threads=2),
    VideoCodec("x264rgb-qp0-veryfast", library="pyav", codec="libx264rgb", pix_fmt="bgr24",
               options=(("qp", "0"), ("preset", "veryfast"), ("g", "1")), threads=2),
)
DECODERS = ("opencv", "pyav-1", "pyav-threads")


@dataclass
class Measured:
    codec: VideoCodec
    bytes_per_frame: float = 0.0
    encode_ms: list[float] = field(default_factory=list)
    decode_ms: dict[str, list[float]] = field(default_factory=lambda: {d: [] for d in DECODERS})
    exact: bool = True
    error: str = ""


def demo_frames(n: int, *, seed: int = 11) -> list[np.ndarray]:
    """``n`` left-camera frames of the demo speaker moving (seed nobody tuned on)."""
    rng = np.random.default_rng(seed)
    layout = read_markers(resource_path("markers.toml"))
    renderer = StereoRenderer(rig.true_rig(rng), layout, rng=rng)
    frames = []
    for k in range(n):
        phase = 2 * np.pi * k / 90.0
        R_head = np.diag([1.0, -1.0, -1.0]) @ cv2.Rodrigues(
            np.array([0.08 * np.sin(phase), 0.3 * np.sin(0.7 * phase), 0.05]))[0]
        t_head = np.array([60.0 + 10 * np.sin(phase), -60.0, 620.0])
        markers = layout.neutral_mm + rng.normal(0, 1.0, layout.neutral_mm.shape)
        frames.append(renderer.render(R_head, t_head, markers, rng=rng).left)
    return frames


def study_frames(study: Path, n: int) -> list[np.ndarray]:
    video = FrameStream(study / "recordings" / "take01" / "left.mkv")
    frames = []
    while len(frames) < n and (frame := video.read()) is not None:
        frames.append(frame)
    video.close()
    return frames


def _decode(path: Path, decoder: str) -> list[np.ndarray]:
    backend, threads = {"opencv": ("opencv", 1), "pyav-1": ("pyav", 1),
                        "pyav-threads": ("pyav", 0)}[decoder]
    video = FrameStream(path, threads=threads, backend=backend)
    frames = []
    while (frame := video.read()) is not None:
        frames.append(frame)
    video.close()
    return frames


def measure_round(frames: list[np.ndarray], results: list[Measured], folder: Path) -> None:
    """One round: every candidate encodes, then each decoder reads, in turn."""
    for m in results:
        if m.error:
            continue
        path = folder / f"{m.codec.label}.mkv"
        started = time.perf_counter()
        try:
            with LosslessVideoWriter(path, fps=FPS, codec=m.codec) as writer:
                for frame in frames:
                    writer.write(frame)
        except Exception as error:  # noqa: BLE001 - an encoder this FFmpeg lacks: say so, go on
            m.error = str(error)
            continue
        m.encode_ms.append(1e3 * (time.perf_counter() - started) / len(frames))
        m.bytes_per_frame = path.stat().st_size / len(frames)
        for decoder in DECODERS:
            started = time.perf_counter()
            decoded = _decode(path, decoder)
            m.decode_ms[decoder].append(1e3 * (time.perf_counter() - started) / len(frames))
            m.exact &= len(decoded) == len(frames) and all(
                np.array_equal(a, b) for a, b in zip(decoded, frames))
        path.unlink()


def measure(frames: list[np.ndarray], rounds: int,
            candidates: tuple[VideoCodec, ...] = CANDIDATES) -> list[Measured]:
    ordered = [LOSSLESS] + [c for c in candidates if c != LOSSLESS]
    results = [Measured(c) for c in ordered]
    with tempfile.TemporaryDirectory(prefix="bench-codec-") as tmp:
        for _ in range(rounds):
            measure_round(frames, results, Path(tmp))
    return results


def _ratio(values: list[float], reference: list[float]) -> float:
    return statistics.median(v / r for v, r in zip(values, reference))


def print_table(results: list[Measured], *, pairs: int) -> None:
    ref = next(m for m in results if m.codec == HUFFYUV)
    print(f"median of {len(ref.encode_ms)} rounds (worst round in brackets); x: ratio to "
          f"huffyuv in the same round; GB: {pairs} pairs (2 videos each)")
    head = (f"{'encoding':24s} {'KB/frame':>9s} {'GB demo':>8s} {'encode ms':>16s} "
            + " ".join(f"{d + ' ms':>22s}" for d in DECODERS) + "  exact")
    print(head)
    print("-" * len(head))
    for m in results:
        if m.error:
            print(f"{m.codec.label:24s} not measured: {m.error}")
            continue
        cells = [f"{m.codec.label:24s}", f"{m.bytes_per_frame / 1e3:9.1f}",
                 f"{m.bytes_per_frame * 2 * pairs / 1e9:8.2f}",
                 f"{statistics.median(m.encode_ms):5.1f} ({max(m.encode_ms):5.1f}) "
                 f"{_ratio(m.encode_ms, ref.encode_ms):4.1f}x"]
        for d in DECODERS:
            ms = m.decode_ms[d]
            cells.append(f"{statistics.median(ms):8.1f} ({max(ms):5.1f}) "
                         f"{_ratio(ms, ref.decode_ms[d]):4.1f}x")
        print(" ".join(cells) + ("  yes" if m.exact else "  NO"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--study", type=Path, default=None,
                        help="read frames from this demo study's take01 instead of rendering")
    args = parser.parse_args()
    frames = (study_frames(args.study, args.frames) if args.study else demo_frames(args.frames))
    print(f"{len(frames)} frames {frames[0].shape[1]}×{frames[0].shape[0]} "
          f"({'from ' + str(args.study) if args.study else 'rendered, seed 11'})")
    results = measure(frames, args.rounds)
    print_table(results, pairs=PAIRS_PER_SENTENCE * DEMO_SENTENCES)


def run(quick: bool = False) -> list:
    """For ``python -m benchmarks``: size and decode speed of the chosen encoding vs HuffYUV."""
    from benchmarks.common import Row  # deferred: the script also runs without the package

    frames = demo_frames(40 if quick else 120)
    results = measure(frames, 2 if quick else 3)
    pairs = PAIRS_PER_SENTENCE * DEMO_SENTENCES
    ref = next(m for m in results if m.codec == HUFFYUV)
    rows = []
    for m in results:
        if m.error:
            continue
        chosen = " (chosen)" if m.codec == LOSSLESS else ""
        gb = m.bytes_per_frame * 2 * pairs / 1e9
        decode = statistics.median(m.decode_ms["pyav-threads"])
        ratio = _ratio(m.decode_ms["pyav-threads"], ref.decode_ms["pyav-threads"])
        rows += [
            Row(f"codec {m.codec.label}{chosen}: 40-sentence demo, extrapolated", gb, "GB",
                "<= 1", gb <= 1.0),
            Row(f"codec {m.codec.label}{chosen}: sequential decode, PyAV threads", decode,
                "ms/frame", "<= huffyuv", ratio <= 1.05),
            Row(f"codec {m.codec.label}{chosen}: exact round trip (cv2 and PyAV)", float(m.exact),
                "", "1", m.exact),
        ]
    return rows


if __name__ == "__main__":
    main()
