"""Run a pipeline function as a job: on a worker thread, with progress, cancel and errors.

Consumes a callable ``fn(*args, progress=cb, cancel=cb, **kwargs)`` (``progress`` and
``cancel`` are passed only where ``fn`` accepts them); produces Qt signals on the GUI thread:
``started(title)``, ``progressed(fraction, message)`` (rate-limited), then exactly one of
``succeeded(result)``, ``failed(message)``, ``cancelled()``, then ``finished()``.

A :class:`pipeline.core.errors.FacelabError` becomes ``failed`` with its message; any other
exception becomes ``failed`` with a short message, its traceback going to the log only.
"""
from __future__ import annotations

import inspect
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, QThread, Signal, Slot

from pipeline.core.errors import CancelledError, FacelabError

log = logging.getLogger(__name__)

#: least time between two progress signals, seconds
MIN_PROGRESS_INTERVAL_S = 0.05


def accepts_keyword(fn: Callable, name: str) -> bool:
    """Whether ``fn`` takes the keyword argument ``name`` (or ``**kwargs``)."""
    try:
        parameters = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):  # builtins without a signature
        return False
    return any(p.name == name or p.kind is p.VAR_KEYWORD for p in parameters)


class _Throttle:
    """Forward ``(fraction, message)`` at most every ``interval_s``; keep the latest for a flush."""

    def __init__(self, emit: Callable[[float, str], None], interval_s: float) -> None:
        self._emit = emit
        self._interval_s = interval_s
        self._last_s = -float("inf")
        self._pending: tuple[float, str] | None = None

    def __call__(self, fraction: float, message: str = "") -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        now = time.monotonic()
        if now - self._last_s >= self._interval_s or fraction >= 1.0:
            self._last_s, self._pending = now, None
            self._emit(fraction, str(message))
        else:
            self._pending = (fraction, str(message))

    def flush(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self._emit(*pending)


def _execute(fn: Callable, args: tuple, kwargs: dict, *, title: str,
             progress: _Throttle, cancel_event: threading.Event) -> tuple[str, Any]:
    """Call ``fn``; return ``("ok", result)``, ``("cancelled", None)`` or ``("error", message)``."""
    if accepts_keyword(fn, "progress"):
        kwargs = {**kwargs, "progress": progress}
    if accepts_keyword(fn, "cancel"):
        kwargs = {**kwargs, "cancel": cancel_event.is_set}
    name = title or getattr(fn, "__name__", "job")
    try:
        result = fn(*args, **kwargs)
    except CancelledError:
        outcome: tuple[str, Any] = ("cancelled", None)
    except FacelabError as error:
        log.warning("%s failed: %s", name, error)
        outcome = ("error", str(error))
    except Exception as error:
        log.error("%s failed unexpectedly", name, exc_info=True)
        outcome = ("error", f"{name} failed unexpectedly ({type(error).__name__}: {error}). "
                            "The details are in the log.")
    else:
        outcome = ("cancelled", None) if cancel_event.is_set() else ("ok", result)
    progress.flush()
    return outcome


class _JobThread(QThread):
    reported = Signal(float, str)

    def __init__(self, fn: Callable, args: tuple, kwargs: dict, *, title: str,
                 cancel_event: threading.Event, interval_s: float) -> None:
        super().__init__()
        self._call = (fn, args, kwargs)
        self._title = title
        self._cancel_event = cancel_event
        self._interval_s = interval_s
        self.outcome: tuple[str, Any] | None = None

    def run(self) -> None:  # worker thread
        throttle = _Throttle(self.reported.emit, self._interval_s)
        fn, args, kwargs = self._call
        self.outcome = _execute(fn, args, kwargs, title=self._title, progress=throttle,
                                cancel_event=self._cancel_event)


class JobRunner(QObject):
    """Runs one job at a time; make several runners to run jobs side by side.

    Parameters
    ----------
    parent
        Qt parent.
    synchronous
        Run the job inside :meth:`start` on the calling thread (for tests and scripts); the
        signals are the same, emitted before :meth:`start` returns.
    min_interval_s
        Least time between two ``progressed`` signals, seconds (a fraction of 1.0 always goes).
    """

    started = Signal(str)
    progressed = Signal(float, str)
    succeeded = Signal(object)
    failed = Signal(str)
    cancelled = Signal()
    finished = Signal()

    def __init__(self, parent: QObject | None = None, *, synchronous: bool = False,
                 min_interval_s: float = MIN_PROGRESS_INTERVAL_S) -> None:
        super().__init__(parent)
        self.synchronous = synchronous
        self._interval_s = min_interval_s
        self._cancel_event = threading.Event()
        self._thread: _JobThread | None = None
        self._running = False
        self.title = ""

    def is_running(self) -> bool:
        """Whether a job has started and its outcome has not been delivered yet."""
        return self._running

    def start(self, fn: Callable, *args: Any, title: str = "", **kwargs: Any) -> None:
        """Run ``fn(*args, **kwargs)`` as a job called ``title``.

        Raises
        ------
        RuntimeError
            When this runner is already running a job.
        """
        if self._running:
            raise RuntimeError(f"job runner is busy with {self.title!r}")
        self._running = True
        self.title = title or getattr(fn, "__name__", "job")
        self._cancel_event = threading.Event()
        log.info("Started: %s", self.title)
        self.started.emit(self.title)
        if self.synchronous:
            throttle = _Throttle(self.progressed.emit, self._interval_s)
            self._deliver(_execute(fn, args, kwargs, title=self.title, progress=throttle,
                                   cancel_event=self._cancel_event))
            return
        thread = _JobThread(fn, args, kwargs, title=self.title, cancel_event=self._cancel_event,
                            interval_s=self._interval_s)
        thread.reported.connect(self._on_reported)
        thread.finished.connect(self._on_thread_finished)
        self._thread = thread
        thread.start()

    def cancel(self) -> None:
        """Ask the running job to stop (its next ``cancel()`` check raises); no-op when idle."""
        if self._running and not self._cancel_event.is_set():
            log.info("Cancelling: %s", self.title)
            self._cancel_event.set()

    def cancel_requested(self) -> bool:
        """Whether :meth:`cancel` was called for the running job."""
        return self._running and self._cancel_event.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the worker thread ends, then deliver the outcome; False on timeout."""
        thread = self._thread
        if thread is None:
            return True
        if timeout_s is None:
            thread.wait()
        elif not thread.wait(max(0, int(timeout_s * 1000))):
            return False
        self._on_thread_finished()
        return True

    @Slot(float, str)
    def _on_reported(self, fraction: float, message: str) -> None:
        if self._running:
            self.progressed.emit(fraction, message)

    @Slot()
    def _on_thread_finished(self) -> None:
        thread = self._thread
        if thread is None or not thread.isFinished():
            return
        thread.wait()
        self._thread = None
        outcome = thread.outcome or ("error", f"{self.title} ended without a result")
        thread.deleteLater()
        self._deliver(outcome)

    def _deliver(self, outcome: tuple[str, Any]) -> None:
        kind, payload = outcome
        self._running = False
        if kind == "ok":
            log.info("Finished: %s", self.title)
            self.succeeded.emit(payload)
        elif kind == "cancelled":
            log.info("Cancelled: %s", self.title)
            self.cancelled.emit()
        else:
            self.failed.emit(payload)
        self.finished.emit()
