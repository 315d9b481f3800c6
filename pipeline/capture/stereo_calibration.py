"""Stereo rig calibration from ChArUco or chessboard views (paper section 2).

Consumes a folder of ``left_NNN.png`` / ``right_NNN.png`` image pairs with a ``board.toml``
(format ``facelab-board/1``), or image pairs in memory; produces a :class:`CalibrationResult`:
the :class:`~pipeline.formats.calibration.StereoCalibration` (FORMATS.md §1), the RMS
reprojection error of every view (left camera, right camera, stereo), the repeatability of the
calibration (two calibrations from the two halves of the views) and warnings; its JSON report
(:func:`write_report`, ``format = "facelab-calibration-report/1"``).

Method: corners per image (``CharucoDetector.detectBoard`` → ``board.matchImagePoints``, or
``findChessboardCornersSB``), intrinsics per camera (``cv2.calibrateCamera``, OpenCV's
five-parameter distortion) from every view that camera sees, then ``cv2.stereoCalibrate`` over
the corners both cameras see, refining the intrinsics jointly. A quality gate refuses too few
usable views and an RMS error above a threshold, listing the worst views so they can be dropped.
"""
from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

from pipeline.core.errors import FacelabError, check_cancel
from pipeline.formats.calibration import StereoCalibration
from pipeline.formats.common import format_string, load_toml
from pipeline.formats.versioned import write_json_document

#: The kind of ``board.toml``: ``format = "facelab-board/1"``.
BOARD_KIND = "board"
#: The kind of the calibration report (:func:`write_report`): ``"facelab-calibration-report/1"``.
REPORT_KIND = "calibration-report"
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

    path = Path(path)
    if not path.is_file():
        raise FacelabError("board description not found (give one with --board)", path=path)
    table = load_toml(path, kind=BOARD_KIND)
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
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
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
    warnings: tuple[str, ...] = ()

    def report(self) -> dict:
        """A JSON-serialisable summary (the ``--report`` file)."""
        cal = self.calibration
        rep = self.repeatability
        out = {"format": format_string(REPORT_KIND), "board": cal.board,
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


def write_report(result: CalibrationResult, path: str | PathLike) -> Path:
    """Write :meth:`CalibrationResult.report` as JSON (``facelab-calibration-report/1``),
    atomically; return the path."""
    return write_json_document(path, REPORT_KIND, result.report())


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# ----------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class _View:
    """The corners found in one view's images (None: the board was not found)."""
    name: str
    left: Corners | None
    right: Corners | None


@dataclass(frozen=True)
class _Pair:
    """A view whose board both cameras see."""
    name: str
    left: Corners
    right: Corners

    def common(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(obj (N,3), left_px (N,2), right_px (N,2)) of the corners both cameras see."""
        ids, li, ri = np.intersect1d(self.left.ids, self.right.ids, return_indices=True)
        return self.left.board_mm[li], self.left.image_px[li], self.right.image_px[ri]


def _calibrate_camera(views: Sequence[Corners], image_size, flags: int):
    """(rms, K, D (5,), per-view rms (V,)) of one camera from its views' corners."""
    obj = [c.board_mm for c in views]
    img = [c.image_px for c in views]
    rms, K, D, _, _, _, _, per_view = cv2.calibrateCameraExtended(  # type: ignore[call-overload]
        # (OpenCV's stubs want arrays for the output K and D; None lets OpenCV allocate them)
        obj, img, image_size, None, None, flags=flags, criteria=_CRITERIA)
    return rms, K, D.reshape(-1)[:5], per_view.reshape(-1)


def _solve(views: Sequence[_Pair], image_size, flags: int):
    """Intrinsics per camera, then the stereo calibration of ``views`` (all seen by both).

    Returns (StereoCalibration without board, (V, 3) per-view rms).
    """
    left = _calibrate_camera([v.left for v in views], image_size, flags)
    right = _calibrate_camera([v.right for v in views], image_size, flags)
    obj, pl, pr = zip(*(v.common() for v in views))
    rms, K1, D1, K2, D2, R, T, _, _, _, _, per_view = cv2.stereoCalibrateExtended(  # type: ignore[call-overload]
        # (OpenCV's stubs want arrays for the output R and T; None lets OpenCV allocate them)
        list(obj), list(pl), list(pr), left[1], left[2], right[1], right[2], image_size,
        None, None, flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS, criteria=_CRITERIA)
    stereo = np.sqrt(np.mean(np.asarray(per_view, float).reshape(-1, 2) ** 2, axis=1))
    cal = StereoCalibration(image_size=(int(image_size[0]), int(image_size[1])), K1=K1, D1=D1.ravel()[:5],
                            K2=K2, D2=D2.ravel()[:5], R=R, T_mm=T.ravel(), rms_px=float(rms))
    return cal, np.stack([left[3], right[3], stereo], axis=1)


def _halves(views: Sequence[_Pair], image_size, flags: int) -> tuple[Repeatability | None, str | None]:
    halves = (views[0::2], views[1::2])
    if min(len(h) for h in halves) < MIN_HALF_VIEWS:
        return None, (f"repeatability not checked: {len(views)} views make halves of fewer than "
                      f"{MIN_HALF_VIEWS}")
    try:
        cals = [_solve(h, image_size, flags)[0] for h in halves]
    except cv2.error as exc:
        return None, f"repeatability not checked: a half of the views did not calibrate ({exc.err})"
    first, second = (tuple(v.name for v in h) for h in halves)
    rep = Repeatability(halves=(first, second),
                        baseline_mm=np.array([c.baseline_mm for c in cals]),
                        focal_px=np.array([[c.K1[0, 0], c.K1[1, 1], c.K2[0, 0], c.K2[1, 1]]
                                           for c in cals]),
                        rms_px=np.array([c.rms_px for c in cals]))
    baseline, focal = rep.relative_spreads()
    if baseline > BASELINE_SPREAD_WARN or focal > FOCAL_SPREAD_WARN:
        return rep, (f"the two halves of the views disagree: baselines {rep.baseline_mm[0]:.2f} and "
                     f"{rep.baseline_mm[1]:.2f} mm ({100 * baseline:.2f} %), focal lengths differ by "
                     f"up to {100 * focal:.2f} %; take more views with varied board poses")
    return rep, None


def _gate_rms(views: ViewErrors, rms: float, max_rms_px: float) -> None:
    view_limit = VIEW_RMS_FACTOR * max_rms_px
    bad = [(n, e) for n, e in views.worst(len(views.names)) if e > view_limit]
    if rms <= max_rms_px and not bad:
        return
    worst = ", ".join(f"{n} ({e:.2f} px)" for n, e in views.worst(5))
    drop = " ".join(n for n, _ in (bad or views.worst(1)))
    what = (f"the stereo RMS reprojection error {rms:.3f} px is above the limit of {max_rms_px:g} px"
            if rms > max_rms_px else
            f"{len(bad)} view(s) have a stereo RMS error above {view_limit:g} px "
            f"({VIEW_RMS_FACTOR:g} × the limit of {max_rms_px:g} px)")
    raise FacelabError(f"{what}; worst views: {worst}. Drop bad views (e.g. --drop {drop}) or "
                       "retake them", field="rms_px")


def _calibrate_views(views: list[_View], board: CalibrationBoard, image_size, *, max_rms_px: float,
                     min_views: int, drop: set[str], fix_k3: bool, progress, cancel) -> CalibrationResult:
    skipped: list[tuple[str, str]] = []
    usable: list[_Pair] = []
    for v in views:
        if v.name in drop:
            skipped.append((v.name, "dropped"))
        elif v.left is None or v.right is None:
            side = "either image" if v.left is None and v.right is None else (
                "the left image" if v.left is None else "the right image")
            skipped.append((v.name, f"board not found in {side}"))
        elif len(np.intersect1d(v.left.ids, v.right.ids)) < MIN_CORNERS:
            skipped.append((v.name, f"fewer than {MIN_CORNERS} corners seen by both cameras"))
        else:
            usable.append(_Pair(v.name, v.left, v.right))
    warnings = [f"view {n}: {r}; left out" for n, r in skipped if r != "dropped"]
    if len(usable) < min_views:
        listing = "; ".join(f"{n}: {r}" for n, r in skipped if r != "dropped")
        raise FacelabError(
            f"the board was seen by both cameras in {len(usable)} usable view(s) "
            f"({', '.join(v.name for v in usable) or 'none'}); at least {min_views} are needed"
            + (f" (left out: {listing})" if listing else ""), field="views")
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    check_cancel(cancel)
    try:
        cal, per_view = _solve(usable, image_size, flags)
    except cv2.error as exc:
        raise FacelabError(f"OpenCV could not calibrate from these views: {exc.err}") from None
    errors = ViewErrors(names=tuple(v.name for v in usable), rms_px=per_view,
                        n_corners=np.array([len(v.common()[0]) for v in usable]))
    _gate_rms(errors, cal.rms_px, max_rms_px)
    if progress is not None:
        progress(0.9, "repeatability")
    check_cancel(cancel)
    rep, warning = _halves(usable, image_size, flags)
    if warning:
        warnings.append(warning)
    cal = dataclasses.replace(cal, board=board.description())
    return CalibrationResult(calibration=cal, views=errors, repeatability=rep,
                             skipped=tuple(skipped), warnings=tuple(warnings))


def _detect(items, board: CalibrationBoard, progress, cancel):
    """Corners of every (name, load_left, load_right) item; returns (views, image_size)."""
    detector = cv2.aruco.CharucoDetector(board.opencv_board()) if board.kind == "charuco" else None
    views, size = [], None
    for k, (name, load_left, load_right) in enumerate(items):
        check_cancel(cancel)
        found = []
        for side, load in (("left", load_left), ("right", load_right)):
            image = load()
            shape = (int(image.shape[1]), int(image.shape[0]))
            if size is None:
                size = shape
            elif shape != size:
                raise FacelabError(f"the {side} image is {shape[0]}×{shape[1]} px; the first image "
                                   f"is {size[0]}×{size[1]} px", field=f"view {name}")
            found.append(detect_corners(image, board, _detector=detector))
        if found[0] is not None and found[1] is not None:
            found[1] = _match_order(found[0], found[1], board)
        views.append(_View(name, found[0], found[1]))
        if progress is not None:
            progress(0.8 * (k + 1) / len(items), f"view {name}")
    return views, size


def _check_options(max_rms_px: float, min_views: int) -> None:
    if not (np.isfinite(max_rms_px) and max_rms_px > 0):
        raise FacelabError(f"is {max_rms_px!r}; expected a number of pixels > 0", field="max_rms_px")
    if not isinstance(min_views, (int, np.integer)) or min_views < 3:
        raise FacelabError(f"is {min_views!r}; expected an integer >= 3", field="min_views")


def _check_drop(drop: Iterable, names: Sequence[str]) -> set[str]:
    by_number = {int(n): n for n in names if n.isdigit()}
    out = set()
    for item in drop:
        text = str(item)
        name = text if text in names else by_number.get(int(text)) if text.isdigit() else None
        if name is None:
            raise FacelabError(f"{text!r} is not a view; the views are {', '.join(names)}",
                               field="drop")
        out.add(name)
    return out


def calibrate_stereo_images(pairs: Sequence[tuple[np.ndarray, np.ndarray]], board, *,
                            names: Sequence[str] | None = None, max_rms_px: float = 0.5,
                            min_views: int = 8, drop: Iterable = (), fix_k3: bool = True,
                            progress: Progress = None, cancel: Cancel = None) -> CalibrationResult:
    """Calibrate a stereo rig from image pairs of a calibration board held in memory.

    Parameters
    ----------
    pairs : sequence of (left, right) images, each (H, W) or (H, W, 3) uint8 (BGR), all one size.
    board : CalibrationBoard, a ``board.toml`` path, a description string or a ``BoardSpec``.
    names : view names (default ``"000"``, ``"001"``, …).
    max_rms_px : the largest overall stereo RMS reprojection error accepted, pixels; a single
        view may reach :data:`VIEW_RMS_FACTOR` times this.
    min_views : the fewest views, seen by both cameras, accepted.
    drop : view names (or numbers) to leave out.
    fix_k3 : keep the sixth-order radial term k3 at 0 (advisable for lenses of ordinary field of view).
    progress, cancel : see :mod:`pipeline.core.errors`.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    FacelabError
        Bad options, images of different sizes, too few usable views, an RMS error over the limit
        (the message lists the worst views).
    """
    board = as_board(board)
    _check_options(max_rms_px, min_views)
    names = [f"{k:03d}" for k in range(len(pairs))] if names is None else [str(n) for n in names]
    if len(names) != len(pairs) or len(set(names)) != len(names):
        raise FacelabError(f"{len(names)} names for {len(pairs)} image pairs (names must be unique)",
                           field="names")
    dropped = _check_drop(drop, names)
    items = [(n, (lambda im=left: im), (lambda im=right: im)) for n, (left, right) in zip(names, pairs)]
    views, size = _detect(items, board, progress, cancel)
    if size is None:
        raise FacelabError("no image pairs were given", field="pairs")
    result = _calibrate_views(views, board, size, max_rms_px=max_rms_px, min_views=min_views,
                              drop=dropped, fix_k3=fix_k3, progress=progress, cancel=cancel)
    if progress is not None:
        progress(1.0, "done")
    return result


def find_image_pairs(images_dir: str | PathLike) -> list[tuple[str, Path, Path]]:
    """The (name, left path, right path) of every ``left_NNN``/``right_NNN`` image pair in a folder.

    Raises
    ------
    FacelabError
        A missing folder, no images, or an image without its partner (all such are listed).
    """
    folder = Path(images_dir)
    if not folder.is_dir():
        raise FacelabError("calibration image folder not found", path=folder)
    sides: dict[str, dict[str, Path]] = {"left": {}, "right": {}}
    for path in sorted(folder.iterdir()):
        match = _VIEW_RE.match(path.stem)
        if match and path.suffix.lower() in IMAGE_SUFFIXES and path.is_file():
            if match.group(2) in sides[match.group(1)]:
                raise FacelabError(f"two {match.group(1)} images for view {match.group(2)}: "
                                   f"{sides[match.group(1)][match.group(2)].name} and {path.name}",
                                   path=folder)
            sides[match.group(1)][match.group(2)] = path
    left, right = sides["left"], sides["right"]
    if not left and not right:
        raise FacelabError("holds no calibration images (expected left_NNN.png and right_NNN.png)",
                           path=folder)
    lonely = [f"{p.name} has no right_{n}{p.suffix}" for n, p in left.items() if n not in right]
    lonely += [f"{p.name} has no left_{n}{p.suffix}" for n, p in right.items() if n not in left]
    if lonely:
        raise FacelabError(f"{len(left)} left and {len(right)} right images do not pair up: "
                           + "; ".join(sorted(lonely)), path=folder)
    return [(n, left[n], right[n]) for n in sorted(left, key=lambda n: (int(n), n))]


def _loader(path: Path):
    def load() -> np.ndarray:
        data = np.fromfile(path, dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if image is None:
            raise FacelabError("cannot be read as an image (empty, truncated or not an image file)",
                               path=path)
        return image
    return load


def calibrate_stereo(images_dir: str | PathLike, *, board=None, max_rms_px: float = 0.5,
                     min_views: int = 8, drop: Iterable = (), fix_k3: bool = True,
                     progress: Progress = None, cancel: Cancel = None) -> CalibrationResult:
    """Calibrate a stereo rig from the ``left_NNN.png`` / ``right_NNN.png`` pairs in a folder.

    Parameters
    ----------
    images_dir : folder of image pairs and (unless ``board`` is given) ``board.toml``.
    board : overrides ``board.toml``: anything :func:`as_board` takes.
    max_rms_px, min_views, drop, fix_k3, progress, cancel : see :func:`calibrate_stereo_images`.

    Returns
    -------
    CalibrationResult
    """
    items = find_image_pairs(images_dir)
    board = read_board(Path(images_dir) / "board.toml") if board is None else as_board(board)
    _check_options(max_rms_px, min_views)
    names = [n for n, _, _ in items]
    dropped = _check_drop(drop, names)
    views, size = _detect([(n, _loader(lp), _loader(rp)) for n, lp, rp in items], board,
                          progress, cancel)
    try:
        result = _calibrate_views(views, board, size, max_rms_px=max_rms_px, min_views=min_views,
                                  drop=dropped, fix_k3=fix_k3, progress=progress, cancel=cancel)
    except FacelabError as exc:
        raise FacelabError(exc.message, path=images_dir, field=exc.field) from None
    if progress is not None:
        progress(1.0, "done")
    return result
