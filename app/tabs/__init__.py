"""The main window's tabs. Each is a ``QWidget`` class with a ``title`` and an
``__init__(self, context: TabContext)``; adding a tab is one line in :data:`TABS`."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from app.jobs import JobRunner
from app.study_model import StudyModel


@dataclass(frozen=True)
class TabContext:
    """What a tab gets from the window.

    Attributes
    ----------
    model
        The open study; the tab reads from it and calls its methods.
    run_job
        ``run_job(fn, *args, title=..., on_success=None, **kwargs) -> JobRunner`` runs a
        pipeline function as a job shown in the status bar; its errors go to a dialog.
    """
    model: StudyModel
    run_job: Callable[..., JobRunner]

    def job(self, fn: Callable, *args: Any, title: str,
            on_success: Callable[[Any], None] | None = None, **kwargs: Any) -> JobRunner:
        return self.run_job(fn, *args, title=title, on_success=on_success, **kwargs)


def tab_classes() -> tuple[type, ...]:
    """The tab classes, in tab-bar order."""
    from app.tabs.evaluation import EvaluationTab
    from app.tabs.face import FaceTab
    from app.tabs.labeling import LabelingTab
    from app.tabs.overview import OverviewTab
    from app.tabs.record import RecordTab
    from app.tabs.review import ReviewTab
    from app.tabs.similarity import SimilarityTab
    from app.tabs.training import TrainingTab
    from app.tabs.trajectories import TrajectoriesTab
    return (OverviewTab, RecordTab, LabelingTab, ReviewTab, TrainingTab, SimilarityTab, TrajectoriesTab,
            EvaluationTab, FaceTab)
