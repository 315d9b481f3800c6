"""Files of the demo study: what the pipeline reads, and the ground truth it is checked against.

Consumes the demo's simulated takes and voices; produces the study's files through the format
writers of :mod:`pipeline.formats` (all atomic). The ``truth/`` folder is documented in
docs/demo-lab.md ("Truth files"); nothing outside the tests and the evaluation reads it.
"""
from __future__ import annotations

import shutil
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np
import soundfile as sf
import tomli_w
from scipy.spatial.transform import Rotation

from pipeline import __version__
from pipeline.core.atomic import atomic_path, write_text_atomic
from pipeline.demo.rig import render_board_views, write_board_spec
from pipeline.formats.calibration import write_calibration
from pipeline.formats.markers import write_markers
from pipeline.formats.recording import (
    RecordingManifest,
    Utterance,
    write_frames_csv,
    write_manifest,
    write_utterances_csv,
)
from pipeline.formats.textgrid import Alignment, Interval, write_textgrid
from pipeline.formats.trajectories import Trajectories, write_c3d
from resources import resource_path

AV_NAME = "spk01"


def write_study_files(study: Path, *, seed: int, texts: dict, av_speaker, voices,
                      calibration, rig: str = "converging", markers: Path | None = None,
                      layout=None) -> None:
    """study.toml, the layout (a copy of ``markers``, default the shipped one), the sentence list,
    the rig calibration and the voices' truth."""

    (study / "truth").mkdir(parents=True, exist_ok=True)
    meta = {"format": "facelab-study/1", "name": study.name.split(".building-")[0].lstrip("."),
            "created_by": f"facelab {__version__} demo",
            "demo": {"seed": seed, "utterances": len(texts), "voices": len(voices),
                     "av_speaker": av_speaker.name, "rig": rig}}
    write_text_atomic(study / "study.toml", tomli_w.dumps(meta))
    if layout is not None and head_frame_origin(layout).any():   # its own head frame
        write_markers(study_layout(layout), study / "markers.toml")
    else:
        shutil.copyfile(markers or resource_path("markers.toml"), study / "markers.toml")
    shutil.copyfile(resource_path("sentences_tr.txt"), study / "sentences.txt")
    write_calibration(calibration, study / "rig" / "calibration.yaml")
    write_calibration(calibration, study / "truth" / "calibration.yaml")
    speakers = {"format": "facelab-demo-voices/1",
                "speaker": [dict(asdict(av_speaker), kind="audio-visual")] +
                           [dict(asdict(v), kind="audio-only") for v in voices],
                "sentences": [{"id": uid, "text": text} for uid, text in texts.items()]}
    write_text_atomic(study / "truth" / "voices.toml", tomli_w.dumps(speakers))


def write_board(study: Path, calibration, *, rng: np.random.Generator, n_views: int = 20,
                progress=None, cancel=None, distance_mm: tuple[float, float] = (400.0, 800.0)) -> None:
    """ChArUco board views of both cameras, the board description and the true board poses
    (``progress(fraction, message)`` and ``cancel()`` as :func:`render_board_views` takes them)."""

    folder = study / "rig" / "board"
    rows = ["view,rvec_x,rvec_y,rvec_z,t_x_mm,t_y_mm,t_z_mm"]
    views = render_board_views(calibration, n_views=n_views, rng=rng, progress=progress, cancel=cancel,
                               distance_mm=distance_mm)
    for k, (left, right, pose) in enumerate(views):
        for side, image in (("left", left), ("right", right)):
            with atomic_path(folder / f"{side}_{k:03d}.png") as tmp:
                if not cv2.imwrite(str(tmp), image):
                    raise OSError(f"could not write {tmp}")
        rvec, tvec = _pose_vectors(pose)
        rows.append(",".join([str(k)] + [repr(float(v)) for v in (*rvec, *tvec)]))
    write_board_spec(folder / "board.toml")
    write_text_atomic(study / "truth" / "board_poses.csv", "\n".join(rows) + "\n")


def _pose_vectors(pose) -> tuple[np.ndarray, np.ndarray]:
    """(rvec, tvec) from a board pose given as (R, t), (rvec, tvec) or a 4×4 matrix."""
    if isinstance(pose, np.ndarray) and pose.shape == (4, 4):
        return Rotation.from_matrix(pose[:3, :3]).as_rotvec(), pose[:3, 3]
    a, b = pose
    a = np.asarray(a, dtype=float)
    rvec = Rotation.from_matrix(a).as_rotvec() if a.shape == (3, 3) else a.reshape(3)
    return rvec, np.asarray(b, dtype=float).reshape(3)


def write_recording_files(folder: Path, job) -> None:
    """recording.toml, audio.wav, frames.csv and utterances.csv of one take (video comes later)."""
    plan = job.plan
    folder.mkdir(parents=True, exist_ok=True)
    write_manifest(RecordingManifest(speaker=AV_NAME, fps=30.0,
                                     calibration="../../rig/calibration.yaml",
                                     markers="../../markers.toml", neutral_frame=0),
                   folder / "recording.toml")
    _write_wav(folder / "audio.wav", plan.audio, plan.sample_rate)
    write_frames_csv(folder / "frames.csv", np.stack([plan.frame_times_s] * 2, axis=1))
    write_utterances_csv(folder / "utterances.csv",
                         [Utterance(u.spec.uid, u.start_s, u.end_s, u.spec.text)
                          for u in plan.utterances])


def _write_wav(path: Path, audio: np.ndarray, rate: int) -> None:
    with atomic_path(path) as tmp:
        sf.write(str(tmp), np.asarray(audio, dtype=np.float32), rate, subtype="PCM_16")


def truth_alignment(phones, words, duration: float, offset: float = 0.0) -> Alignment:
    """An Alignment from phone timings (and word timings) shifted by ``-offset``."""
    ph: list[Interval] = []
    for p in phones:
        a, b = max(p.start_s - offset, 0.0), min(p.end_s - offset, duration)
        if b > a:
            if ph and ph[-1].label == p.label == "sil":
                ph[-1] = Interval(ph[-1].start_s, b, "sil")
            else:
                ph.append(Interval(a, b, p.label))
    ph[0] = Interval(0.0, ph[0].end_s, ph[0].label)
    ph[-1] = Interval(ph[-1].start_s, duration, ph[-1].label)
    wd, cursor = [], 0.0
    for w in words or ():
        a, b = max(w.start_s - offset, cursor), min(w.end_s - offset, duration)
        if b <= a:
            continue
        if a > cursor:
            wd.append(Interval(cursor, a, ""))
        wd.append(Interval(a, b, w.text))
        cursor = b
    if cursor < duration:
        wd.append(Interval(cursor, duration, ""))
    return Alignment(tuple(ph), tuple(wd) if words else None, duration)


def head_frame_origin(layout) -> np.ndarray:
    """Where the layout's head frame has its origin in the demo face's frame (mm): the centroid
    of its rigid markers' neutral positions (FORMATS.md, "Head frame"). The demo's face
    (:mod:`pipeline.demo.head_surface`) is built so that the shipped layout's centroid is 0; a
    layout with other rigid markers (the paper-minimal one, a user's) has its own origin, and
    its truth is written in its own head frame."""
    origin = np.asarray(layout.neutral_mm, float)[layout.rigid_indices].mean(axis=0)
    return np.where(np.abs(origin) < 1e-6, 0.0, origin)


def study_layout(layout):
    """The layout as the study's ``markers.toml`` gives it: neutral positions in its own head
    frame (:func:`head_frame_origin` at 0)."""
    origin = head_frame_origin(layout)
    return replace(layout, markers=tuple(replace(m, neutral_mm=np.asarray(m.neutral_mm, float) - origin)
                                         for m in layout.markers))


def write_take_truth(study: Path, job, truth_2d, *, layout) -> None:
    """truth/takes/<take>/: 3-D positions (rig and head frame), 2-D points, head pose, phones;
    truth/speakers/spk01/<uid>: the audio-visual speaker's per-utterance phones and motion.
    Head-frame truth is in the layout's own head frame (:func:`head_frame_origin`)."""
    folder = study / "truth" / "takes" / job.name
    labels = layout.names
    origin = head_frame_origin(layout)
    rig = np.einsum("nij,nmj->nmi", job.R_head, job.markers_head_mm) + job.t_head_mm[:, None]
    head = job.markers_head_mm - origin
    write_c3d(Trajectories(labels, rig, 30.0), folder / "rig.c3d")
    write_c3d(Trajectories(labels, head, 30.0), folder / "head.c3d")
    _write_positions(folder / "positions.csv", rig, head, labels)
    _write_points(folder / "points2d.csv", truth_2d, labels)
    _write_pose(folder / "head_pose.csv", job, origin)
    _write_params(folder / "articulation.csv", job)
    plan = job.plan
    duration = len(plan.audio) / plan.sample_rate
    words = [replace(w, start_s=w.start_s + u.start_s, end_s=w.end_s + u.start_s)
             for u in plan.utterances for w in u.speech.words]
    write_textgrid(truth_alignment(job.phones, words, duration), folder / "phones.TextGrid")
    for u in plan.utterances:
        n = int(np.ceil((u.end_s - u.start_s) * 30.0))
        seg = head[u.start_frame:u.start_frame + n]
        _write_utterance_truth(study, AV_NAME, u.spec.uid, u.speech, seg, labels)


def _write_utterance_truth(study: Path, speaker: str, uid: str, speech, positions, labels):
    folder = study / "truth" / "speakers" / speaker
    duration = len(speech.audio) / speech.sample_rate
    write_textgrid(truth_alignment(speech.phones, speech.words, duration), folder / f"{uid}.TextGrid")
    write_c3d(Trajectories(labels, positions, 30.0), folder / f"{uid}.c3d")


def write_audio_only(study: Path, speaker: str, spec, speech, motion, *, layout) -> None:
    """audio_only/<spk>/<uid>.wav + .txt, and that voice's visual truth under truth/speakers/."""
    folder = study / "audio_only" / speaker
    _write_wav(folder / f"{spec.uid}.wav", speech.audio, speech.sample_rate)
    write_text_atomic(folder / f"{spec.uid}.txt", spec.text + "\n")
    positions = layout.neutral_mm[None] + motion.displacement_mm - head_frame_origin(layout)
    _write_utterance_truth(study, speaker, spec.uid, speech, positions, layout.names)


def _write_positions(path: Path, rig: np.ndarray, head: np.ndarray, labels) -> None:
    """Full-precision 3-D truth (C3D stores float32): one row per frame and marker."""
    lines = ["frame,marker,rig_x_mm,rig_y_mm,rig_z_mm,head_x_mm,head_y_mm,head_z_mm"]
    for k in range(len(rig)):
        for m, label in enumerate(labels):
            values = (*rig[k, m], *head[k, m])
            lines.append(f"{k},{label}," + ",".join(repr(float(v)) for v in values))
    write_text_atomic(path, "\n".join(lines) + "\n")


def _write_points(path: Path, truth_2d, labels) -> None:
    points, visible = truth_2d
    n, _, m, _ = points.shape
    frame = np.repeat(np.arange(n), 2 * m)
    camera = np.tile(np.repeat(np.array(["left", "right"]), m), n)
    marker = np.tile(np.array(labels), 2 * n)
    xy = points.reshape(-1, 2)
    vis = visible.reshape(-1).astype(int)
    lines = ["frame,camera,marker,x_px,y_px,visible"]
    lines += [f"{f},{c},{mk},{x:.6f},{y:.6f},{v}"
              for f, c, mk, (x, y), v in zip(frame, camera, marker, xy, vis)]
    write_text_atomic(path, "\n".join(lines) + "\n")


def _write_pose(path: Path, job, origin: np.ndarray) -> None:
    """The pose of the layout's head frame: ``X_rig = R (X_head + origin) + t``, so its own
    origin sits at ``t + R origin``."""
    rot = Rotation.from_matrix(job.R_head).as_rotvec()
    shifted = job.t_head_mm + np.einsum("nij,j->ni", job.R_head, origin)
    lines = ["frame,t_s,rvec_x,rvec_y,rvec_z,t_x_mm,t_y_mm,t_z_mm"]
    for k, (t, r, x) in enumerate(zip(job.plan.frame_times_s, rot, shifted)):
        lines.append(",".join([str(k), f"{t:.6f}"] + [repr(float(v)) for v in (*r, *x)]))
    write_text_atomic(path, "\n".join(lines) + "\n")


def _write_params(path: Path, job) -> None:
    header = "frame," + ",".join(job.param_names)
    rows = [f"{k}," + ",".join(f"{v:.5f}" for v in row) for k, row in enumerate(job.params)]
    write_text_atomic(path, "\n".join([header] + rows) + "\n")
