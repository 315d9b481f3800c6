"""The calibration wizard on the demo's board views: per-view errors, truth baseline, refusal."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from app.calibration_wizard import CalibrationWizard
from pipeline.capture.stereo_calibration import calibrate_stereo
from pipeline.formats.calibration import read_calibration
from pipeline.study.layout import StudyLayout

pytestmark = pytest.mark.gui


@pytest.fixture
def rig(demo_study, tmp_path) -> StudyLayout:
    """A study whose rig holds a copy of the demo's board views (no calibration.yaml yet)."""
    study = StudyLayout(tmp_path / "study")
    shutil.copytree(StudyLayout(demo_study).board_dir, study.board_dir)
    return study


def make_wizard(qtbot, study: StudyLayout) -> CalibrationWizard:
    wizard = CalibrationWizard(study.calibration, board_dir=study.board_dir, synchronous=True)
    qtbot.addWidget(wizard)
    return wizard


def test_wizard_computes_shows_and_saves_a_calibration_within_half_a_percent(qtbot, rig,
                                                                            demo_study):
    wizard = make_wizard(qtbot, rig)
    n = len(wizard.names)
    assert n >= 8 and wizard.table.rowCount() == n and all(wizard.used())
    wizard.compute()
    result = wizard.result
    assert result is not None and wizard.refusal == "" and wizard.save_button.isEnabled()
    truth = read_calibration(demo_study / "truth" / "calibration.yaml")
    assert abs(result.calibration.baseline_mm / truth.baseline_mm - 1) <= 0.005
    # Every view's errors are in the table, as the pipeline computed them.
    for row, name in enumerate(wizard.names):
        k = result.views.names.index(name)
        shown = [float(wizard.table.item(row, c).text()) for c in (2, 3, 4)]
        np.testing.assert_allclose(shown, result.views.rms_px[k], atol=5e-4)
    assert f"{result.calibration.rms_px:.3f} px" in wizard.summary.text()
    assert f"{result.calibration.baseline_mm:.2f} mm" in wizard.summary.text()
    path = wizard.save()
    saved = read_calibration(path)
    assert path == rig.calibration == rig.root / "rig" / "calibration.yaml"
    np.testing.assert_allclose(saved.T_mm, result.calibration.T_mm, rtol=1e-9)
    # The same folder through the command-line path gives the same rig (independent entry).
    reference = calibrate_stereo(rig.board_dir).calibration
    np.testing.assert_allclose(saved.K1, reference.K1, rtol=1e-6)


def test_dropping_views_recomputes_without_them(qtbot, rig):
    wizard = make_wizard(qtbot, rig)
    dropped = wizard.names[:2]
    for name in dropped:
        wizard.set_used(name, False)
    wizard.compute()
    assert wizard.result is not None
    assert not set(dropped) & set(wizard.result.views.names)
    assert dict(wizard.result.skipped) == {name: "dropped" for name in dropped}
    rows = {wizard.names[r]: wizard.table.item(r, 6).text() for r in range(len(wizard.names))}
    assert all(rows[name] == "dropped" for name in dropped)
    assert wizard.table.item(0, 4).text() == ""             # a dropped view has no error shown


def test_a_bad_set_of_three_views_is_refused_with_the_reason(qtbot, rig):
    wizard = make_wizard(qtbot, rig)
    for name in wizard.names[3:]:
        wizard.set_used(name, False)
    wizard.min_views = 8
    wizard.compute()
    assert wizard.result is None and not wizard.save_button.isEnabled()
    assert wizard.refusal and wizard.reason.text() == wizard.refusal
    assert "3 usable view(s)" in wizard.refusal and "at least 8 are needed" in wizard.refusal
    assert wizard.save() is None and not rig.calibration.exists()


def test_a_folder_without_images_is_refused_with_its_name(qtbot, tmp_path):
    study = StudyLayout(tmp_path)
    study.board_dir.mkdir(parents=True)
    wizard = make_wizard(qtbot, study)
    assert "holds no calibration images" in wizard.refusal
    assert str(tmp_path / "rig" / "board") in wizard.reason.text()


def test_without_a_board_folder_nothing_is_loaded(qtbot, tmp_path):
    wizard = make_wizard(qtbot, StudyLayout(tmp_path))
    assert wizard.names == [] and wizard.refusal == "" and not wizard.save_button.isEnabled()
