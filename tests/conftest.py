"""Shared test set-up: headless Qt, isolated cache, a guard against leaked threads, and a
loader for the scripts in benchmarks/."""

from __future__ import annotations

import importlib
import os
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("MPLBACKEND", "Agg")

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Demo data and other cached files go to a per-session temporary folder, never ~/.cache."""
    cache = tmp_path_factory.getbasetemp() / "navapp-cache"
    monkeypatch.setenv("NAVAPP_CACHE_DIR", str(cache))


@pytest.fixture
def no_thread_leak():
    """Fail the test when it leaves a thread running (allows 5 s for threads to wind down)."""
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra:
            return
        time.sleep(0.05)
    names = ", ".join(sorted(t.name for t in extra))
    pytest.fail(f"threads left running after the test: {names}")


@pytest.fixture
def window(qtbot, tmp_path, no_thread_leak):
    """A shown :class:`navapp.ui.main_window.MainWindow` (1280x860, offscreen), closed after
    the test; closing must leave no prop in the views (the scene is unloaded)."""
    from navapp.ui.main_window import MainWindow

    win = MainWindow(recent_path=tmp_path / "recent.json")
    qtbot.addWidget(win)
    win.resize(1280, 860)
    win.show()
    qtbot.waitExposed(win)
    yield win
    win.close()
    assert win.scene.views["axial"].renderer.GetViewProps().GetNumberOfItems() == 0


@pytest.fixture
def load_benchmark():
    """A function importing ``benchmarks/<name>.py`` as a module (the scripts import their
    siblings, so the folder is on ``sys.path`` while it loads)."""

    def load(name: str):
        sys.path.insert(0, str(BENCHMARKS))
        try:
            return importlib.import_module(name)
        finally:
            sys.path.remove(str(BENCHMARKS))

    return load
