"""Long work off the GUI thread: one-shot tasks with progress and cancel, a serial queue.

- :class:`TaskThread` runs ``fn(progress, cancelled)`` once on a worker thread;
  ``progress(fraction, text)`` may be called from ``fn`` and arrives on the GUI
  thread as :attr:`TaskThread.progressed`; ``cancelled()`` returns True once
  :meth:`TaskThread.cancel` was called. The result (or the exception) arrives as
  :attr:`TaskThread.succeeded` / :attr:`TaskThread.failed`.
- :class:`TrackingWorker` runs the live tracking loop on its thread (see its docstring).
- :class:`SerialExecutor` runs submitted callables one after another on one
  worker thread (robot commands must not overlap: each waits for its
  acknowledgements) and delivers each outcome to a callback on the GUI thread.

The workers are Python threads (``threading.Thread``, so they end as far as
``threading`` knows: a ``QThread`` running Python code stays listed as a dummy
thread on Python 3.11), and results cross to the GUI thread as Qt signals of
QObjects living there, i.e. queued connections; nothing here touches a widget
from a worker thread.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, Signal, Slot

__all__ = ["SerialExecutor", "TaskThread", "TrackingWorker"]

log = logging.getLogger(__name__)


class TaskThread(QObject):
    """Run ``fn(progress, cancelled)`` once; see the module docstring."""

    progressed = Signal(float, str)
    succeeded = Signal(object)
    failed = Signal(object)  # the exception
    was_cancelled = Signal()
    finished = Signal()

    def __init__(self, fn: Callable[..., Any], name: str = "task", parent: QObject | None = None):
        super().__init__(parent)
        self._fn = fn
        self._cancel = threading.Event()
        self.setObjectName(name)
        self._thread = threading.Thread(target=self._run_and_finish, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def isRunning(self) -> bool:
        return self._thread.is_alive()

    def wait(self, timeout_ms: int = 10000) -> bool:
        """Join the worker thread; True when it ended within ``timeout_ms``."""
        if self._thread.ident is None:
            return True
        self._thread.join(timeout_ms / 1000.0)
        return not self._thread.is_alive()

    def _run_and_finish(self) -> None:
        try:
            self.run()
        finally:
            self.finished.emit()

    def cancel(self) -> None:
        """Ask the task to stop at its next ``cancelled()`` check."""
        self._cancel.set()

    def is_cancel_requested(self) -> bool:
        return self._cancel.is_set()

    def run(self) -> None:  # runs on the worker thread
        def progress(fraction: float, text: str = "") -> None:
            self.progressed.emit(float(fraction), str(text))

        try:
            result = self._fn(progress, self._cancel.is_set)
        except Exception as exc:
            if self._cancel.is_set():
                self.was_cancelled.emit()
            else:
                log.info("task %s failed: %s", self.objectName(), exc)
                self.failed.emit(exc)
            return
        if self._cancel.is_set():
            self.was_cancelled.emit()
        else:
            self.succeeded.emit(result)


class _Relay(QObject):
    """Lives on the GUI thread; receives outcomes emitted from the executor's thread."""

    outcome = Signal(object, object, object)  # callback, result, exception

    def __init__(self, on_delivered: Callable[[], None]) -> None:
        super().__init__()
        self._on_delivered = on_delivered

    @Slot(object, object, object)
    def deliver(self, callback, result, error) -> None:
        try:
            if callback is not None:
                callback(result, error)
        except Exception:
            log.exception("callback of a background job failed")
        finally:
            self._on_delivered()


class SerialExecutor:
    """One worker thread running submitted callables in order.

    ``submit(fn, done)`` queues ``fn()``; when it returns, ``done(result, None)`` runs
    on the GUI thread (``done(None, exc)`` when it raised). :meth:`shutdown` drops
    the jobs not yet started, waits for the running one and stops the thread.
    """

    def __init__(self, name: str = "serial") -> None:
        self._jobs: queue.Queue = queue.Queue()
        self._pending = 0  # submitted jobs whose outcome has not been delivered yet
        self._pending_lock = threading.Lock()
        self._relay = _Relay(self._delivered)
        self._relay.outcome.connect(self._relay.deliver)
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._closed = False
        self._thread.start()

    @property
    def busy(self) -> bool:
        """True until every submitted job ran and its ``done`` callback was delivered."""
        with self._pending_lock:
            return self._pending > 0

    def _delivered(self) -> None:
        with self._pending_lock:
            self._pending = max(0, self._pending - 1)

    def submit(
        self, fn: Callable[[], Any], done: Callable[[Any, Exception | None], None] | None = None
    ) -> None:
        if self._closed:
            raise RuntimeError("executor is shut down")
        with self._pending_lock:
            self._pending += 1
        self._jobs.put((fn, done))

    def _loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, done = job
            try:
                result, error = fn(), None
            except Exception as exc:
                log.info("background job failed: %s", exc)
                result, error = None, exc
            self._relay.outcome.emit(done, result, error)

    def shutdown(self, timeout_s: float = 10.0) -> bool:
        """Stop the thread; True when it ended within ``timeout_s``."""
        if self._closed:
            return True
        self._closed = True
        while True:
            try:
                self._jobs.get_nowait()
            except queue.Empty:
                break
        self._jobs.put(None)
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


class TrackingWorker(QObject):
    """The live tracking loop on its own thread: frames in, tracked updates out (queued).

    ``loop`` is a :class:`navapp.guidance.GuidanceLoop`; the thread waits for its
    newest frame (:meth:`GuidanceLoop.next_frame`), tracks it and reports
    (:meth:`GuidanceLoop.process`), and emits each update; ``on_update(update)``
    runs on the GUI thread (this object lives there, so the connection is queued).
    The GUI thread never runs the tracker.
    """

    updated = Signal(object)  # navapp.guidance.GuidanceUpdate
    failed = Signal(object)  # the exception of one frame (the loop keeps going)

    def __init__(self, loop, on_update=None, on_error=None, name: str = "tracking") -> None:
        super().__init__()
        self.loop = loop
        self._on_update = on_update
        self._on_error = on_error
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.updated.connect(self._deliver)
        self.failed.connect(self._deliver_error)
        self.frames_done = 0

    def start(self) -> None:
        self.loop.attach()
        self._thread.start()

    def isRunning(self) -> bool:
        return self._thread.is_alive()

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop the loop and join the thread (an NPOS in flight ends within its timeout)."""
        self._stop.set()
        self.loop.detach()
        if self._thread.ident is not None:
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:  # the worker thread
        while not self._stop.is_set():
            got = self.loop.next_frame(0.25)
            if got is None or self._stop.is_set():
                continue
            try:
                update = self.loop.process(*got)
            except Exception as exc:
                log.exception("tracking a frame failed")
                self.failed.emit(exc)
                continue
            if update is not None:
                self.updated.emit(update)

    @Slot(object)
    def _deliver(self, update) -> None:
        self.frames_done += 1
        if self._on_update is not None and not self._stop.is_set():
            try:
                self._on_update(update)
            except Exception:
                log.exception("tracking update failed in the GUI")

    @Slot(object)
    def _deliver_error(self, exc) -> None:
        if self._on_error is not None and not self._stop.is_set():
            self._on_error(exc)
