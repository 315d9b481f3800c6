"""Demo takes: sentences placed on one audio clock, the face and head moving, stereo video rendered.

Consumes the audio-visual speaker's synthesized sentences; produces :class:`TakeJob` values
(audio, frame times, true head-frame marker positions and head pose per frame) and, through
:func:`render_takes`, the recording folders' video files with the true 2-D marker positions.
"""
from __future__ import annotations

import multiprocessing
import multiprocessing as mp
import os
import queue as queue_module
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from pipeline.core.errors import CancelFn, CancelledError, FacelabError, ProgressFn, no_progress
from pipeline.core.video_encoding import LOSSLESS, LosslessVideoWriter
from pipeline.demo.articulation import SpeakerStyle, simulate_articulation
from pipeline.demo.head_motion import simulate_head_pose
from pipeline.demo.lab_config import HeadConfig, ImagingConfig, OccluderEvent
from pipeline.demo.occluders import Capsule, merge, occluder_frames
from pipeline.demo.render import StereoRenderer, StickerVariation
from pipeline.demo.rig import camera_poses
from pipeline.demo.truth import write_recording_files
from pipeline.formats.markers import read_markers
from pipeline.speech.espeak import PhoneTiming, Speech

FPS = 30.0
#: Camera latency: the first video frame is captured this long after the first audio sample.
FIRST_FRAME_S = 147 / 22050
#: Encoding of the demo's videos: facelab's one lossless encoding, as ``facelab record`` writes.
VIDEO_CODEC = LOSSLESS


@dataclass(frozen=True)
class UtteranceSpec:
    """One sentence as one speaker reads it: prosody drawn from the seed."""
    uid: str
    text: str
    words: tuple[str, ...]
    rate_factor: float
    emphasis: tuple[float, ...]


@dataclass(frozen=True)
class PlacedUtterance:
    spec: UtteranceSpec
    speech: Speech
    start_s: float          # on the take's audio clock
    start_frame: int        # video frame whose time equals start_s

    @property
    def end_s(self) -> float:
        return self.start_s + len(self.speech.audio) / self.speech.sample_rate


@dataclass(frozen=True)
class TakePlan:
    name: str
    utterances: tuple[PlacedUtterance, ...]
    audio: np.ndarray       # (n,) float32, the take's microphone signal
    sample_rate: int
    frame_times_s: np.ndarray   # (N,) capture time of each stereo frame on the audio clock


@dataclass(frozen=True)
class TakeJob:
    plan: TakePlan
    phones: tuple[PhoneTiming, ...]   # tiling the whole take, take clock
    markers_head_mm: np.ndarray   # (N, M, 3) true head-frame positions
    R_head: np.ndarray      # (N, 3, 3) head -> rig rotation
    t_head_mm: np.ndarray   # (N, 3) head origin in the rig frame
    params: np.ndarray      # (N, P) articulatory parameters
    param_names: tuple[str, ...]
    occluders: tuple[tuple[Capsule, ...], ...]   # per frame: the occluding capsules
    gain: np.ndarray | None = None    # (N,) the scene's brightness per frame; None = constant

    @property
    def name(self) -> str:
        return self.plan.name


def av_style(seed: int):
    """The audio-visual speaker's face style (shared by every voice's visual truth)."""

    return SpeakerStyle.random(np.random.default_rng([seed, 6]))


def plan_takes(specs, speeches, *, per_take: int, rng: np.random.Generator,
               fps: float = FPS) -> list[TakePlan]:
    """Group sentences into takes and place them, frame-aligned, on each take's audio clock."""
    plans = []
    for t, first in enumerate(range(0, len(specs), per_take)):
        chunk = list(zip(specs[first:first + per_take], speeches[first:first + per_take]))
        sr = chunk[0][1].sample_rate
        placed, cursor = [], rng.uniform(0.5, 0.8)
        for spec, speech in chunk:
            frame = int(np.ceil((cursor - FIRST_FRAME_S) * fps))
            start = FIRST_FRAME_S + frame / fps
            placed.append(PlacedUtterance(spec, speech, start, frame))
            cursor = start + len(speech.audio) / sr + rng.uniform(0.7, 1.2)
        duration = placed[-1].end_s + rng.uniform(0.5, 0.8)
        audio = _mix_audio(placed, duration, sr, rng)
        n_frames = int(np.floor((duration - FIRST_FRAME_S) * fps)) + 1
        times = FIRST_FRAME_S + np.arange(n_frames) / fps
        plans.append(TakePlan(f"take{t + 1:02d}", tuple(placed), audio, sr, times))
    return plans


def _mix_audio(placed, duration_s: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """Room noise, a breath before some sentences, and the sentences themselves."""
    n = int(round(duration_s * sr))
    audio = (rng.normal(0.0, 10 ** (-58 / 20), n)).astype(np.float32)
    for p in placed:
        i0 = int(round(p.start_s * sr))
        seg = p.speech.audio.astype(np.float32)
        audio[i0:i0 + len(seg)] += seg[: max(0, n - i0)]
        if rng.random() < 0.5 and i0 > int(0.45 * sr):      # an audible inhalation
            k = int(0.3 * sr)
            breath: np.ndarray = rng.normal(0.0, 1.0, k).astype(np.float32)
            breath = np.convolve(breath, np.ones(8) / 8, mode="same")
            breath *= 0.004 * np.hanning(k).astype(np.float32)
            j0 = i0 - int(0.4 * sr)
            audio[j0:j0 + k] += breath
    return np.clip(audio, -1.0, 1.0)


def _segment_phones(utt: PlacedUtterance, seg_start: float, seg_end: float) -> list[PhoneTiming]:
    """The utterance's phones on the take clock, padded with ``sil`` to [seg_start, seg_end]."""
    phones = [replace(p, start_s=p.start_s + utt.start_s, end_s=p.end_s + utt.start_s)
              for p in utt.speech.phones]
    first, last = phones[0], phones[-1]
    if first.label == "sil":
        phones[0] = replace(first, start_s=seg_start)
    else:
        phones.insert(0, replace(first, label="sil", start_s=seg_start,
                                 end_s=first.start_s, word_index=-1))
    if last.label == "sil":
        phones[-1] = replace(phones[-1], end_s=seg_end)
    else:
        phones.append(replace(last, label="sil", start_s=last.end_s, end_s=seg_end,
                              word_index=-1))
    return phones


def simulate_take(plan: TakePlan, *, layout, style, rng: np.random.Generator,
                  occluders: tuple[OccluderEvent, ...] = (), calibration=None,
                  head: HeadConfig = HeadConfig(), imaging: ImagingConfig = ImagingConfig(),
                  head_distance_mm: float = 600.0) -> TakeJob:
    """Facial motion per sentence (each with its own prosody) and head motion for the take.

    ``calibration`` is the (true) rig the take is filmed with: the head is centred between its
    cameras, ``head_distance_mm`` in front of them (:func:`pipeline.demo.head_motion.base_pose`);
    None = an ideal parallel rig. ``occluders`` are this take's occlusion events, ``head`` the
    head motion (:class:`~pipeline.demo.lab_config.HeadConfig`), ``imaging`` the light changes
    (:class:`~pipeline.demo.lab_config.ImagingConfig`)."""

    times = plan.frame_times_s
    n = len(times)
    starts = [0] + [u.start_frame for u in plan.utterances[1:]] + [n]
    bounds = [times[0] - 0.5 / FPS] + [u.start_s for u in plan.utterances[1:]] + \
             [times[-1] + 0.5 / FPS]
    neutral = layout.neutral_mm
    markers = np.repeat(neutral[None], n, axis=0)
    all_phones: list[PhoneTiming] = []
    params: np.ndarray | None = None
    names: tuple[str, ...] = ()
    word_times: list[tuple[float, float]] = []
    word_emphasis: list[float] = []
    for k, utt in enumerate(plan.utterances):
        phones = _segment_phones(utt, bounds[k], bounds[k + 1])
        seg = slice(starts[k], starts[k + 1])
        motion = simulate_articulation(phones, times_s=times[seg], layout=layout,
                                       word_emphasis=utt.spec.emphasis,
                                       rate_factor=utt.spec.rate_factor, style=style, rng=rng)
        markers[seg] = neutral[None] + motion.displacement_mm
        if params is None:
            params = np.zeros((n, motion.params.shape[1]))
            names = motion.param_names
        params[seg] = motion.params
        all_phones.extend(phones)
        for w in utt.speech.words:
            word_times.append((w.start_s + utt.start_s, w.end_s + utt.start_s))
        word_emphasis.extend(utt.spec.emphasis)
    if params is None:
        raise FacelabError(f"take {plan.name!r} has no utterances to simulate", field="utterances")
    pose = simulate_head_pose(times, rng=rng, word_times=np.array(word_times),
                              word_emphasis=np.array(word_emphasis), calibration=calibration,
                              amplitude=head.amplitude, distance_mm=head_distance_mm,
                              turn_deg=head.turn_deg, n_turns=head.turns_per_take)
    R, t = pose.matrices()
    frames = [occluder_frames(e.kind, R, t, layout, rng=rng, **_event_frames(plan, e))
              for e in occluders]
    capsules = merge(*frames) if frames else tuple(() for _ in range(n))
    gain = (_lighting(times, imaging, rng) if imaging.changes_per_take > 0 else None)
    return TakeJob(plan, tuple(all_phones), markers, R, t, params, names, capsules, gain)


def _event_frames(plan: TakePlan, event: OccluderEvent) -> dict[str, int]:
    """The frames an occlusion event covers: ``first`` and ``length`` (the demo's pen: the
    middle of the take, 1.2 s)."""
    n = len(plan.frame_times_s)
    length = int(event.duration_s * FPS)
    if event.at_s is None:
        first = n // 2
    else:
        first = int(np.searchsorted(plan.frame_times_s, event.at_s))
    if length < 2 or first + length > n:
        raise FacelabError(f"the {event.kind} from {event.at_s if event.at_s is not None else 'mid-take'} "
                           f"s for {event.duration_s} s does not fit in {plan.name} "
                           f"({n / FPS:.1f} s)", field="occluder")
    return {"first": first, "length": length}


def _lighting(times: np.ndarray, imaging: ImagingConfig, rng: np.random.Generator) -> np.ndarray:
    """(N,) brightness per frame: ``changes_per_take`` changes at random times, each a 0.3 s
    ramp to a new level within ±``depth`` of the usual light, which then holds."""
    gain = np.ones(times.size)
    level = 1.0
    at = np.sort(rng.uniform(times[0], times[-1], imaging.changes_per_take))
    for when in at:
        new = 1.0 + rng.uniform(-imaging.depth, imaging.depth)
        ramp = np.clip((times - when) / 0.3, 0.0, 1.0)
        gain = np.where(times >= when, level + (new - level) * ramp, gain)
        level = new
    return gain


def blur_vectors(job: TakeJob, calibration, exposure_s: float) -> np.ndarray:
    """(N, 2, 2) per frame and camera the image motion (px) of the face during an exposure of
    ``exposure_s``: the face centre's image velocity (central difference of the head pose)
    times the exposure."""
    n = len(job.R_head)
    centre = job.markers_head_mm.mean(axis=(0, 1))
    rig = np.einsum("nij,j->ni", job.R_head, centre) + job.t_head_mm
    out = np.zeros((n, 2, 2))
    if n < 2:
        return out
    for c, ((K, D), (R, t)) in enumerate(zip(((calibration.K1, calibration.D1),
                                              (calibration.K2, calibration.D2)),
                                             camera_poses(calibration))):
        px = cv2.projectPoints(rig @ np.asarray(R).T + t, np.zeros(3), np.zeros(3),
                               np.asarray(K, float), np.asarray(D, float))[0].reshape(-1, 2)
        velocity = np.gradient(px, axis=0) * FPS                # px/s
        out[:, c] = velocity * exposure_s
    return out


def simulate_utterance(speech, spec, *, layout, style, rng: np.random.Generator,
                       fps: float = FPS):
    """The face's motion for one sentence read by any voice, at frames k / fps of its audio."""

    duration = len(speech.audio) / speech.sample_rate
    times = np.arange(int(np.ceil(duration * fps))) / fps
    return simulate_articulation(list(speech.phones), times_s=times, layout=layout,
                                 word_emphasis=spec.emphasis, rate_factor=spec.rate_factor,
                                 style=style, rng=rng)


# ---------------------------------------------------------------------------------- rendering

def _render_one(args, report=None, cancel: CancelFn | None = None):
    """Render one take's stereo video into its recording folder; return the true 2-D points."""


    index, folder, job, calibration, seed = args
    renderer = StereoRenderer(calibration, job["layout"], rng=np.random.default_rng([seed, 10]),
                              stickers=job.get("stickers"))
    frame_rng = np.random.default_rng([seed, 11, index])
    n = len(job["R"])
    points = np.zeros((n, 2, job["markers"].shape[1], 2))
    visible = np.zeros((n, 2, job["markers"].shape[1]), dtype=bool)
    # Lossless (pipeline.core.video_encoding.LOSSLESS; benchmarks/bench_codec.py measures the
    # candidates): each file is written under a temporary name and renamed once it holds all n.
    with LosslessVideoWriter(Path(folder) / "left.mkv", fps=FPS, codec=VIDEO_CODEC) as left, \
            LosslessVideoWriter(Path(folder) / "right.mkv", fps=FPS, codec=VIDEO_CODEC) as right:
        for k in range(n):
            pair = renderer.render(job["R"][k], job["t"][k], job["markers"][k],
                                   occluders=job["occluders"][k], rng=frame_rng,
                                   gain=1.0 if job.get("gain") is None else float(job["gain"][k]),
                                   blur_px=None if job.get("blur") is None else job["blur"][k])
            left.write(pair.left)
            right.write(pair.right)
            points[k], visible[k] = pair.points_px, pair.visible
            if k % 15 == 14 and report is not None:
                report(index, 15)
            if cancel is not None and cancel():
                raise CancelledError("cancelled")
    return index, points, visible


_QUEUE = None


def _worker_init(q) -> None:
    global _QUEUE
    _QUEUE = q


def _worker(args):
    return _render_one(args, report=lambda i, k: _QUEUE.put(k))


def render_takes(study: Path, jobs: list[TakeJob], *, calibration, seed: int,
                 workers: int | None = None, stickers: StickerVariation | None = None,
                 exposure_s: float = 0.0, layout=None,
                 progress: ProgressFn | None = None, cancel: CancelFn | None = None) -> dict:
    """Write every take's recording folder (FORMATS.md §3); return the true 2-D points.

    ``stickers`` varies the stickers' size and colour (:class:`~pipeline.demo.render.StickerVariation`);
    ``exposure_s`` > 0 blurs each frame along the face's image motion during that exposure.
    ``layout`` is the markers in the demo face's frame (default: the study's ``markers.toml``).

    Returns
    -------
    dict
        take name -> ((N, 2, M, 2) true image points in px, (N, 2, M) visibility), camera 0 = left.
    """


    folders = []
    for job in jobs:
        folder = study / "recordings" / job.name
        write_recording_files(folder, job)
        folders.append(folder)
    total = sum(len(j.R_head) for j in jobs)
    done = 0
    report = progress or no_progress
    layout = layout if layout is not None else _layout_of(study)
    tasks = [(i, str(folders[i]), {"R": j.R_head, "t": j.t_head_mm, "markers": j.markers_head_mm,
                                   "occluders": j.occluders, "layout": layout, "stickers": stickers,
                                   "gain": j.gain,
                                   "blur": blur_vectors(j, calibration, exposure_s)
                                   if exposure_s > 0 else None},
              calibration, seed) for i, j in enumerate(jobs)]
    workers = workers or min(4, os.cpu_count() or 1)
    results = {}
    if workers <= 1 or len(jobs) == 1:
        for task in tasks:
            def tick(i, k):
                nonlocal done
                done += k
                report(done / total, f"rendering {jobs[i].name}")
            idx, pts, vis = _render_one(task, report=tick, cancel=cancel)
            results[idx] = (pts, vis)
    else:
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        with ctx.Pool(workers, initializer=_worker_init, initargs=(q,)) as pool:
            collector = _collect(pool.imap_unordered(_worker, tasks), results)
            while len(results) < len(tasks):
                if cancel is not None and cancel():
                    pool.terminate()
                    raise CancelledError("cancelled")
                try:
                    done += q.get(timeout=0.2)
                    report(min(done / total, 1.0), "rendering stereo video")
                except queue_module.Empty:
                    pass
                collector()
    return {jobs[i].name: results[i] for i in range(len(jobs))}


def _collect(iterator, results):
    """Non-blocking draining of imap_unordered results (via its internal timeout)."""

    def pull():
        while True:
            try:
                idx, pts, vis = iterator.next(timeout=0.01)
            except (StopIteration, multiprocessing.TimeoutError):
                return
            results[idx] = (pts, vis)
    return pull


def _layout_of(study: Path):

    return read_markers(study / "markers.toml")

