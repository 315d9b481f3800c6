"""Shared fixtures: a seeded random generator, isolated user folders, and the Qt platform.

Tests never read or write the user's real preferences, caches or runtime folder: the session
points ``FACELAB_CONFIG_DIR``, ``XDG_RUNTIME_DIR`` (mode 0700) and ``XDG_CACHE_HOME`` at
temporary folders, and every test gets its own ``FACELAB_CONFIG_DIR`` besides.
"""
from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np
import pytest

from tests.fixtures.seed import SEED

_session_dir: str | None = None


def _isolate_user_folders() -> None:
    global _session_dir
    _session_dir = tempfile.mkdtemp(prefix="facelab-tests-")
    for variable, name in (("FACELAB_CONFIG_DIR", "config"), ("XDG_RUNTIME_DIR", "runtime"),
                           ("XDG_CACHE_HOME", "cache"), ("XDG_CONFIG_HOME", "xdg-config")):
        folder = os.path.join(_session_dir, name)
        os.makedirs(folder, mode=0o700, exist_ok=True)
        os.chmod(folder, 0o700)
        os.environ[variable] = folder


@pytest.hookimpl(trylast=True)
def pytest_configure(config: pytest.Config) -> None:
    """Choose the Qt platform after pytest-xvfb has (or has not) started an X server."""
    _isolate_user_folders()
    try:
        import pytest_xvfb
        xvfb = pytest_xvfb.xvfb_instance
    except ImportError:
        xvfb = None
    has_x = xvfb is not None and xvfb.display is not None and bool(os.environ.get("DISPLAY"))
    os.environ["QT_QPA_PLATFORM"] = "xcb" if has_x else "offscreen"
    from widgets.gl_setup import share_gl_contexts

    share_gl_contexts()          # before pytest-qt creates the QApplication


def pytest_unconfigure(config: pytest.Config) -> None:
    if _session_dir is not None:
        shutil.rmtree(_session_dir, ignore_errors=True)


@pytest.fixture
def rng() -> np.random.Generator:
    """The one source of randomness in tests: a seeded numpy Generator."""
    return np.random.default_rng(SEED)


@pytest.fixture(autouse=True)
def config_dir(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """A fresh, empty ``FACELAB_CONFIG_DIR`` for each test."""
    folder = tmp_path_factory.mktemp("facelab-config")
    monkeypatch.setenv("FACELAB_CONFIG_DIR", str(folder))
    return folder


@pytest.fixture(scope="session")
def demo_progress() -> list[float]:
    """The progress fractions that the session's :func:`demo_study` build reported, in order."""
    return []


@pytest.fixture(scope="session")
def demo_study(tmp_path_factory: pytest.TempPathFactory, demo_progress: list[float]):
    """A small demo study (6 sentences in two takes, one audio-only voice), built once.

    Seed 11 is not one any stage was tuned on. Tests that write into it write only under
    ``results/`` and ``corpus/``; the progress fractions it reported are in ``demo_progress``.
    """
    from pipeline.demo.build import build_demo  # deferred: only sessions that need the demo build it

    out = tmp_path_factory.mktemp("demo") / "study"
    build_demo(out, utterances=6, voices=1, seed=11,
               progress=lambda f, m="": demo_progress.append(f))
    return out


class SyncTabContext:
    """A study model and a synchronous job runner for testing one tab on its own.

    ``context`` is the :class:`app.tabs.context.TabContext` to give the tab; the messages of failed
    jobs are collected in ``errors``.
    """

    def __init__(self, preferences_file) -> None:
        from app.jobs import JobRunner
        from app.study_model import StudyModel
        from app.tabs.context import TabContext

        self.model = StudyModel(preferences_file=preferences_file)
        self.errors: list[str] = []

        def run_job(fn, *args, title, on_success=None, **kwargs):
            runner = JobRunner(synchronous=True)
            runner.failed.connect(self.errors.append)
            if on_success is not None:
                runner.succeeded.connect(on_success)
            runner.start(fn, *args, title=title, **kwargs)
            return runner

        self.run_job = run_job
        self.context = TabContext(self.model, run_job)


@pytest.fixture
def tab_context(tmp_path) -> SyncTabContext:
    """See :class:`SyncTabContext`; preferences go to ``tmp_path``."""
    return SyncTabContext(tmp_path / "preferences.toml")
