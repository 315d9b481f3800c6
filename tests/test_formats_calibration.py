"""calibration.yaml (FORMATS.md §1): round trip through cv2.FileStorage, projections, refusals."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.core.errors import FacelabError
from pipeline.formats.calibration import StereoCalibration, read_calibration, write_calibration
from tests.fixtures.formats import raw_calibration_values, sample_calibration, write_raw_calibration


def test_round_trip_and_opencv_reads_it(tmp_path):
    cal = sample_calibration()
    path = tmp_path / "calibration.yaml"
    write_calibration(cal, path)
    back = read_calibration(path)
    assert back.image_size == cal.image_size and back.rms_px == cal.rms_px and back.board == cal.board
    for name in ("K1", "D1", "K2", "D2", "R", "T_mm"):
        np.testing.assert_array_equal(getattr(back, name), getattr(cal, name))
    # independent reader: OpenCV itself, with the keys and shapes of the contract
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("format").string() == "facelab-calibration/1"
    assert int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("image_height").real()) == 480
    assert fs.getNode("D1").mat().shape == (1, 5) and fs.getNode("T").mat().shape == (3, 1)
    np.testing.assert_array_equal(fs.getNode("K2").mat(), cal.K2)
    np.testing.assert_array_equal(fs.getNode("T").mat().ravel(), cal.T_mm)
    fs.release()
    assert not list(tmp_path.glob(".*tmp*")), "the atomic writer left a temporary file"


def test_projection_matrices_match_opencv(tmp_path):
    cal = sample_calibration(1)
    P1, P2 = cal.projection_matrices()
    rng = np.random.default_rng(2)
    X = rng.normal([0, 0, 600], [60, 60, 30], size=(10, 3))
    rvec, _ = cv2.Rodrigues(cal.R)
    left, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cal.K1, None)
    right, _ = cv2.projectPoints(X, rvec, cal.T_mm, cal.K2, None)
    Xh = np.hstack([X, np.ones((10, 1))])
    for P, ref in ((P1, left), (P2, right)):
        x = (P @ Xh.T).T
        np.testing.assert_allclose(x[:, :2] / x[:, 2:], ref.reshape(-1, 2), atol=1e-9)
    Xt = cv2.triangulatePoints(P1, P2, left.reshape(-1, 2).T, right.reshape(-1, 2).T)
    np.testing.assert_allclose((Xt[:3] / Xt[3]).T, X, atol=1e-6)
    # the baseline is the distance between optical centres: C2 = -Rᵀ T
    np.testing.assert_allclose(cal.baseline_mm, np.linalg.norm(-cal.R.T @ cal.T_mm))


def test_missing_file(tmp_path):
    with pytest.raises(FacelabError, match="does not exist") as info:
        read_calibration(tmp_path / "calibration.yaml")
    assert info.value.path.endswith("calibration.yaml")


@pytest.mark.parametrize("fmt, words", [("facelab-markers/1", "not facelab-calibration"),
                                        ("facelab-calibration/2", "version 2"),
                                        ("opencv", "not a facelab format")])
def test_wrong_format_or_higher_version(tmp_path, fmt, words):
    path = tmp_path / "calibration.yaml"
    write_raw_calibration(path, **raw_calibration_values(sample_calibration(), format=fmt))
    with pytest.raises(FacelabError, match=words) as info:
        read_calibration(path)
    assert info.value.path == str(path) and info.value.field == "format" and fmt in str(info.value)


def test_wrong_matrix_shape(tmp_path):
    path = tmp_path / "calibration.yaml"
    write_raw_calibration(path, **raw_calibration_values(sample_calibration(), K1=np.eye(3)[:2]))
    with pytest.raises(FacelabError, match="2×3; expected 3×3") as info:
        read_calibration(path)
    assert info.value.field == "K1" and str(path) in str(info.value)


def test_nan_refused_on_read_and_write(tmp_path):
    cal = sample_calibration()
    path = tmp_path / "calibration.yaml"
    D = cal.D1.reshape(1, 5).copy()
    D[0, 2] = np.nan
    write_raw_calibration(path, **raw_calibration_values(cal, D1=D))
    with pytest.raises(FacelabError, match="NaN") as info:
        read_calibration(path)
    assert info.value.field == "D1"
    bad = StereoCalibration(**{**cal.__dict__, "T_mm": np.array([np.nan, 0.0, 0.0])})
    with pytest.raises(FacelabError, match="NaN") as info:
        write_calibration(bad, tmp_path / "out.yaml")
    assert info.value.field == "T" and not (tmp_path / "out.yaml").exists()


def test_missing_key_and_not_a_rotation(tmp_path):
    cal = sample_calibration()
    path = tmp_path / "calibration.yaml"
    values = raw_calibration_values(cal)
    del values["R"]
    write_raw_calibration(path, **values)
    with pytest.raises(FacelabError, match="missing") as info:
        read_calibration(path)
    assert info.value.field == "R"
    write_raw_calibration(path, **raw_calibration_values(cal, R=2 * np.eye(3)))
    with pytest.raises(FacelabError, match="not a rotation") as info:
        read_calibration(path)
    assert info.value.field == "R"


def test_distortion_as_column_is_accepted(tmp_path):
    """Other tools write D as 5×1; the values are the same."""
    cal = sample_calibration()
    path = tmp_path / "calibration.yaml"
    write_raw_calibration(path, **raw_calibration_values(cal, D2=cal.D2.reshape(5, 1)))
    np.testing.assert_array_equal(read_calibration(path).D2, cal.D2)


# --- the safe reader (issue #16): OpenCV's own reader crashes on some of these files ----------

_HAND_WRITTEN = """%YAML:1.0
# written by hand, in the styles OpenCV also reads
format: "facelab-calibration/1"
image_width: 640
image_height: 480
K1: !!opencv-matrix { rows: 3, cols: 3, dt: d, data: [ 800., 0., 320., 0., 800., 240., 0., 0., 1. ] }
D1: !!opencv-matrix
   rows: 5
   cols: 1
   dt: f
   data: [ -0.2, 0.05, 0., 0., 0. ]
K2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 810., 0., 330., 0., 810., 250.,
       0., 0., 1. ]   # a comment
D2: !!opencv-nd-matrix
   sizes: [ 5 ]
   dt: d
   data: [ 0, 0, 0, 0, 0 ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -120., 0.5, 1.0e+00 ]
rms_px: 2.5e-01
board: 'charuco 7x5 30mm'
"""


def _opencv_reads(path) -> dict:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    values = {key: fs.getNode(key).mat() for key in ("K1", "D1", "K2", "D2", "R", "T")}
    values |= {"rms_px": fs.getNode("rms_px").real(), "board": fs.getNode("board").string(),
               "image_size": (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))}
    fs.release()
    return values


@pytest.mark.parametrize("style", ["facelab", "float32 and columns", "hand-written"])
def test_reads_what_opencv_reads(tmp_path, style):
    """Independent reference: every value equals what cv2.FileStorage reads from the same file."""
    path = tmp_path / "calibration.yaml"
    cal = sample_calibration(3)
    if style == "facelab":
        write_calibration(cal, path)
    elif style == "float32 and columns":
        write_raw_calibration(path, **raw_calibration_values(
            cal, K1=cal.K1.astype(np.float32), D1=cal.D1.reshape(5, 1), rms_px=0.5, board="b"))
    else:
        path.write_text(_HAND_WRITTEN, encoding="utf-8")
    ours, reference = read_calibration(path), _opencv_reads(path)
    assert ours.image_size == reference["image_size"] and ours.rms_px == pytest.approx(reference["rms_px"])
    assert ours.board == reference["board"]
    for key, name in (("K1", "K1"), ("K2", "K2"), ("R", "R")):
        np.testing.assert_array_equal(getattr(ours, name), reference[key])
    for key, name in (("D1", "D1"), ("D2", "D2"), ("T", "T_mm")):
        np.testing.assert_array_equal(getattr(ours, name), reference[key].ravel())


def test_huge_cols_is_refused_before_anything_is_allocated(tmp_path):
    """cv2.FileStorage aborts the process (heap corruption) on this file."""
    path = tmp_path / "calibration.yaml"
    write_calibration(sample_calibration(), path)
    text = path.read_text(encoding="utf-8").replace("cols: 3", "cols: 2147483647", 1)
    path.write_text(text, encoding="utf-8")
    with pytest.raises(FacelabError, match="at most") as info:
        read_calibration(path)
    assert info.value.field == "K1" and info.value.path == str(path)


@pytest.mark.parametrize("change, field, words", [
    (("cols: 3", "cols: 2"), "K1", "= 6 values but data holds 9"),
    (("dt: d", "dt: q"), "K1", "dt is 'q'"),
    (("rows: 3", "rows: -3"), "K1", "rows is -3"),
    (("image_width: 640", "image_width: 640.5"), "image_width", "expected an integer"),
    (("image_width: 640", "image_width: 99999999"), "image_width, image_height", "1–65536"),
    (("image_height: 480", "image_width: 480"), "image_width", "twice"),
    (("K1: !!opencv-matrix", "K1: !!python/object"), "K1", "tag"),
    (("data: [ -120.", "data: [ , -120."), "T", "empty value"),
])
def test_malformed_matrices_and_keys_name_the_key(tmp_path, change, field, words):
    path = tmp_path / "calibration.yaml"
    write_calibration(sample_calibration(), path)
    path.write_text(path.read_text(encoding="utf-8").replace(*change, 1), encoding="utf-8")
    with pytest.raises(FacelabError, match=words) as info:
        read_calibration(path)
    assert info.value.field == field


@pytest.mark.parametrize("content", [b"", b"\x00\x01\xff" * 50, b"%YAML:1.0\n---\n", b"%YAML:1.0\nK1: [1, 2",
                                     b"format: facelab-calibration/1\n  indented: 1\n", "ş: 1".encode("utf-16")])
def test_empty_truncated_or_binary_files_give_a_facelab_error(tmp_path, content):
    """cv2.FileStorage raises SystemError on these."""
    path = tmp_path / "calibration.yaml"
    path.write_bytes(content)
    with pytest.raises(FacelabError) as info:
        read_calibration(path)
    assert info.value.path == str(path)


def test_a_huge_file_is_not_read(tmp_path):
    path = tmp_path / "calibration.yaml"
    path.write_bytes(b"# " + b"x" * (2 << 20))
    with pytest.raises(FacelabError, match="larger than"):
        read_calibration(path)
