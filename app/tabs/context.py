"""What a tab gets from the main window: the open study and a way to run jobs."""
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
