"""The one observable state of a procedure, with plain callbacks (no Qt).

A :class:`Session` holds what the navigation window shows: the loaded volume, the
target and entry points (the plan is derived from them, never stored twice), the
slice point, the state of the robot and scanner links, the robot's workphase,
position and verdict, the calibration, the command log and the tracking results.

Widgets observe it (:meth:`Session.subscribe`) and change it through its setters.
Setting a field to the value it already has does nothing; a change notifies every
subscriber of that field once. A subscriber that changes the session from inside
its callback does not re-enter the others: the nested change is queued and
delivered after the current round (the re-entrancy guard), so a slider that
writes the value it was just given cannot start a loop.

The session is not thread-safe by design: it lives on one thread (the GUI thread
in the app); workers hand their results to that thread (queued signals) and the
thread calls the setters. All positions are LPS millimetres.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from navapp.errors import InputError
from navapp.geometry import lps_to_ras
from navapp.planning import Plan, PlanWarning, RobotVerdict, check_plan

__all__ = [
    "FIELDS",
    "LinkState",
    "LinkStatus",
    "LogEntry",
    "Session",
    "volume_box_ras",
    "volume_grid",
]

log = logging.getLogger(__name__)

#: Names of the observable fields, in the order a full refresh delivers them.
FIELDS = (
    "volume",
    "target_lps",
    "entry_lps",
    "slice_point_lps",
    "robot_link",
    "scanner_link",
    "robot_phase",
    "robot_position_lps",
    "insertion_depth_mm",
    "robot_verdict",
    "calibration_lps",
    "log",
    "tracking",
)

#: How many log entries and tracking results the session keeps.
LOG_LIMIT = 2000
TRACKING_LIMIT = 500


class LinkState(StrEnum):
    """State of an OpenIGTLink connection as the user sees it."""

    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    CONNECTED = "connected"
    STALE = "stale"
    ERROR = "error"


@dataclass(frozen=True)
class LinkStatus:
    """A link's state, where it points to and the last message about it."""

    state: LinkState = LinkState.DISCONNECTED
    host: str = "127.0.0.1"
    port: int = 0
    message: str = ""

    @property
    def label(self) -> str:
        """Short text for a status bar, e.g. ``connected 127.0.0.1:18936``."""
        where = f" {self.host}:{self.port}" if self.port else ""
        extra = f" ({self.message})" if self.message else ""
        return f"{self.state.value}{where}{extra}"


@dataclass(frozen=True)
class LogEntry:
    """One line of the robot/scanner command log.

    Attributes:
        time_s: wall-clock time (``time.time()``), seconds.
        source: ``"robot"``, ``"scanner"`` or ``"app"``.
        kind: ``"sent"``, ``"received"``, ``"ack"``, ``"refused"``, ``"timeout"`` or ``"info"``.
        text: what happened, for a person.
        code: the STATUS code when there is one.
    """

    time_s: float
    source: str
    kind: str
    text: str
    code: int | None = None

    @property
    def clock(self) -> str:
        """``HH:MM:SS.mmm`` local time."""
        t = time.localtime(self.time_s)
        return time.strftime("%H:%M:%S", t) + f".{int((self.time_s % 1) * 1000):03d}"


def _point_or_none(value, name: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be 3 finite numbers (LPS mm), got {value!r}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def _matrix_or_none(value, name: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be a finite 4x4 matrix, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def _same(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None:
        return False
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    try:
        return bool(a == b)
    except Exception:  # objects whose == is ambiguous count as different
        return False


Callback = Callable[[str, Any], None]


def volume_grid(volume) -> tuple[np.ndarray, tuple[int, int, int]] | None:
    """The (ijk_to_lps 4x4, voxel counts along i, j, k) of a :class:`navapp.imaging.Volume`.

    None when there is no volume.
    """
    if volume is None:
        return None
    return np.asarray(volume.ijk_to_lps, dtype=np.float64), tuple(int(s) for s in volume.size_ijk)


def volume_box_ras(volume) -> tuple[np.ndarray, np.ndarray] | None:
    """The (low, high) RAS mm corners, each (3,), of the axis-aligned box around the centres
    of a :class:`navapp.imaging.Volume`'s corner voxels (its ``bounds_lps``), e.g. the range
    of each slice slider. None when there is no volume.
    """
    if volume is None:
        return None
    corners = lps_to_ras(np.asarray(volume.bounds_lps, dtype=np.float64))
    return corners.min(axis=0), corners.max(axis=0)


class Session:
    """The state of one procedure; see the module docstring for the rules."""

    def __init__(self) -> None:
        self._values: dict[str, Any] = {
            "volume": None,
            "target_lps": None,
            "entry_lps": None,
            "slice_point_lps": None,
            "robot_link": LinkStatus(),
            "scanner_link": LinkStatus(),
            "robot_phase": "UNDEFINED",
            "robot_position_lps": None,
            "insertion_depth_mm": None,
            "robot_verdict": None,
            "calibration_lps": None,
            "log": (),
            "tracking": (),
        }
        self.volume_name: str = ""
        self._subscribers: list[tuple[frozenset[str] | None, Callback]] = []
        self._pending: deque[tuple[str, Any]] = deque()
        self._notifying = False
        self._log: deque[LogEntry] = deque(maxlen=LOG_LIMIT)
        self._tracking: deque[Any] = deque(maxlen=TRACKING_LIMIT)

    # ----------------------------------------------------------- observing
    def subscribe(
        self, callback: Callback, fields: Iterable[str] | None = None
    ) -> Callable[[], None]:
        """Call ``callback(field, value)`` after each change of ``fields`` (default all).

        Returns a function that unsubscribes.
        """
        wanted = None if fields is None else frozenset(fields)
        if wanted is not None and not wanted <= set(FIELDS):
            raise InputError(f"unknown session fields: {sorted(wanted - set(FIELDS))}")
        entry = (wanted, callback)
        self._subscribers.append(entry)

        def unsubscribe() -> None:
            if entry in self._subscribers:
                self._subscribers.remove(entry)

        return unsubscribe

    def get(self, name: str) -> Any:
        """Current value of a field."""
        if name not in self._values:
            raise InputError(f"unknown session field {name!r}")
        return self._values[name]

    def _set(self, name: str, value: Any) -> bool:
        if _same(self._values[name], value):
            return False
        self._values[name] = value
        self._pending.append((name, value))
        if not self._notifying:
            self._drain()
        return True

    def _drain(self) -> None:
        self._notifying = True
        try:
            while self._pending:
                name, value = self._pending.popleft()
                for wanted, callback in list(self._subscribers):
                    if wanted is not None and name not in wanted:
                        continue
                    try:
                        callback(name, value)
                    except Exception:
                        log.exception("session subscriber %r failed on %s", callback, name)
        finally:
            self._notifying = False

    # ------------------------------------------------------------ volume
    @property
    def volume(self) -> Any:
        return self._values["volume"]

    def set_volume(self, volume, name: str = "") -> None:
        """Load a volume (None unloads it); the slice point moves to its centre."""
        self.volume_name = name if volume is not None else ""
        changed = self._set("volume", volume)
        if changed and volume is not None:
            grid = volume_grid(volume)
            if grid is not None:
                affine, shape = grid
                centre = affine @ np.array([(s - 1) / 2.0 for s in shape] + [1.0])
                self.set_slice_point(centre[:3])
        elif changed:
            self.set_slice_point(None)

    # -------------------------------------------------------------- plan
    @property
    def target_lps(self) -> np.ndarray | None:
        return self._values["target_lps"]

    @property
    def entry_lps(self) -> np.ndarray | None:
        return self._values["entry_lps"]

    def set_target(self, point_lps) -> None:
        """Place (or with None remove) the target; a changed plan forgets the robot's verdict."""
        if self._set("target_lps", _point_or_none(point_lps, "target")):
            self.set_robot_verdict(None)

    def set_entry(self, point_lps) -> None:
        """Place (or with None remove) the entry point."""
        if self._set("entry_lps", _point_or_none(point_lps, "entry")):
            self.set_robot_verdict(None)

    def set_plan(self, plan: Plan | None) -> None:
        """Replace both points (e.g. a loaded plan); None clears them."""
        self.set_target(None if plan is None else plan.target_lps)
        self.set_entry(None if plan is None else plan.entry_lps)

    @property
    def plan(self) -> Plan | None:
        """The plan when both points are placed, else None (derived, never stored)."""
        target, entry = self.target_lps, self.entry_lps
        if target is None or entry is None:
            return None
        return Plan(target, entry)

    def plan_warnings(self) -> tuple[PlanWarning, ...]:
        """Warnings for the current plan (volume bounds, distance, robot verdict)."""
        plan = self.plan
        if plan is None:
            return ()
        grid = volume_grid(self.volume)
        affine, shape = grid if grid is not None else (None, None)
        return check_plan(plan, ijk_to_lps=affine, shape_ijk=shape, verdict=self.robot_verdict)

    # ------------------------------------------------------------- slices
    @property
    def slice_point_lps(self) -> np.ndarray | None:
        return self._values["slice_point_lps"]

    def set_slice_point(self, point_lps) -> None:
        """The point the three slices go through (LPS mm), or None."""
        self._set("slice_point_lps", _point_or_none(point_lps, "slice point"))

    # -------------------------------------------------------------- links
    @property
    def robot_link(self) -> LinkStatus:
        return self._values["robot_link"]

    @property
    def scanner_link(self) -> LinkStatus:
        return self._values["scanner_link"]

    def set_robot_link(self, status: LinkStatus) -> None:
        self._set("robot_link", status)
        if status.state is LinkState.DISCONNECTED:
            self.set_robot_phase("UNDEFINED")

    def set_scanner_link(self, status: LinkStatus) -> None:
        self._set("scanner_link", status)

    # -------------------------------------------------------------- robot
    @property
    def robot_phase(self) -> str:
        return self._values["robot_phase"]

    def set_robot_phase(self, phase: str) -> None:
        self._set("robot_phase", str(phase))

    @property
    def robot_position_lps(self) -> np.ndarray | None:
        return self._values["robot_position_lps"]

    def set_robot_position(self, pose_lps) -> None:
        """Last ``CURRENT_POSITION`` (4x4 LPS) or None."""
        self._set("robot_position_lps", _matrix_or_none(pose_lps, "robot position"))

    @property
    def insertion_depth_mm(self) -> float | None:
        return self._values["insertion_depth_mm"]

    def set_insertion_depth(self, depth_mm: float | None) -> None:
        """The robot's reported insertion depth (mm, needle length out of the guide) or None."""
        self._set("insertion_depth_mm", None if depth_mm is None else float(depth_mm))

    def distance_to_target_mm(self) -> float | None:
        """Distance from the robot's current position to the target, mm, when both are known."""
        pose, target = self.robot_position_lps, self.target_lps
        if pose is None or target is None:
            return None
        return float(np.linalg.norm(pose[:3, 3] - target))

    @property
    def robot_verdict(self) -> RobotVerdict | None:
        return self._values["robot_verdict"]

    def set_robot_verdict(self, verdict: RobotVerdict | None) -> None:
        self._set("robot_verdict", verdict)

    @property
    def calibration_lps(self) -> np.ndarray | None:
        return self._values["calibration_lps"]

    def set_calibration(self, matrix_lps) -> None:
        """Robot-to-patient registration (4x4 LPS) as sent with ``CLB_``, or None."""
        self._set("calibration_lps", _matrix_or_none(matrix_lps, "calibration"))

    # ---------------------------------------------------------------- log
    @property
    def log(self) -> tuple[LogEntry, ...]:
        return self._values["log"]

    def add_log(
        self,
        source: str,
        kind: str,
        text: str,
        code: int | None = None,
        time_s: float | None = None,
    ) -> LogEntry:
        """Append a log line (at ``time_s``, default now) and notify ``log`` subscribers."""
        entry = LogEntry(time.time() if time_s is None else float(time_s), source, kind, text, code)
        self._log.append(entry)
        self._set("log", tuple(self._log))
        return entry

    # ----------------------------------------------------------- tracking
    @property
    def tracking(self) -> tuple[Any, ...]:
        return self._values["tracking"]

    def add_tracking_result(self, result) -> None:
        """Append a tracking result (the tracker's frozen result type, or a live
        :class:`navapp.guidance.GuidanceUpdate`: both have ``status``, ``tip_lps``,
        ``direction_lps`` and ``time_ms``)."""
        self._tracking.append(result)
        self._set("tracking", tuple(self._tracking))

    def clear_tracking(self) -> None:
        self._tracking.clear()
        self._set("tracking", ())
