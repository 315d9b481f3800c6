"""The Similarity tab: the visual phoneme similarity matrix (the paper's Figure 7).

Consumes the open study's model (``results/model/codebook``; reloaded when the study changes,
e.g. after training) or a :class:`pipeline.codebook.model.TrainedModel` given directly; produces a
view: the matrix as a heat map with every phone label on both axes and values on hover,
ordered by phoneme or by hierarchical clustering (with its dendrogram), a slider for the
constant v of eq. 2 that redraws ``S = exp(−v · d)`` live from the model's normalised
distances (:mod:`pipeline.codebook.similarity_analysis`), and for the selected phoneme its nearest phonemes.
"""
from __future__ import annotations

import logging

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QSlider,
    QStackedWidget,
    QVBoxLayout,
    QWidget,
)

from app.tabs.context import TabContext
from pipeline.codebook.model import TrainedModel, load_model
from pipeline.codebook.params import V_DEFAULT
from pipeline.codebook.similarity_analysis import (
    cluster_phones,
    nearest_phones,
    normalised_distances,
    similarity_at,
)
from pipeline.core.errors import FacelabError
from pipeline.study.layout import StudyLayout
from widgets.heatmap import HeatMap

log = logging.getLogger(__name__)

ORDERS = ("by phoneme", "by hierarchical clustering")
#: slider steps per unit of v; the slider spans V_MIN … V_MAX
V_STEPS, V_MIN, V_MAX = 2, 0.5, 40.0
N_NEAREST = 6


class SimilarityTab(QWidget):
    """Heat map, ordering, v slider and the nearest phonemes of the selected one."""

    title = "Similarity"

    def __init__(self, context: TabContext, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.context = context
        self.model = context.model
        self.trained = None
        self.phones: tuple[str, ...] = ()
        self.distances = np.zeros((0, 0))
        self.clustering = None
        self.selected = ""
        self.empty = QLabel("No trained model yet: train one in the Training tab.", self)
        self.empty.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.heatmap = HeatMap(self, value_name="S")
        self.heatmap.cellClicked.connect(lambda row, _col: self.select_phone(self.phones[row]))
        self.order_combo = QComboBox(self)
        self.order_combo.addItems(ORDERS)
        self.order_combo.currentIndexChanged.connect(lambda _i: self.redraw(reorder=True))
        self.slider = QSlider(Qt.Orientation.Horizontal, self)
        self.slider.setRange(int(V_MIN * V_STEPS), int(V_MAX * V_STEPS))
        self.slider.setValue(int(V_DEFAULT * V_STEPS))
        self.slider.valueChanged.connect(lambda _v: self.redraw())
        self.v_label = QLabel(self)
        self.phone_combo = QComboBox(self)
        self.phone_combo.currentTextChanged.connect(self.select_phone)
        self.nearest = QListWidget(self)
        self.nearest_title = QLabel("Nearest phonemes", self)
        controls = QHBoxLayout()
        controls.addWidget(QLabel("Order", self))
        controls.addWidget(self.order_combo)
        controls.addSpacing(20)
        controls.addWidget(QLabel("v", self))
        controls.addWidget(self.slider, 1)
        controls.addWidget(self.v_label)
        side = QVBoxLayout()
        side.addWidget(QLabel("Phoneme", self))
        side.addWidget(self.phone_combo)
        side.addWidget(self.nearest_title)
        side.addWidget(self.nearest, 1)
        body = QHBoxLayout()
        body.addWidget(self.heatmap, 4)
        body.addLayout(side, 1)
        page = QWidget(self)
        page_layout = QVBoxLayout(page)
        page_layout.addLayout(controls)
        page_layout.addLayout(body, 1)
        self.stack = QStackedWidget(self)
        self.stack.addWidget(self.empty)
        self.stack.addWidget(page)
        QVBoxLayout(self).addWidget(self.stack)
        self.model.studyOpened.connect(lambda _p: self.reload_model())
        self.model.studyChanged.connect(self.reload_model)
        self.model.studyClosed.connect(lambda: self.stack.setCurrentIndex(0))
        self.reload_model()

    # --- data -------------------------------------------------------------------------------
    def reload_model(self) -> None:
        """Show the open study's saved model, if it has one."""

        path = self.model.path
        target = StudyLayout(path).codebook_model.with_suffix(".json") if path is not None else None
        if target is None or not target.is_file():
            self.stack.setCurrentIndex(0)
            return
        try:
            self.set_trained_model(load_model(target))
        except FacelabError as error:
            log.warning("Similarity: cannot read the model: %s", error)
            self.empty.setText(f"Cannot read the model: {error}")
            self.stack.setCurrentIndex(0)

    def set_trained_model(self, trained: TrainedModel) -> None:
        """Show the similarity of a :class:`pipeline.codebook.model.TrainedModel`."""
        self.trained = trained
        self.phones = tuple(trained.phones)
        self.distances = normalised_distances(trained.similarity, v=trained.settings.v)
        self.clustering = cluster_phones(self.distances)
        fallback = "b" if "b" in self.phones else self.phones[0]
        keep = self.selected if self.selected in self.phones else fallback
        self.phone_combo.blockSignals(True)
        self.phone_combo.clear()
        self.phone_combo.addItems(list(self.phones))
        self.phone_combo.blockSignals(False)
        self.stack.setCurrentIndex(1)
        self.redraw(reorder=True)
        self.select_phone(keep)

    # --- what the controls do ---------------------------------------------------------------
    def v(self) -> float:
        return self.slider.value() / V_STEPS

    def set_v(self, v: float) -> None:
        self.slider.setValue(int(round(v * V_STEPS)))

    def set_order(self, name: str) -> None:
        self.order_combo.setCurrentIndex(ORDERS.index(name))

    def matrix(self) -> np.ndarray:
        """(P, P) the similarity at the slider's v, in the model's phone order."""
        return similarity_at(self.distances, v=self.v())

    def order(self) -> np.ndarray:
        """(P,) the display order of the phones."""
        if self.clustering is not None and self.order_combo.currentIndex() == 1:
            return self.clustering.order
        return np.arange(len(self.phones))

    def redraw(self, *, reorder: bool = False) -> None:
        self.v_label.setText(f"{self.v():.1f}")
        if self.trained is None:
            return
        if reorder:
            clustered = self.order_combo.currentIndex() == 1
            self.heatmap.set_data(self.matrix(), self.phones, order=self.order(),
                                  linkage=self.clustering.linkage if clustered else None,
                                  levels=(0.0, 1.0))
        else:
            self.heatmap.set_values(self.matrix())
        if self.selected:
            self._fill_nearest()

    def select_phone(self, phone: str) -> None:
        """Show the nearest phonemes of ``phone``."""
        if phone not in self.phones:
            return
        self.selected = phone
        if self.phone_combo.currentText() != phone:
            self.phone_combo.setCurrentText(phone)
        self._fill_nearest()

    def nearest_of(self, phone: str, k: int = N_NEAREST) -> list[tuple[str, float]]:
        return nearest_phones(self.matrix(), self.phones, phone, k=k)

    def _fill_nearest(self) -> None:
        self.nearest_title.setText(f"Nearest phonemes of /{self.selected}/ at v = {self.v():.1f}")
        self.nearest.clear()
        for label, value in self.nearest_of(self.selected):
            self.nearest.addItem(f"{label:>4}   S = {value:.3f}")
