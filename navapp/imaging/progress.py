"""Progress reporting and cancellation for loaders.

Loaders take two optional plain callables:

- ``progress(fraction: float, message: str)``: called with non-decreasing fractions
  in [0, 1] (the last call of a successful load is exactly 1.0), from the loading
  thread; a GUI marshals it to its own thread.
- ``cancel() -> bool``: polled between files / steps; when it returns True the loader
  raises :class:`~navapp.imaging.errors.LoadCancelled`.
"""

from __future__ import annotations

from collections.abc import Callable

from navapp.imaging.errors import LoadCancelled

__all__ = ["CancelCallback", "ProgressCallback", "ProgressReporter"]

ProgressCallback = Callable[[float, str], object]
CancelCallback = Callable[[], bool]


class ProgressReporter:
    """Maps a sub-task's 0..1 onto a slice [start, end] of the caller's progress bar.

    Fractions are clamped, made non-decreasing and throttled to steps of at least
    ``min_step`` (the end of a range and a new message always pass).
    """

    def __init__(
        self,
        progress: ProgressCallback | None = None,
        cancel: CancelCallback | None = None,
        start: float = 0.0,
        end: float = 1.0,
        *,
        min_step: float = 0.01,
        _shared: list | None = None,
    ) -> None:
        self._progress = progress
        self._cancel = cancel
        self._start = float(start)
        self._end = float(end)
        self._min_step = min_step
        # [last fraction sent, last message sent], shared with sub-reporters.
        self._last = _shared if _shared is not None else [-1.0, None]

    def sub(self, start: float, end: float) -> ProgressReporter:
        """A reporter for the part [start, end] (fractions of this reporter's range)."""
        span = self._end - self._start
        return ProgressReporter(
            self._progress,
            self._cancel,
            self._start + span * start,
            self._start + span * end,
            min_step=self._min_step,
            _shared=self._last,
        )

    def check_cancel(self) -> None:
        """Raise :class:`LoadCancelled` when the cancel callable says so."""
        if self._cancel is not None and self._cancel():
            raise LoadCancelled("loading cancelled by the user")

    def report(self, fraction: float, message: str) -> None:
        """Report ``fraction`` (0..1 of this reporter's range) and poll cancellation."""
        self.check_cancel()
        if self._progress is None:
            return
        f = min(max(float(fraction), 0.0), 1.0)
        value = self._start + (self._end - self._start) * f
        last_value, last_message = self._last
        value = max(value, last_value, 0.0)
        if (
            value - last_value >= self._min_step
            or message != last_message
            or (f >= 1.0 and value > last_value)
            or (value >= 1.0 and last_value < 1.0)
        ):
            self._last[0] = value
            self._last[1] = message
            self._progress(min(value, 1.0), message)
