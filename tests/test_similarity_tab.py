"""GUI tests of the Similarity tab on a model trained on a small synthetic study (b/p/m share a
lip closure by construction), and of the pure functions in :mod:`pipeline.codebook.similarity_analysis`.

References: eq. 2 rebuilt from the codebook with :func:`pipeline.codebook.similarity.similarity_matrix`
at the model's stored distance scale, and scipy's own dendrogram of the linkage.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.cluster.hierarchy import dendrogram

from app.tabs.similarity import SimilarityTab
from pipeline.codebook.model import save_model, train_model
from pipeline.codebook.similarity import pc_scales, similarity_matrix, visual_similarity
from pipeline.codebook.similarity_analysis import (
    cluster_phones,
    nearest_phones,
    normalised_distances,
    similarity_at,
)
from pipeline.core.errors import FacelabError
from pipeline.formats.phoneset import TR29_LABELS
from pipeline.study.layout import create_study
from tests.fixtures.av_corpus import make_corpus

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    study = tmp_path_factory.mktemp("similarity") / "study"
    create_study(study, "similarity test")
    corpus = make_corpus(study / "corpus", n_utts=8, n_speakers=2, seed=5)
    save_model(train_model(corpus), study / "results" / "model" / "codebook")
    return study


@pytest.fixture
def tab(qtbot, study, tab_context):
    model = tab_context.model
    tab = SimilarityTab(tab_context.context)
    qtbot.addWidget(tab)
    tab.resize(1400, 860)
    model.open_study(study)
    assert tab.trained is not None
    return tab


def reference(trained, v: float) -> np.ndarray:
    """Eq. 2 from the codebook at the model's stored scale D."""
    cb = trained.codebook
    means = visual_similarity(cb).phone_means / pc_scales(cb)[None]
    s, _ = similarity_matrix(means, v=v, scale=trained.record.similarity_scale)
    return s


def test_heatmap_carries_every_phone_label(tab):
    expected = set(TR29_LABELS)
    assert len(expected) == 31 and set(tab.phones) == expected
    for axis in ("left", "bottom", "top"):
        labels = tab.heatmap.tick_labels(axis)
        assert len(labels) == 31 and set(labels) == expected
    tab.set_order("by hierarchical clustering")
    assert set(tab.heatmap.tick_labels("left")) == expected


def test_v_slider_redraws_exp_minus_v_d(tab):
    np.testing.assert_allclose(tab.heatmap.displayed_values(), reference(tab.trained, 10.0), atol=1e-12)
    before = tab.heatmap.displayed_values().copy()
    tab.set_v(4.0)
    assert tab.v() == 4.0
    shown = tab.heatmap.displayed_values()
    np.testing.assert_allclose(shown, reference(tab.trained, 4.0), atol=1e-12)
    off = ~np.eye(31, dtype=bool)
    assert np.all(shown[off] >= before[off]) and np.any(shown[off] > before[off] + 1e-3)
    tab.set_order("by hierarchical clustering")
    tab.set_v(20.0)
    order = tab.order()
    np.testing.assert_allclose(tab.heatmap.displayed_values(),
                               reference(tab.trained, 20.0)[np.ix_(order, order)], atol=1e-12)


def test_hierarchical_order_is_a_permutation_with_its_dendrogram(tab):
    tab.set_order("by hierarchical clustering")
    order = tab.order()
    assert sorted(order.tolist()) == list(range(31))
    assert tab.heatmap.has_dendrogram()
    assert dendrogram(tab.clustering.linkage, no_plot=True)["leaves"] == order.tolist()
    assert list(tab.heatmap.displayed_row_labels()) == [tab.phones[i] for i in order]
    tab.set_order("by phoneme")
    assert not tab.heatmap.has_dendrogram() and tab.order().tolist() == list(range(31))


def test_nearest_phonemes_of_b_and_hover(tab):
    nearest = [label for label, _ in tab.nearest_of("b", k=3)]
    assert {"p", "m"} & set(nearest)
    tab.select_phone("b")
    assert tab.nearest.count() > 0 and "/b/" in tab.nearest_title.text()
    hovered: list[tuple[int, int, float]] = []
    tab.heatmap.cellHovered.connect(lambda r, c, v: hovered.append((r, c, v)))
    b, p = tab.phones.index("b"), tab.phones.index("p")
    tab.heatmap.hover(b, p)
    assert hovered == [(b, p, pytest.approx(tab.matrix()[b, p]))]
    assert f"{tab.matrix()[b, p]:.3f}" in tab.heatmap.readout.text()
    # a click on a cell selects its row's phoneme
    tab.heatmap.cellClicked.emit(p, b)
    assert tab.selected == "p" and tab.phone_combo.currentText() == "p"


def test_similarity_view_functions(rng):
    points = rng.normal(size=(6, 3))
    dist = np.linalg.norm(points[:, None] - points[None], axis=2)
    s10 = np.exp(-10 * dist / 10.0)
    d = normalised_distances(s10, v=10.0)
    np.testing.assert_allclose(d, dist / 10.0, atol=1e-12)
    np.testing.assert_allclose(similarity_at(d, v=3.0), np.exp(-3.0 * dist / 10.0), atol=1e-12)
    s10[0, 1:] = s10[1:, 0] = 0.0                       # a phone with no evidence
    d = normalised_distances(s10, v=10.0)
    assert np.isinf(d[0, 1]) and similarity_at(d, v=2.0)[0, 1] == 0.0
    clustering = cluster_phones(d)
    assert sorted(clustering.order.tolist()) == list(range(6))
    labels = list("abcdef")
    near = nearest_phones(similarity_at(d, v=1.0), labels, "c", k=2)
    j = [k for k in np.argsort(dist[2]) if k not in (0, 2)][0]
    assert near[0][0] == labels[j]
    with pytest.raises(FacelabError, match="v is"):
        similarity_at(d, v=-1.0)
    with pytest.raises(FacelabError, match="not in the matrix"):
        nearest_phones(s10, labels, "x")


def test_screenshot(qtbot, tab, tmp_path):
    tab.set_order("by hierarchical clustering")
    tab.select_phone("b")
    tab.show()
    qtbot.wait(50)
    target = tmp_path / "similarity.png"
    assert tab.grab().save(str(target)) and target.stat().st_size > 10_000
