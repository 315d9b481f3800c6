"""Stereo rig calibration from ChArUco or chessboard views (paper section 2).

Consumes a folder of ``left_NNN.png`` / ``right_NNN.png`` image pairs with a ``board.toml``
(format ``facelab-board/1``), or image pairs in memory; produces a :class:`CalibrationResult`:
the :class:`~pipeline.formats.calibration.StereoCalibration` (FORMATS.md §1), the RMS
reprojection error of every view (left camera, right camera, stereo), the repeatability of the
calibration (two calibrations from the two halves of the views) and warnings.

Method: corners per image (``CharucoDetector.detectBoard`` → ``board.matchImagePoints``, or
``findChessboardCornersSB``), intrinsics per camera (``cv2.calibrateCamera``, OpenCV's
five-parameter distortion) from every view that camera sees, then ``cv2.stereoCalibrate`` over
the corners both cameras see, refining the intrinsics jointly. A quality gate refuses too few
usable views and an RMS error above a threshold, listing the worst views so they can be dropped.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Callable, Iterable, Sequence

import cv2
import numpy as np

from pipeline.errors import FacelabError, check_cancel
from pipeline.formats.calibration import StereoCalibration
from pipeline.formats.common import check_format

BOARD_KIND = "board"
IMAGE_SUFFIXES = (".png", ".bmp", ".tif", ".tiff", ".jpg", ".jpeg")
MIN_CORNERS = 6                  # fewer corners in a view than this: the view is not usable
_VIEW_RE = re.compile(r"^(left|right)_(\d+)$")
_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)

Progress = Callable[[float, str], None] | None
Cancel = Callable[[], bool] | None


# ----------------------------------------------------------------------------- the board
@dataclass(frozen=True)
class CalibrationBoard:
    """A calibration board: ``squares_x × squares_y`` squares of ``square_mm``.

    ``kind`` is ``"charuco"`` (ArUco markers of ``marker_mm`` from the OpenCV dictionary
    ``dictionary``) or ``"chessboard"`` (plain; its inner corners are found). Board frame:
    x right, y down, z into the board, mm; inner corner (i, j) lies at ``((i+1)·s, (j+1)·s, 0)``.
    """
    kind: str = "charuco"
    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("charuco", "chessboard"):
            raise FacelabError(f"is {self.kind!r}; expected 'charuco' or 'chessboard'", field="kind")
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 3:
                raise FacelabError(f"is {value!r}; expected an integer >= 3", field=name)
        if not (np.isfinite(self.square_mm) and self.square_mm > 0):
            raise FacelabError(f"is {self.square_mm!r}; expected a length > 0 mm", field="square_mm")
        if self.kind == "charuco":
            if not (0 < self.marker_mm < self.square_mm):
                raise FacelabError(f"is {self.marker_mm!r}; expected 0 < marker_mm < square_mm "
                                   f"({self.square_mm:g})", field="marker_mm")
            if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
                raise FacelabError(f"{self.dictionary!r} is not an OpenCV ArUco dictionary "
                                   "(e.g. 'DICT_5X5_100')", field="dictionary")

    @property
    def inner_corners(self) -> tuple[int, int]:
        """(columns, rows) of inner chessboard corners."""
        return self.squares_x - 1, self.squares_y - 1

    def corner_points_mm(self) -> np.ndarray:
        """(N, 3) float32 board coordinates of the inner corners, mm, row by row (N = cols·rows)."""
        cols, rows = self.inner_corners
        jj, ii = np.mgrid[1:rows + 1, 1:cols + 1]
        pts = np.stack([ii.ravel(), jj.ravel(), np.zeros(ii.size)], axis=1) * self.square_mm
        return pts.astype(np.float32)

    def opencv_board(self) -> cv2.aruco.CharucoBoard:
        """The matching ``cv2.aruco.CharucoBoard`` (charuco boards only)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), float(self.square_mm),
                                      float(self.marker_mm), dictionary)

    def description(self) -> str:
        """``"charuco 7x5 30mm DICT_5X5_100"`` or ``"chessboard 9x6 25mm"`` (calibration.yaml)."""
        text = f"{self.kind} {self.squares_x}x{self.squares_y} {self.square_mm:g}mm"
        return f"{text} {self.dictionary}" if self.kind == "charuco" else text


def as_board(board) -> CalibrationBoard:
    """A :class:`CalibrationBoard` from a board, a ``board.toml`` path, a description string
    (``"chessboard 9x6 25mm"``, ``"charuco 7x5 30mm 22mm DICT_5X5_100"``) or an object with the
    same attributes (e.g. :class:`pipeline.demo.rig.BoardSpec`, a ChArUco board)."""
    if isinstance(board, CalibrationBoard):
        return board
    if isinstance(board, PathLike) or (isinstance(board, str) and board.endswith(".toml")):
        return read_board(board)
    if isinstance(board, str):
        return parse_board(board)
    try:
        return CalibrationBoard(kind=getattr(board, "kind", "charuco"), squares_x=board.squares_x,
                                squares_y=board.squares_y, square_mm=float(board.square_mm),
                                marker_mm=float(getattr(board, "marker_mm", 0.0) or 0.0),
                                dictionary=getattr(board, "dictionary", "DICT_5X5_100"))
    except AttributeError:
        raise FacelabError(f"{board!r} does not describe a calibration board", field="board") from None


def parse_board(text: str) -> CalibrationBoard:
    """Parse ``"KIND NxM SQUAREmm [MARKERmm] [DICT_...]"``; the marker defaults to 0.75 square."""
    words = text.split()
    match = re.fullmatch(r"(\d+)x(\d+)", words[1]) if len(words) >= 3 else None
    sizes = [re.fullmatch(r"(\d+(?:\.\d+)?)mm", w) for w in words[2:]]
    dicts = [w for w in words[2:] if w.startswith("DICT_")]
    if (not words or words[0] not in ("charuco", "chessboard") or match is None or sizes[0] is None
            or len(dicts) > 1 or len(words) - 2 != sum(s is not None for s in sizes) + len(dicts)):
        raise FacelabError(f"{text!r} is not a board description like 'charuco 7x5 30mm 22mm "
                           "DICT_5X5_100' or 'chessboard 9x6 25mm'", field="board")
    square = float(sizes[0].group(1))
    marker = float(sizes[1].group(1)) if len(sizes) > 1 and sizes[1] else 0.75 * square
    return CalibrationBoard(kind=words[0], squares_x=int(match.group(1)),
                            squares_y=int(match.group(2)), square_mm=square, marker_mm=marker,
                            dictionary=dicts[0] if dicts else "DICT_5X5_100")


def read_board(path: str | PathLike) -> CalibrationBoard:
    """Read ``board.toml`` (format ``facelab-board/1``, as :func:`pipeline.demo.rig.write_board_spec`
    writes it: kind, squares_x, squares_y, square_mm, marker_mm, dictionary)."""
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise FacelabError("board description not found (give one with --board)", path=path)
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise FacelabError(f"is not valid TOML: {exc}", path=path) from None
    check_format(table.get("format"), BOARD_KIND, path=path)
    kind = table.get("kind", "charuco")
    keys = {"squares_x": int, "squares_y": int, "square_mm": float}
    if kind == "charuco":
        keys |= {"marker_mm": float, "dictionary": str}
    values = {}
    for key, kind_of in keys.items():
        if key not in table:
            raise FacelabError("is missing", path=path, field=key)
        value = table[key]
        ok = isinstance(value, str) if kind_of is str else (
            isinstance(value, (int, float)) and not isinstance(value, bool)
            and (kind_of is float or isinstance(value, int)))
        if not ok:
            raise FacelabError(f"is {value!r}; expected {kind_of.__name__}", path=path, field=key)
        values[key] = kind_of(value)
    try:
        return CalibrationBoard(kind=kind, **values)
    except FacelabError as exc:
        raise FacelabError(exc.message, path=path, field=exc.field) from None


# ----------------------------------------------------------------------------- detection
@dataclass(frozen=True)
class Corners:
    """Board corners found in one image: ``ids`` (N,) int of inner corners (row-major index),
    ``image_px`` (N, 2) float32 pixel positions, ``board_mm`` (N, 3) float32 board coordinates."""
    ids: np.ndarray
    image_px: np.ndarray
    board_mm: np.ndarray


def _grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise FacelabError(f"image must be uint8 grey or BGR, got {image.dtype} {image.shape}",
                           field="image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def detect_corners(image: np.ndarray, board: CalibrationBoard, *, _detector=None) -> Corners | None:
    """Find the board's inner corners in ``image`` ((H, W) or (H, W, 3) uint8).

    Returns None when fewer than :data:`MIN_CORNERS` corners are found (a chessboard must be
    seen whole). Chessboard corners are ordered so that ids grow rightward and downward in the
    image as far as the board's symmetry allows (see :func:`_match_order` for stereo pairs).
    """
    grey = _grey(image)
    if board.kind == "charuco":
        detector = _detector or cv2.aruco.CharucoDetector(board.opencv_board())
        corners, ids, _, _ = detector.detectBoard(grey)
        if ids is None or len(ids) < MIN_CORNERS:
            return None
        ids = ids.reshape(-1).astype(int)
        return Corners(ids=ids, image_px=corners.reshape(-1, 2).astype(np.float32),
                       board_mm=board.corner_points_mm()[ids])
    cols, rows = board.inner_corners
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    found, corners = cv2.findChessboardCornersSB(grey, (cols, rows), flags=flags)
    if not found:
        return None
    grid = _canonical_grid(corners.reshape(rows, cols, 2))
    ids = np.arange(rows * cols)
    return Corners(ids=ids, image_px=grid.reshape(-1, 2).astype(np.float32),
                   board_mm=board.corner_points_mm())


def _grid_orderings(grid: np.ndarray) -> list[np.ndarray]:
    """The orderings of a (rows, cols, 2) corner grid that a symmetric chessboard allows."""
    out = [grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]]
    if grid.shape[0] == grid.shape[1]:
        out += [g.transpose(1, 0, 2) for g in out]
    return out


def _canonical_grid(grid: np.ndarray) -> np.ndarray:
    """Reorder so that columns run rightward and rows downward in the image."""
    def score(g):
        return np.mean(g[:, -1, 0] - g[:, 0, 0]) + np.mean(g[-1, :, 1] - g[0, :, 1])
    return max(_grid_orderings(grid), key=score)


def _match_order(left: Corners, right: Corners, board: CalibrationBoard) -> Corners:
    """Reorder a chessboard's right-image corners to correspond to the left ones.

    The two views differ mostly by a shift (the disparity), so the ordering whose centred
    positions are closest to the left image's is the right one. ChArUco ids are unique already.
    """
    if board.kind == "charuco":
        return right
    cols, rows = board.inner_corners
    left_c = left.image_px - left.image_px.mean(axis=0)
    best = min(_grid_orderings(right.image_px.reshape(rows, cols, 2)),
               key=lambda g: np.sum((g.reshape(-1, 2) - g.reshape(-1, 2).mean(axis=0) - left_c) ** 2))
    return Corners(ids=right.ids, image_px=np.ascontiguousarray(best.reshape(-1, 2)),
                   board_mm=right.board_mm)


# ----------------------------------------------------------------------------- results
VIEW_RMS_FACTOR = 3.0            # a single view above this many times max_rms_px is refused
MIN_HALF_VIEWS = 4               # views each half needs for the repeatability check
BASELINE_SPREAD_WARN = 0.01      # relative spread between halves that earns a warning
FOCAL_SPREAD_WARN = 0.02


@dataclass(frozen=True)
class ViewErrors:
    """RMS reprojection error of every view used for the stereo calibration.

    Attributes
    ----------
    names : (V,) view names (``"007"`` for ``left_007.png``/``right_007.png``).
    rms_px : (V, 3) float, pixels: left camera and right camera (each from its own intrinsic
        calibration) and stereo (both cameras, one board pose per view, the rig's R and T).
    n_corners : (V,) int, corners seen by both cameras.
    """
    names: tuple[str, ...]
    rms_px: np.ndarray
    n_corners: np.ndarray

    def worst(self, count: int = 5) -> list[tuple[str, float]]:
        """The ``count`` views with the largest stereo RMS, worst first: (name, rms_px)."""
        order = np.argsort(-self.rms_px[:, 2], kind="stable")[:count]
        return [(self.names[i], float(self.rms_px[i, 2])) for i in order]


@dataclass(frozen=True)
class Repeatability:
    """Two calibrations, each from one half of the views (alternate views, in name order).

    Attributes
    ----------
    halves : the view names of each half.
    baseline_mm : (2,) baseline ``|T|`` of each half, mm.
    focal_px : (2, 4) ``fx1, fy1, fx2, fy2`` of each half, pixels.
    rms_px : (2,) stereo RMS reprojection error of each half, pixels.
    """
    halves: tuple[tuple[str, ...], tuple[str, ...]]
    baseline_mm: np.ndarray
    focal_px: np.ndarray
    rms_px: np.ndarray

    @property
    def baseline_spread_mm(self) -> float:
        """|difference| of the two halves' baselines, mm."""
        return float(abs(self.baseline_mm[0] - self.baseline_mm[1]))

    @property
    def focal_spread_px(self) -> np.ndarray:
        """(4,) |difference| of the halves' ``fx1, fy1, fx2, fy2``, pixels."""
        return np.abs(self.focal_px[0] - self.focal_px[1])

    def relative_spreads(self) -> tuple[float, float]:
        """(baseline spread / mean baseline, largest focal spread / its mean focal length)."""
        focal = float(np.max(self.focal_spread_px / self.focal_px.mean(axis=0)))
        return self.baseline_spread_mm / float(self.baseline_mm.mean()), focal


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate_stereo` found.

    Attributes
    ----------
    calibration : the rig (``rms_px`` = overall stereo RMS, ``board`` = the board description).
    views : per-view errors of the views used.
    repeatability : the half-split check, or None when there are too few views for it.
    skipped : views left out, each ``(name, reason)`` (board not found, dropped).
    warnings : messages for the user (skipped views, halves that disagree).
    """
    calibration: StereoCalibration
    views: ViewErrors
    repeatability: Repeatability | None
    skipped: tuple[tuple[str, str], ...] = ()
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def report(self) -> dict:
        """A JSON-serialisable summary (the ``--report`` file)."""
        cal = self.calibration
        rep = self.repeatability
        out = {"format": "facelab-calibration-report/1", "board": cal.board,
               "image_size": list(cal.image_size), "rms_px": cal.rms_px,
               "baseline_mm": cal.baseline_mm,
               "focal_px": {"fx1": cal.K1[0, 0], "fy1": cal.K1[1, 1],
                            "fx2": cal.K2[0, 0], "fy2": cal.K2[1, 1]},
               "views": [{"view": n, "left_rms_px": e[0], "right_rms_px": e[1],
                          "stereo_rms_px": e[2], "corners": int(c)}
                         for n, e, c in zip(self.views.names, self.views.rms_px.tolist(),
                                            self.views.n_corners)],
               "skipped": [{"view": n, "reason": r} for n, r in self.skipped],
               "warnings": list(self.warnings), "repeatability": None}
        if rep is not None:
            out["repeatability"] = {"halves": [list(h) for h in rep.halves],
                                    "baseline_mm": rep.baseline_mm.tolist(),
                                    "baseline_spread_mm": rep.baseline_spread_mm,
                                    "focal_px": rep.focal_px.tolist(),
                                    "focal_spread_px": rep.focal_spread_px.tolist(),
                                    "rms_px": rep.rms_px.tolist()}
        return _plain(out)


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
