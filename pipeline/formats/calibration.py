"""Stereo rig calibration ``calibration.yaml`` (FORMATS.md §1): OpenCV FileStorage YAML.

Consumes an OpenCV FileStorage YAML file; produces :class:`StereoCalibration`, and writes one
with ``cv2.FileStorage``. Reading goes through :mod:`pipeline.formats.opencv_yaml`, a safe
parser of what FileStorage writes (OpenCV's own reader can crash the process on a bad file).
The rig frame is the left camera's frame (x right, y down, z forward, mm) and
``X_right = R · X_left + T``, as ``cv2.stereoCalibrate`` returns.
"""
from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import FacelabError
from pipeline.formats.common import check_format, format_string, require_file
from pipeline.formats.opencv_yaml import read_opencv_yaml

KIND = "calibration"
#: Largest image side a calibration may give, pixels.
MAX_IMAGE_SIDE = 65536
_SHAPES = {"K1": (3, 3), "K2": (3, 3), "D1": (1, 5), "D2": (1, 5), "R": (3, 3), "T": (3, 1)}


@dataclass(frozen=True)
class StereoCalibration:
    """A calibrated stereo pair.

    Attributes
    ----------
    image_size : (width, height) of each camera image, pixels.
    K1, K2 : (3, 3) camera matrices of the left and right camera, pixels.
    D1, D2 : (5,) distortion ``k1 k2 p1 p2 k3`` (OpenCV model).
    R : (3, 3) rotation taking left-camera coordinates to right-camera coordinates.
    T_mm : (3,) translation, mm: ``X_right = R @ X_left + T_mm``.
    rms_px : RMS reprojection error of the calibration, pixels, or None.
    board : description of the calibration board ("" when unknown).
    """
    image_size: tuple[int, int]
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T_mm: np.ndarray
    rms_px: float | None = None
    board: str = ""

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(3, 4) projection matrices ``P1 = K1 [I | 0]`` and ``P2 = K2 [R | T]`` (rig frame, mm).

        They map undistorted rig-frame points to pixels, as ``cv2.triangulatePoints`` expects
        (distortion is not included: undistort pixels with ``cv2.undistortPoints(..., P=K)``).
        """
        P1 = self.K1 @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = self.K2 @ np.hstack([self.R, self.T_mm.reshape(3, 1)])
        return P1, P2

    @property
    def baseline_mm(self) -> float:
        """Distance between the two optical centres, mm (``|T|``, since R is a rotation)."""
        return float(np.linalg.norm(self.T_mm))


def check_calibration(cal: StereoCalibration, *, path: str | PathLike | None = None) -> None:
    """Refuse wrong shapes, non-finite values, a non-rotation R or a bad camera matrix."""
    w, h = cal.image_size
    if not (isinstance(w, (int, np.integer)) and isinstance(h, (int, np.integer)) and w > 0 and h > 0):
        raise FacelabError(f"image size {cal.image_size!r} must be two positive integers",
                           path=path, field="image_width, image_height")
    arrays = {"K1": cal.K1, "K2": cal.K2, "D1": np.reshape(cal.D1, (1, -1)),
              "D2": np.reshape(cal.D2, (1, -1)), "R": cal.R, "T": np.reshape(cal.T_mm, (-1, 1))}
    for key, value in arrays.items():
        value = np.asarray(value)
        if value.shape != _SHAPES[key]:
            raise FacelabError(f"has shape {value.shape[0]}×{value.shape[1] if value.ndim > 1 else 1}; "
                               f"expected {_SHAPES[key][0]}×{_SHAPES[key][1]}", path=path, field=key)
        if not np.all(np.isfinite(value)):
            raise FacelabError(f"contains NaN or infinite values: {value.ravel().tolist()}",
                               path=path, field=key)
    for key in ("K1", "K2"):
        K = np.asarray(arrays[key], dtype=float)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
            raise FacelabError(f"is not a camera matrix [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0: "
                               f"{K.tolist()}", path=path, field=key)
    R = np.asarray(cal.R, dtype=float)
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise FacelabError(f"is not a rotation matrix (RᵀR ≠ I or det ≤ 0): {R.tolist()}",
                           path=path, field="R")
    if cal.rms_px is not None and not (np.isfinite(cal.rms_px) and cal.rms_px >= 0):
        raise FacelabError(f"is {cal.rms_px!r}; expected a finite number ≥ 0", path=path, field="rms_px")


def _read_matrix(values: dict[str, object], key: str, path: Path) -> np.ndarray:
    if key not in values:
        raise FacelabError("is missing", path=path, field=key)
    value = values[key]
    if not isinstance(value, np.ndarray):
        raise FacelabError(f"is {_shown(value)}; expected an opencv-matrix", path=path, field=key)
    if value.ndim == 3:
        raise FacelabError(f"has {value.shape[2]} channels; expected a one-channel matrix",
                           path=path, field=key)
    expected = _SHAPES[key]
    # D may be written as 5×1 by other tools; accept the transpose of a vector.
    if value.shape != expected and value.shape[::-1] == expected and 1 in expected:
        value = value.T
    if value.shape != expected:
        raise FacelabError(f"has shape {value.shape[0]}×{value.shape[1]}; expected "
                           f"{expected[0]}×{expected[1]}", path=path, field=key)
    if not np.all(np.isfinite(value)):
        raise FacelabError(f"contains NaN or infinite values: {value.ravel().tolist()}",
                           path=path, field=key)
    return value


def _shown(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _read_int(values: dict[str, object], key: str, path: Path) -> int:
    if key not in values:
        raise FacelabError("is missing", path=path, field=key)
    value = values[key]
    if not isinstance(value, int):
        raise FacelabError(f"is {_shown(value)}; expected an integer", path=path, field=key)
    return value


def read_calibration(path: str | PathLike) -> StereoCalibration:
    """Read ``calibration.yaml``.

    The file is parsed by :func:`pipeline.formats.opencv_yaml.read_opencv_yaml`, which reads what
    ``cv2.FileStorage`` writes but checks every size first (OpenCV's own reader can crash on a bad
    file); image sizes are at most :data:`MAX_IMAGE_SIDE` pixels.

    Raises
    ------
    FacelabError
        Missing file, not FileStorage YAML, wrong format string, a missing key, a matrix of the
        wrong shape, NaN/inf values, or a matrix that is not what it should be.
    """
    path = require_file(path)
    values = read_opencv_yaml(path)
    fmt = values.get("format")
    check_format(fmt if isinstance(fmt, str) else None if fmt is None else repr(fmt), KIND, path=path)
    size = (_read_int(values, "image_width", path), _read_int(values, "image_height", path))
    if not all(0 < side <= MAX_IMAGE_SIDE for side in size):
        raise FacelabError(f"image size {size[0]}×{size[1]} must be 1–{MAX_IMAGE_SIDE} pixels a side",
                           path=path, field="image_width, image_height")
    m = {key: _read_matrix(values, key, path) for key in _SHAPES}
    rms = values.get("rms_px")
    if rms is not None and (not isinstance(rms, (int, float)) or isinstance(rms, bool)):
        raise FacelabError(f"is {_shown(rms)}; expected a number", path=path, field="rms_px")
    board = values.get("board", "")
    cal = StereoCalibration(image_size=size, K1=m["K1"], D1=m["D1"].ravel(), K2=m["K2"],
                            D2=m["D2"].ravel(), R=m["R"], T_mm=m["T"].ravel(),
                            rms_px=None if rms is None else float(rms),
                            board=board if isinstance(board, str) else "")
    check_calibration(cal, path=path)
    return cal


def write_calibration(cal: StereoCalibration, path: str | PathLike) -> None:
    """Write ``cal`` to ``path`` as FileStorage YAML (atomically; checked first)."""
    path = Path(path)
    check_calibration(cal, path=path)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise FacelabError("a calibration file must end in .yaml", path=path)
    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        try:
            fs.write("format", format_string(KIND))
            fs.write("image_width", int(cal.image_size[0]))
            fs.write("image_height", int(cal.image_size[1]))
            fs.write("K1", np.asarray(cal.K1, dtype=np.float64))
            fs.write("D1", np.asarray(cal.D1, dtype=np.float64).reshape(1, 5))
            fs.write("K2", np.asarray(cal.K2, dtype=np.float64))
            fs.write("D2", np.asarray(cal.D2, dtype=np.float64).reshape(1, 5))
            fs.write("R", np.asarray(cal.R, dtype=np.float64))
            fs.write("T", np.asarray(cal.T_mm, dtype=np.float64).reshape(3, 1))
            if cal.rms_px is not None:
                fs.write("rms_px", float(cal.rms_px))
            if cal.board:
                fs.write("board", str(cal.board))
        finally:
            fs.release()
