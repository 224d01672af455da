"""The BRP robot protocol: workphases, the transition table, message names and codes.

Pure data and pure functions (no sockets, no threads), shared by the navigation
side (:class:`navapp.robot.link.RobotLink`) and the robot side
(:class:`navapp.robot.virtual_robot.VirtualRobot`), so both read the same rules.
The rules are those of ``shared/specs/brp-robot-protocol.md``:

- A phase request is STRING ``CMD_<id>`` whose text is the phase name; the robot
  answers STRING ``ACK_<id>`` (same text), STATUS ``CURRENT_STATUS`` (code 1 with the
  phase name as the status' error name when it entered the phase, else an error
  code), then STATUS ``<PHASE>`` code 1 once the phase is ready.
- Any phase may go to STOP, to EMERGENCY and to itself. The remaining forbidden
  transitions are :data:`FORBIDDEN_TRANSITIONS`. EMERGENCY may go back only to the
  phase it came from (and, as every phase, to STOP and to itself); like the
  reference robot, going back is allowed even when the phase it came from is
  TARGETING or MOVE_TO_TARGET, which the table otherwise forbids from EMERGENCY.
- TARGETING before a successful calibration is refused with code 13 (not ready).
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

__all__ = [
    "ACK_PREFIX",
    "ALWAYS_ALLOWED",
    "CALIBRATION_STATUS",
    "CLB_PREFIX",
    "CMD_PREFIX",
    "CURRENT_POSITION",
    "CURRENT_STATUS",
    "FORBIDDEN_TRANSITIONS",
    "HAS_REACHED_TARGET",
    "INSERTION_DEPTH",
    "IS_IN_TARGETING_POS",
    "NPOS_PREFIX",
    "REACHABLE_TARGET",
    "TARGET_STATUS",
    "TGT_PREFIX",
    "Code",
    "QueryIdFactory",
    "TransitionVerdict",
    "Workphase",
    "WorkphaseMachine",
    "parse_workphase",
    "query_id_from_device",
    "transition_verdict",
]

CMD_PREFIX = "CMD_"
ACK_PREFIX = "ACK_"
CLB_PREFIX = "CLB_"
TGT_PREFIX = "TGT_"
NPOS_PREFIX = "NPOS_"
CURRENT_STATUS = "CURRENT_STATUS"
CURRENT_POSITION = "CURRENT_POSITION"
IS_IN_TARGETING_POS = "IS_IN_TARGETING_POS"
HAS_REACHED_TARGET = "HAS_REACHED_TARGET"
REACHABLE_TARGET = "REACHABLE_TARGET"
#: STATUS device name of the verdict on a ``TGT_`` target.
TARGET_STATUS = "TARGET"
#: STATUS device name of the verdict on a ``CLB_`` calibration.
CALIBRATION_STATUS = "CALIBRATION"
#: STRING the virtual robot sends beside each CURRENT_POSITION: insertion depth in mm.
#: Not part of the BRP protocol; peers that do not know it answer nothing to it
#: (it goes robot to navigation only).
INSERTION_DEPTH = "INSERTION_DEPTH"

#: OpenIGTLink device names are at most 20 bytes.
MAX_DEVICE_NAME = 20


class Code(enum.IntEnum):
    """STATUS codes the protocol uses (OpenIGTLink STATUS code values)."""

    UNKNOWN = 0
    OK = 1
    ACCESS_DENIED = 5
    CONFIG_ERROR = 10
    NOT_READY = 13
    MANUAL_MODE = 14
    HARDWARE_FAILURE = 18


class Workphase(enum.StrEnum):
    """Robot workphases; the value is the name on the wire (ASCII)."""

    UNDEFINED = "UNDEFINED"
    START_UP = "START_UP"
    PLANNING = "PLANNING"
    CALIBRATION = "CALIBRATION"
    TARGETING = "TARGETING"
    MOVE_TO_TARGET = "MOVE_TO_TARGET"
    MANUAL = "MANUAL"
    STOP = "STOP"
    EMERGENCY = "EMERGENCY"


#: Phases a request may name (UNDEFINED is only the state before the first one).
REQUESTABLE = tuple(p for p in Workphase if p is not Workphase.UNDEFINED)

#: Any phase may go to these (and to itself).
ALWAYS_ALLOWED = frozenset({Workphase.STOP, Workphase.EMERGENCY})

_W = Workphase
#: The spec's table: from a phase, the phases it may not go to.
FORBIDDEN_TRANSITIONS: Mapping[Workphase, frozenset[Workphase]] = {
    _W.START_UP: frozenset({_W.PLANNING, _W.TARGETING, _W.MOVE_TO_TARGET}),
    _W.CALIBRATION: frozenset({_W.TARGETING, _W.MOVE_TO_TARGET}),
    _W.PLANNING: frozenset({_W.MOVE_TO_TARGET}),
    _W.MANUAL: frozenset({_W.CALIBRATION, _W.PLANNING, _W.TARGETING, _W.MOVE_TO_TARGET}),
    _W.STOP: frozenset({_W.TARGETING, _W.MOVE_TO_TARGET}),
    _W.EMERGENCY: frozenset({_W.TARGETING, _W.MOVE_TO_TARGET}),
    _W.TARGETING: frozenset(),
    _W.MOVE_TO_TARGET: frozenset(),
    # Before the first request the robot has not started: only START_UP (and the
    # always-allowed STOP / EMERGENCY) make sense.
    _W.UNDEFINED: frozenset(
        {_W.PLANNING, _W.CALIBRATION, _W.TARGETING, _W.MOVE_TO_TARGET, _W.MANUAL}
    ),
}


def parse_workphase(text: str) -> Workphase | None:
    """The workphase named by ``text`` (exact, surrounding whitespace and NULs ignored), else None."""
    name = text.strip().strip("\x00").strip()
    try:
        return Workphase(name)
    except ValueError:
        return None


@dataclass(frozen=True)
class TransitionVerdict:
    """The robot's decision on a phase request.

    Attributes:
        allowed: True when the robot enters ``requested``.
        code: STATUS code for ``CURRENT_STATUS`` (``Code.OK`` when allowed).
        current: the phase the robot was in when asked.
        requested: the phase asked for.
        reason: one line for logs and the status string.
    """

    allowed: bool
    code: Code
    current: Workphase
    requested: Workphase
    reason: str


def transition_verdict(
    current: Workphase,
    requested: Workphase,
    *,
    came_from: Workphase | None = None,
    calibrated: bool = False,
) -> TransitionVerdict:
    """Decide a phase request by the spec's rules (pure function).

    Args:
        current: the robot's phase.
        requested: the phase asked for (UNDEFINED is never allowed).
        came_from: when ``current`` is EMERGENCY, the phase it was entered from.
        calibrated: whether a rigid calibration has been received.
    """

    def verdict(allowed: bool, code: Code, reason: str) -> TransitionVerdict:
        return TransitionVerdict(allowed, code, current, requested, reason)

    if requested is Workphase.UNDEFINED:
        return verdict(False, Code.ACCESS_DENIED, "UNDEFINED cannot be requested")
    if requested == current or requested in ALWAYS_ALLOWED:
        allowed = True
    elif current is Workphase.EMERGENCY:
        allowed = came_from is not None and requested == came_from
    else:
        allowed = requested not in FORBIDDEN_TRANSITIONS[current]
    if not allowed:
        if current is Workphase.EMERGENCY:
            back = came_from.value if came_from is not None else "nothing"
            reason = f"EMERGENCY may go back only to {back} (or STOP), not {requested.value}"
        else:
            reason = f"transition {current.value} -> {requested.value} is forbidden"
        return verdict(False, Code.ACCESS_DENIED, reason)
    if requested is Workphase.TARGETING and not calibrated:
        return verdict(False, Code.NOT_READY, "TARGETING needs a calibration first")
    return verdict(True, Code.OK, f"{current.value} -> {requested.value}")


class WorkphaseMachine:
    """The robot side's phase state: current phase, where EMERGENCY came from, calibration.

    Not thread-safe by itself; the virtual robot guards it with its lock.
    """

    def __init__(self) -> None:
        self.current = Workphase.UNDEFINED
        self.came_from: Workphase | None = None
        self.calibrated = False

    def request(self, requested: Workphase) -> TransitionVerdict:
        """Apply a phase request: enter the phase when allowed, else stay. Returns the verdict."""
        v = transition_verdict(
            self.current, requested, came_from=self.came_from, calibrated=self.calibrated
        )
        if v.allowed:
            if requested is Workphase.EMERGENCY and self.current is not Workphase.EMERGENCY:
                self.came_from = self.current
            elif requested is not Workphase.EMERGENCY:
                self.came_from = None
            self.current = requested
        return v


def query_id_from_device(device_name: str, prefix: str) -> str | None:
    """The ``<id>`` of a device name ``<prefix><id>``, or None when it does not start with prefix."""
    if device_name.startswith(prefix) and len(device_name) > len(prefix):
        return device_name[len(prefix) :]
    return None


class QueryIdFactory:
    """Query ids unique in a session: the time of day as ``HHMMSSffffff`` (UTC).

    ``clock`` returns seconds since the epoch (default :func:`time.time`); tests
    inject a fixed one. When the clock has not advanced (or went back) since the
    previous id, the next id is the previous one plus one microsecond, so ids
    never repeat and stay 12 characters (``NPOS_<id>`` fits OpenIGTLink's 20 bytes).
    """

    def __init__(self, clock: Callable[[], float] | None = None) -> None:
        self._clock = clock or time.time
        self._lock = threading.Lock()
        self._last_us = -1

    def __call__(self) -> str:
        with self._lock:
            now_us = round((self._clock() % 86400.0) * 1e6)
            us = max(now_us, self._last_us + 1)
            self._last_us = us
        seconds, micro = divmod(us, 1_000_000)
        hours, rest = divmod(seconds, 3600)
        minutes, secs = divmod(rest, 60)
        return f"{hours:02d}{minutes:02d}{secs:02d}{micro:06d}"
