"""GUI tests of the Training tab on a small synthetic study: cancel midway, then train to the end.

The corpus is :func:`tests.fixtures.av_corpus.make_corpus` (TextGrids included); the references are
counted directly from its TextGrids, independently of the codebook code.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from PySide6.QtCore import Qt

from app.jobs import JobRunner
from app.study_model import StudyModel
from app.tabs.context import TabContext
from app.tabs.training import STAGES, TrainingTab, context_strings, needs_alignment
from pipeline.codebook.model import load_model
from pipeline.formats.corpus import read_corpus
from pipeline.formats.textgrid import read_textgrid
from pipeline.study.layout import create_study
from tests.fixtures.av_corpus import make_corpus

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    study = tmp_path_factory.mktemp("training") / "study"
    create_study(study, "training test")
    make_corpus(study / "corpus", n_utts=8, n_speakers=2, seed=3)
    return study


@pytest.fixture
def study(template, tmp_path):
    out = tmp_path / "study"
    shutil.copytree(template, out)
    return out


def make_tab(qtbot, tmp_path, *, synchronous: bool):
    model = StudyModel(preferences_file=tmp_path / "preferences.toml")
    events: dict[str, list] = {"failed": [], "cancelled": [], "succeeded": []}

    def run_job(fn, *args, title, on_success=None, **kwargs):
        runner = JobRunner(synchronous=synchronous)
        runner.failed.connect(events["failed"].append)
        runner.cancelled.connect(lambda: events["cancelled"].append(True))
        runner.succeeded.connect(events["succeeded"].append)
        if on_success is not None:
            runner.succeeded.connect(on_success)
        runner.start(fn, *args, title=title, **kwargs)
        return runner

    tab = TrainingTab(TabContext(model, run_job))
    qtbot.addWidget(tab)
    tab.resize(1400, 860)
    tab.events = events
    return tab, model


def training_phones(corpus_dir) -> list[list[str]]:
    corpus = read_corpus(corpus_dir)
    return [[iv.label for iv in read_textgrid(corpus.utterance_paths(corpus.av_speaker, u).textgrid).phones]
            for u in corpus.train_ids]


def test_cancel_midway_writes_nothing_then_training_to_the_end(qtbot, study, tmp_path):
    tab, model = make_tab(qtbot, tmp_path, synchronous=True)
    model.open_study(study)
    assert tab.selected_speakers() == ["spk01", "spk02"]
    seen: list[tuple[float, str]] = []

    def cancel_in_codebook(fraction: float, message: str) -> None:
        seen.append((fraction, message))
        if message.startswith("codebook"):
            tab.cancel()

    tab.trainingProgressed.connect(cancel_in_codebook)
    tab.train()
    assert tab.outcome() == "cancelled" and tab.events["cancelled"] == [True]
    assert tab.events["failed"] == [] and tab.events["succeeded"] == []
    assert not (study / "results" / "model" / "codebook.json").exists()
    assert not (study / "results" / "model" / "codebook.npz").exists()
    assert 0 < tab.bar.value() < 1000
    assert tab.stage_labels["PCA"].text().startswith("✓")
    assert tab.train_button.isEnabled() and not tab.cancel_button.isEnabled()

    tab.trainingProgressed.disconnect(cancel_in_codebook)
    seen.clear()
    tab.trainingProgressed.connect(lambda f, m: seen.append((f, m)))
    changed: list[bool] = []
    model.studyChanged.connect(lambda: changed.append(True))
    trained_paths: list[str] = []
    tab.modelTrained.connect(trained_paths.append)
    tab.context_spin.setValue(2)
    tab.pcs_spin.setValue(12)
    tab.train()
    assert tab.outcome() == "done", tab.events["failed"]
    path = study / "results" / "model" / "codebook.json"
    assert path.is_file() and trained_paths == [str(path)] and changed
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    stages = [m.split(" · ")[0] for _, m in seen]
    assert [s for s in STAGES if s in stages] == ["PCA", "codebook", "similarity matrix"]
    assert "alignment" not in stages                     # the corpus has its TextGrids
    saved = load_model(path)
    assert saved.pca.n_components == 12 and saved.settings.context == 2
    # independent counts from the TextGrids: entries = phone occurrences; context-phones at C = 2
    phones = training_phones(study / "corpus")
    windows = {tuple((["sil"] * 2 + p + ["sil"] * 2)[k:k + 5]) for p in phones for k in range(len(p))}
    assert saved.codebook.n_entries == sum(map(len, phones))
    text = tab.counts_text()
    assert f"<b>{len(windows)}</b> context-phones" in text
    assert f"<b>{sum(map(len, phones))}</b> entries" in text
    np.testing.assert_allclose(tab.variance.cumulative_percent()[-1],
                               100 * saved.pca.explained_ratio.sum())


def test_threaded_training_stays_cancellable_and_finishes(qtbot, study, tmp_path):
    tab, model = make_tab(qtbot, tmp_path, synchronous=False)
    model.open_study(study)
    tab.train()
    assert tab.is_training()
    qtbot.waitUntil(lambda: tab.bar.value() > 0, timeout=20_000)
    qtbot.mouseClick(tab.cancel_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not tab.is_training(), timeout=20_000)
    assert tab.outcome() == "cancelled"
    assert not (study / "results" / "model" / "codebook.json").exists()
    tab.train()
    qtbot.waitUntil(lambda: not tab.is_training(), timeout=60_000)
    assert tab.outcome() == "done", tab.events["failed"]
    assert (study / "results" / "model" / "codebook.json").is_file()


def test_codebook_browser_filters_by_centre_and_context(qtbot, study, tmp_path):
    tab, model = make_tab(qtbot, tmp_path, synchronous=True)
    model.open_study(study)
    tab.train()
    assert tab.outcome() == "done"
    phones = training_phones(study / "corpus")
    flat = [p for utt in phones for p in utt]
    tab.centre_combo.setCurrentText("b")
    assert tab.entries.rowCount() == flat.count("b") > 0
    assert all("[b]" in tab.entries.item(r, 1).text() for r in range(tab.entries.rowCount()))
    pairs = sum(1 for utt in phones for k in range(1, len(utt)) if utt[k] == "b" and utt[k - 1] == "sil")
    tab.left_combo.setCurrentText("sil")
    assert tab.entries.rowCount() == pairs
    tab.left_combo.setCurrentIndex(0)
    tab.entries.selectRow(0)
    j = int(tab.entries.item(0, 0).text())
    assert "spk01" in tab.entry_label.text() and "spk02" in tab.entry_label.text()
    cb = tab.trained.codebook
    same = [k for k, s in enumerate(context_strings(cb.contexts, 3))
            if s == context_strings(cb.contexts[j:j + 1], 3)[0]]
    assert f"{len(same)} {'entry has' if len(same) == 1 else 'entries share'}" in tab.entry_label.text()
    assert len(tab.pc_plot.getPlotItem().listDataItems()) == 6
    assert tab.lsf_plot.getPlotItem().listDataItems()


def test_needs_alignment_when_a_textgrid_is_missing(study):
    assert not needs_alignment(study / "corpus")
    (study / "corpus" / "spk01" / "u002.TextGrid").unlink()
    assert needs_alignment(study / "corpus")


def test_screenshot(qtbot, study, tmp_path):
    tab, model = make_tab(qtbot, tmp_path, synchronous=True)
    model.open_study(study)
    tab.train()
    tab.show()
    tab.centre_combo.setCurrentText("m")
    tab.entries.selectRow(0)
    qtbot.wait(50)
    image = tab.grab()
    target = tmp_path / "training.png"
    assert image.save(str(target)) and target.stat().st_size > 10_000


def test_a_corpus_without_textgrids_is_aligned_first(qtbot, tmp_path):
    study = tmp_path / "bare"
    create_study(study, "no alignments")
    corpus = make_corpus(study / "corpus", n_utts=4, n_speakers=1, seed=2)
    for path in corpus.glob("*/*.TextGrid"):
        path.unlink()
    tab, model = make_tab(qtbot, tmp_path, synchronous=True)
    model.open_study(study)
    stages: list[str] = []
    tab.trainingProgressed.connect(lambda f, m: stages.append(m.split(" · ")[0]))
    tab.train()
    assert tab.outcome() == "done", tab.events["failed"]
    assert stages[0] == "alignment" and [s for s in STAGES if s in stages] == list(STAGES)
    assert all(tab.stage_labels[s].text().startswith("✓") for s in STAGES)
    ids = read_corpus(corpus).speakers["spk01"]
    assert sorted(p.stem for p in (corpus / "spk01").glob("*.TextGrid")) == list(ids)
    assert (study / "results" / "model" / "aligner.json").is_file()
    assert (study / "results" / "model" / "codebook.json").is_file()
