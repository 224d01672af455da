"""The navigation side of the BRP robot protocol: :class:`RobotLink`.

``RobotLink`` connects to a robot controller (an OpenIGTLink server, default port
18936) and offers one method per protocol request. Every method sends, waits
for the acknowledgements the protocol promises (each with a timeout) and returns
a frozen :class:`CommandOutcome`: accepted, refused (with the robot's STATUS
code) or timed out. Every outcome is also logged and handed to log listeners.

Safety: the link never sends a request on its own, except the position poll
(STRING ``CURRENT_POSITION``, which never moves anything) once
:meth:`RobotLink.start_polling` has been called. Motion happens only through the
explicit :meth:`RobotLink.move_to_target` and :meth:`RobotLink.manual` calls,
which a user action must make. :meth:`RobotLink.emergency` never waits for
another request to finish.

Coordinates: matrices in and out are LPS 4x4 numpy arrays; the codec converts
to RAS on the wire.

Listeners are plain callables (no Qt), called on the link's threads:
phase (:class:`Workphase`), position (:class:`RobotPosition`), log
(:class:`LinkLogEntry`) and link state (``navapp.igtl.connection.LinkState``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navapp.igtl.connection import IgtlClient, LinkState, ListenerList, NotConnectedError
from navapp.igtl.link import ClientLink, seconds_left
from navapp.igtl.messages import StatusMessage, StringMessage, TransformMessage
from navapp.robot.protocol import (
    ACK_PREFIX,
    CALIBRATION_STATUS,
    CLB_PREFIX,
    CMD_PREFIX,
    CURRENT_POSITION,
    CURRENT_STATUS,
    HAS_REACHED_TARGET,
    INSERTION_DEPTH,
    IS_IN_TARGETING_POS,
    NPOS_PREFIX,
    REACHABLE_TARGET,
    TARGET_STATUS,
    TGT_PREFIX,
    Code,
    QueryIdFactory,
    Workphase,
)

__all__ = [
    "DEFAULT_PORT",
    "CommandOutcome",
    "LinkLogEntry",
    "Outcome",
    "RobotLink",
    "RobotPosition",
]

log = logging.getLogger(__name__)

DEFAULT_PORT = 18936

#: Devices the link reads through its listener only; their queues are emptied as they come.
_STREAMED = frozenset({CURRENT_POSITION, IS_IN_TARGETING_POS, HAS_REACHED_TARGET, INSERTION_DEPTH})


class Outcome:
    """Values of :attr:`CommandOutcome.status`."""

    ACCEPTED = "accepted"
    REFUSED = "refused"
    TIMED_OUT = "timed out"
    NOT_CONNECTED = "not connected"


@dataclass(frozen=True)
class CommandOutcome:
    """What became of one request.

    Attributes:
        command: what was asked, e.g. ``"TARGETING"``, ``"CLB"``, ``"TGT"``, ``"NPOS"``,
            ``"CURRENT_POSITION"``.
        query_id: the ``<id>`` of the request ("" for polls).
        status: one of :class:`Outcome` (accepted, refused, timed out, not connected).
        code: the STATUS code that decided it (None on timeout / not connected).
        message: one line for a person (the robot's status string, what timed out...).
        phase: the robot's phase after the request when known (CURRENT_STATUS).
        pose_lps: 4x4 pose the answer carried (REACHABLE_TARGET, CURRENT_POSITION), or None.
        elapsed_s: seconds from sending to the deciding answer (or to the timeout).
        waited_for: the device names the request waited for, in order.
    """

    command: str
    query_id: str
    status: str
    code: int | None = None
    message: str = ""
    phase: Workphase | None = None
    pose_lps: np.ndarray | None = field(default=None, repr=False)
    elapsed_s: float = 0.0
    waited_for: tuple[str, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.status == Outcome.ACCEPTED

    @property
    def refused(self) -> bool:
        return self.status == Outcome.REFUSED

    @property
    def timed_out(self) -> bool:
        return self.status == Outcome.TIMED_OUT

    def describe(self) -> str:
        code = "" if self.code is None else f" (code {self.code})"
        extra = f": {self.message}" if self.message else ""
        return f"{self.command} {self.status}{code}{extra}"


@dataclass(frozen=True)
class RobotPosition:
    """The robot's last reported position.

    Attributes:
        pose_lps: 4x4 needle tip pose (translation = tip, z axis = needle direction), LPS.
        in_targeting_position: IS_IN_TARGETING_POS, None until reported.
        reached_target: HAS_REACHED_TARGET, None until reported.
        insertion_depth_mm: INSERTION_DEPTH when the robot reports it, else None.
        time_s: when it arrived (the link's clock).
    """

    pose_lps: np.ndarray = field(repr=False)
    in_targeting_position: bool | None
    reached_target: bool | None
    insertion_depth_mm: float | None
    time_s: float

    @property
    def tip_lps(self) -> np.ndarray:
        return self.pose_lps[:3, 3]

    @property
    def direction_lps(self) -> np.ndarray:
        return self.pose_lps[:3, 2]


@dataclass(frozen=True)
class LinkLogEntry:
    """One line of the command log.

    Attributes:
        time_s: wall-clock seconds (``time.time()`` unless a clock was injected).
        kind: ``"sent"``, ``"ack"``, ``"refused"``, ``"timeout"``, ``"received"`` or ``"info"``.
        text: what happened.
        code: STATUS code when there is one.
    """

    time_s: float
    kind: str
    text: str
    code: int | None = None


_KIND_OF_OUTCOME = {
    Outcome.ACCEPTED: "ack",
    Outcome.REFUSED: "refused",
    Outcome.TIMED_OUT: "timeout",
    Outcome.NOT_CONNECTED: "refused",
}


class RobotLink(ClientLink):
    """Navigation-side BRP link to a robot controller.

    Args:
        host, port: the robot controller.
        timeout_s: default wait for each acknowledgement.
        poll_rate_hz: CURRENT_POSITION poll rate once :meth:`start_polling` is called.
        clock: monotonic seconds (elapsed times, position times).
        wall_clock: epoch seconds (log times, default query ids).
        query_ids: callable returning a fresh query id (default :class:`QueryIdFactory`).
        client: an :class:`IgtlClient` to use instead of making one (not yet connected).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        timeout_s: float = 2.0,
        poll_rate_hz: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        query_ids: Callable[[], str] | None = None,
        client: IgtlClient | None = None,
        stale_after_s: float | None = 2.0,
    ) -> None:
        if not poll_rate_hz > 0:
            raise ValueError(f"poll rate must be positive, got {poll_rate_hz}")
        self.timeout_s = float(timeout_s)
        self.poll_rate_hz = float(poll_rate_hz)
        self._clock = clock
        self._wall = wall_clock
        self._ids = query_ids or QueryIdFactory(wall_clock)
        self._client = client or IgtlClient(
            host, port, stale_after_s=stale_after_s, name=f"robot {host}:{port}"
        )
        self._request_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._phase = Workphase.UNDEFINED
        self._position: RobotPosition | None = None
        self._flags: dict[str, bool | float | None] = {
            IS_IN_TARGETING_POS: None,
            HAS_REACHED_TARGET: None,
            INSERTION_DEPTH: None,
        }
        self._position_event = threading.Condition()
        self._position_seq = 0
        self._phase_listeners = ListenerList()
        self._position_listeners = ListenerList()
        self._log_listeners = ListenerList()
        self._poll_thread: threading.Thread | None = None
        self._poll_stop = threading.Event()
        self._emergencies_in_flight = 0
        self._remove_listener = self._client.add_listener(self._on_message)
        self._client.add_state_listener(self._on_link_state)
        self.last_poll: CommandOutcome | None = None

    # ----------------------------------------------------------------- life
    def close(self) -> None:
        """Stop polling and disconnect (joins every thread)."""
        self.stop_polling()
        super().close()

    @property
    def phase(self) -> Workphase:
        """The robot's phase as last reported (UNDEFINED before the first answer and
        whenever the link is down)."""
        return self._phase

    @property
    def position(self) -> RobotPosition | None:
        """The last reported position, or None."""
        return self._position

    # ------------------------------------------------------------ listeners
    def add_phase_listener(self, callback: Callable[[Workphase], None]) -> Callable[[], None]:
        """``callback(phase)`` when the robot reports a new phase; returns a remover."""
        return self._phase_listeners.add(callback)

    def add_position_listener(
        self, callback: Callable[[RobotPosition], None]
    ) -> Callable[[], None]:
        """``callback(position)`` on every CURRENT_POSITION; returns a remover."""
        return self._position_listeners.add(callback)

    def add_log_listener(self, callback: Callable[[LinkLogEntry], None]) -> Callable[[], None]:
        """``callback(entry)`` for every log line; returns a remover."""
        return self._log_listeners.add(callback)

    # ------------------------------------------------------------- requests
    def request_phase(self, phase: Workphase | str, timeout: float | None = None) -> CommandOutcome:
        """Ask for a workphase (not MOVE_TO_TARGET / MANUAL: use their explicit methods).

        Waits for ``ACK_<id>``, ``CURRENT_STATUS`` and then STATUS ``<PHASE>``.
        Refused when CURRENT_STATUS carries an error code.
        """
        wp = Workphase(phase)
        if wp is Workphase.EMERGENCY:
            return self.emergency(timeout)
        if wp in (Workphase.MOVE_TO_TARGET, Workphase.MANUAL):
            raise ValueError(
                f"{wp.value} moves the robot: call move_to_target() or manual() explicitly"
            )
        return self._phase_request(wp, timeout, wait_ready=True)

    def start_up(self, timeout: float | None = None) -> CommandOutcome:
        return self.request_phase(Workphase.START_UP, timeout)

    def planning(self, timeout: float | None = None) -> CommandOutcome:
        return self.request_phase(Workphase.PLANNING, timeout)

    def calibration(self, timeout: float | None = None) -> CommandOutcome:
        return self.request_phase(Workphase.CALIBRATION, timeout)

    def targeting(self, timeout: float | None = None) -> CommandOutcome:
        return self.request_phase(Workphase.TARGETING, timeout)

    def stop(self, timeout: float | None = None) -> CommandOutcome:
        """Workphase STOP: the robot halts."""
        return self.request_phase(Workphase.STOP, timeout)

    def move_to_target(
        self, *, wait_arrival: bool = False, timeout: float | None = None
    ) -> CommandOutcome:
        """MOVE THE ROBOT to the last reachable target (workphase MOVE_TO_TARGET).

        Only a user's explicit action may call this. Returns once the robot
        accepted (ACK + CURRENT_STATUS); the robot then streams CURRENT_POSITION
        and reports STATUS MOVE_TO_TARGET when it arrives: pass ``wait_arrival=True``
        (with a ``timeout`` long enough for the move) or call :meth:`wait_for_arrival`.
        """
        outcome = self._phase_request(Workphase.MOVE_TO_TARGET, timeout, wait_ready=False)
        if wait_arrival and outcome.accepted:
            return self.wait_for_arrival(timeout)
        return outcome

    def wait_for_arrival(self, timeout: float | None = None) -> CommandOutcome:
        """Wait for STATUS MOVE_TO_TARGET (the end of a move); outcome ``MOVE_TO_TARGET arrival``."""
        t0 = self._clock()
        wait = self.timeout_s if timeout is None else timeout
        name = Workphase.MOVE_TO_TARGET.value
        msg = self._client.wait_for(name, wait)
        elapsed = self._clock() - t0
        if msg is None:
            return self._finish(
                CommandOutcome(
                    "MOVE_TO_TARGET arrival",
                    "",
                    Outcome.TIMED_OUT,
                    message=f"no STATUS {name} within {wait:g} s",
                    elapsed_s=elapsed,
                    waited_for=(name,),
                )
            )
        pos = self._position
        return self._finish(
            CommandOutcome(
                "MOVE_TO_TARGET arrival",
                "",
                Outcome.ACCEPTED if msg.ok else Outcome.REFUSED,
                code=int(msg.code),
                message=msg.status_string,
                phase=self._phase,
                pose_lps=None if pos is None else pos.pose_lps,
                elapsed_s=elapsed,
                waited_for=(name,),
            )
        )

    def manual(self, timeout: float | None = None) -> CommandOutcome:
        """Workphase MANUAL (the robot may then be moved by its operator). Explicit user action only."""
        return self._phase_request(Workphase.MANUAL, timeout, wait_ready=True)

    def emergency(self, timeout: float | None = None) -> CommandOutcome:
        """EMERGENCY: sent at once, never waiting for another request in progress.

        Accepted on ``ACK_<id>`` and then CURRENT_STATUS (EMERGENCY) or STATUS EMERGENCY.
        """
        with self._state_lock:
            self._emergencies_in_flight += 1
        try:
            return self._phase_request(Workphase.EMERGENCY, timeout, wait_ready=False, locked=False)
        finally:
            with self._state_lock:
                self._emergencies_in_flight -= 1

    def send_calibration(self, matrix_lps, timeout: float | None = None) -> CommandOutcome:
        """TRANSFORM ``CLB_<id>`` (robot-to-patient registration, LPS 4x4).

        Waits for the echo ``ACK_<id>`` and STATUS CALIBRATION (1 accepted, 10 not rigid).
        """
        return self._transform_request(
            "CLB", CLB_PREFIX, matrix_lps, CALIBRATION_STATUS, timeout, want_pose=False
        )

    def send_target(self, matrix_lps, timeout: float | None = None) -> CommandOutcome:
        """TRANSFORM ``TGT_<id>`` (target position and needle direction as z axis, LPS 4x4).

        Waits for the echo ``ACK_<id>``, STATUS TARGET and, when the code is 1,
        TRANSFORM REACHABLE_TARGET (returned as ``pose_lps``). Code 10 means unreachable.
        """
        return self._transform_request(
            "TGT", TGT_PREFIX, matrix_lps, TARGET_STATUS, timeout, want_pose=True
        )

    def send_needle_pose(self, matrix_lps, timeout: float | None = None) -> CommandOutcome:
        """TRANSFORM ``NPOS_<id>`` (tracked tip and direction, LPS 4x4); waits for STATUS ``ACK_<id>``.

        Accepted when the robot says the target is still reachable (code 1).
        """
        m = _matrix(matrix_lps)
        qid = self._ids()
        ack = ACK_PREFIX + qid
        wait = self.timeout_s if timeout is None else timeout
        with self._request_lock:
            t0 = self._clock()
            if not self._send(TransformMessage(NPOS_PREFIX + qid, m, timestamp=self._wall())):
                return self._not_connected("NPOS", qid)
            msg = self._wait(ack, wait, lambda x: isinstance(x, StatusMessage))
            if msg is None:
                return self._timeout("NPOS", qid, ack, wait, t0, [ack])
            elapsed = self._clock() - t0
        return self._finish(
            CommandOutcome(
                "NPOS",
                qid,
                Outcome.ACCEPTED if msg.ok else Outcome.REFUSED,
                code=int(msg.code),
                message=msg.status_string or msg.error_name,
                phase=self._phase,
                elapsed_s=elapsed,
                waited_for=(ack,),
            )
        )

    def poll_position(self, timeout: float | None = None) -> CommandOutcome:
        """One position poll: STRING CURRENT_POSITION, wait for TRANSFORM CURRENT_POSITION.

        The IS_IN_TARGETING_POS / HAS_REACHED_TARGET answers update :attr:`position`
        as they arrive.
        """
        wait = self.timeout_s if timeout is None else timeout
        with self._position_event:
            seq = self._position_seq
        t0 = self._clock()
        poll = StringMessage(CURRENT_POSITION, CURRENT_POSITION, timestamp=self._wall())
        if not self._send(poll, log_it=False):
            return self._not_connected("CURRENT_POSITION", "", log_it=False)
        with self._position_event:
            got = self._position_event.wait_for(lambda: self._position_seq != seq, wait)
        elapsed = self._clock() - t0
        if not got:
            outcome = CommandOutcome(
                "CURRENT_POSITION",
                "",
                Outcome.TIMED_OUT,
                message=f"no CURRENT_POSITION within {wait:g} s",
                elapsed_s=elapsed,
                waited_for=(CURRENT_POSITION,),
            )
        else:
            pos = self._position
            outcome = CommandOutcome(
                "CURRENT_POSITION",
                "",
                Outcome.ACCEPTED,
                code=int(Code.OK),
                phase=self._phase,
                pose_lps=None if pos is None else pos.pose_lps,
                elapsed_s=elapsed,
                waited_for=(CURRENT_POSITION,),
            )
        self.last_poll = outcome
        return outcome

    # --------------------------------------------------------------- polling
    def start_polling(self, rate_hz: float | None = None) -> None:
        """Poll CURRENT_POSITION at ``rate_hz`` (default :attr:`poll_rate_hz`) on a thread."""
        if rate_hz is not None:
            if not rate_hz > 0:
                raise ValueError(f"poll rate must be positive, got {rate_hz}")
            self.poll_rate_hz = float(rate_hz)
        if self._poll_thread is not None and self._poll_thread.is_alive():
            return
        self._poll_stop.clear()
        self._poll_thread = threading.Thread(
            target=self._poll_loop, name="robot-link-poll", daemon=True
        )
        self._poll_thread.start()
        self._log("info", f"position polling at {self.poll_rate_hz:g} Hz")

    def stop_polling(self) -> None:
        """Stop the poll thread (joins it)."""
        thread = self._poll_thread
        if thread is None:
            return
        self._poll_stop.set()
        thread.join(timeout=5.0)
        self._poll_thread = None
        self._log("info", "position polling stopped")

    @property
    def polling(self) -> bool:
        return self._poll_thread is not None and self._poll_thread.is_alive()

    def _poll_loop(self) -> None:
        timeouts_logged = False
        while not self._poll_stop.is_set():
            start = time.monotonic()
            period = 1.0 / self.poll_rate_hz
            if self._client.is_connected:
                outcome = self.poll_position(timeout=min(self.timeout_s, period * 2))
                if outcome.timed_out and not timeouts_logged:
                    self._log("timeout", outcome.describe())
                    timeouts_logged = True
                elif outcome.accepted:
                    timeouts_logged = False
            self._poll_stop.wait(max(0.0, period - (time.monotonic() - start)))

    # ------------------------------------------------------------ internals
    def _phase_request(
        self,
        phase: Workphase,
        timeout: float | None,
        *,
        wait_ready: bool,
        locked: bool = True,
    ) -> CommandOutcome:
        wait = self.timeout_s if timeout is None else timeout
        qid = self._ids()
        ack = ACK_PREFIX + qid
        lock = self._request_lock if locked else _NoLock()
        with lock:
            if locked and self._emergencies_in_flight == 0:
                # Answers of earlier requests that timed out must not be taken for ours.
                self._client.clear(CURRENT_STATUS)
                self._client.clear(phase.value)
            t0 = self._clock()
            deadline = time.monotonic() + wait
            if not self._send(StringMessage(CMD_PREFIX + qid, phase.value, timestamp=self._wall())):
                return self._not_connected(phase.value, qid)
            waited = [ack]
            msg = self._wait(ack, wait, lambda m: isinstance(m, StringMessage))
            if msg is None:
                return self._timeout(phase.value, qid, ack, wait, t0, waited)
            if msg.text.strip() != phase.value:
                self._log("info", f"{ack} echoed {msg.text!r} for {phase.value}")
            waited.append(CURRENT_STATUS)
            if phase is Workphase.EMERGENCY:
                # CURRENT_STATUS (EMERGENCY) or STATUS EMERGENCY, whichever comes first.
                status = self._client.wait_for_any(
                    lambda m: (
                        isinstance(m, StatusMessage)
                        and (
                            (m.device_name == CURRENT_STATUS and m.error_name == phase.value)
                            or m.device_name == phase.value
                        )
                    ),
                    seconds_left(deadline),
                )
            else:
                status = self._client.wait_for_any(
                    lambda m: (
                        isinstance(m, StatusMessage)
                        and m.device_name == CURRENT_STATUS
                        and not (m.ok and m.error_name == Workphase.EMERGENCY.value)
                    ),
                    seconds_left(deadline),
                )
            if status is None:
                return self._timeout(phase.value, qid, CURRENT_STATUS, wait, t0, waited)
            if not status.ok:
                entered = self._set_phase_from(status.error_name)
                return self._refused(phase.value, qid, status, entered, t0, waited)
            entered = self._set_phase_from(status.error_name or phase.value)
            if wait_ready:
                waited.append(phase.value)
                ready = self._wait(
                    phase.value,
                    seconds_left(deadline),
                    lambda m: isinstance(m, StatusMessage),
                )
                if ready is None:
                    return self._timeout(phase.value, qid, phase.value, wait, t0, waited)
                if not ready.ok:
                    return self._refused(phase.value, qid, ready, entered, t0, waited)
            return self._finish(
                CommandOutcome(
                    phase.value,
                    qid,
                    Outcome.ACCEPTED,
                    code=int(Code.OK),
                    phase=entered,
                    elapsed_s=self._clock() - t0,
                    waited_for=tuple(waited),
                )
            )

    def _transform_request(
        self,
        command: str,
        prefix: str,
        matrix_lps,
        status_name: str,
        timeout: float | None,
        *,
        want_pose: bool,
    ) -> CommandOutcome:
        m = _matrix(matrix_lps)
        wait = self.timeout_s if timeout is None else timeout
        qid = self._ids()
        ack = ACK_PREFIX + qid
        with self._request_lock:
            self._client.clear(status_name)
            if want_pose:
                self._client.clear(REACHABLE_TARGET)
            t0 = self._clock()
            deadline = time.monotonic() + wait
            if not self._send(TransformMessage(prefix + qid, m, timestamp=self._wall())):
                return self._not_connected(command, qid)
            waited = [ack]
            echo = self._wait(ack, wait, lambda x: isinstance(x, TransformMessage))
            if echo is None:
                return self._timeout(command, qid, ack, wait, t0, waited)
            if not np.allclose(echo.matrix_lps, m, atol=1e-3):
                self._log("info", f"{ack} echoed a different matrix")
            waited.append(status_name)
            status = self._wait(
                status_name,
                seconds_left(deadline),
                lambda x: isinstance(x, StatusMessage),
            )
            if status is None:
                return self._timeout(command, qid, status_name, wait, t0, waited)
            pose = None
            if status.ok and want_pose:
                waited.append(REACHABLE_TARGET)
                reach = self._wait(
                    REACHABLE_TARGET,
                    seconds_left(deadline),
                    lambda x: isinstance(x, TransformMessage),
                )
                if reach is None:
                    return self._timeout(command, qid, REACHABLE_TARGET, wait, t0, waited)
                pose = np.array(reach.matrix_lps)
            return self._finish(
                CommandOutcome(
                    command,
                    qid,
                    Outcome.ACCEPTED if status.ok else Outcome.REFUSED,
                    code=int(status.code),
                    message=status.status_string or ("" if status.ok else _code_name(status.code)),
                    phase=self._phase,
                    pose_lps=pose,
                    elapsed_s=self._clock() - t0,
                    waited_for=tuple(waited),
                )
            )

    def _send(self, message, *, log_it: bool = True) -> bool:
        try:
            self._client.send(message)
        except (NotConnectedError, OSError) as exc:
            log.info("robot link: cannot send %s: %s", message.device_name, exc)
            return False
        if log_it:
            self._log("sent", _describe_sent(message))
        return True

    def _not_connected(self, command: str, qid: str, *, log_it: bool = True) -> CommandOutcome:
        outcome = CommandOutcome(command, qid, Outcome.NOT_CONNECTED, message="link is down")
        return self._finish(outcome) if log_it else outcome

    def _timeout(
        self, command: str, qid: str, device: str, wait: float, t0: float, waited: list[str]
    ) -> CommandOutcome:
        """TIMED_OUT: no ``device`` within ``wait`` s of ``t0`` (:attr:`_clock`), after ``waited``."""
        return self._finish(
            CommandOutcome(
                command,
                qid,
                Outcome.TIMED_OUT,
                message=f"no {device} within {wait:g} s",
                phase=self._phase,
                elapsed_s=self._clock() - t0,
                waited_for=tuple(waited),
            )
        )

    def _refused(
        self,
        command: str,
        qid: str,
        status: StatusMessage,
        phase: Workphase,
        t0: float,
        waited: list[str],
    ) -> CommandOutcome:
        """REFUSED with the robot's STATUS code and text (its code's name when it has none)."""
        return self._finish(
            CommandOutcome(
                command,
                qid,
                Outcome.REFUSED,
                code=int(status.code),
                message=status.status_string or _code_name(status.code),
                phase=phase,
                elapsed_s=self._clock() - t0,
                waited_for=tuple(waited),
            )
        )

    def _finish(self, outcome: CommandOutcome) -> CommandOutcome:
        level = logging.INFO if outcome.accepted else logging.WARNING
        log.log(
            level,
            "robot: %s [%s] %.1f ms",
            outcome.describe(),
            outcome.query_id,
            outcome.elapsed_s * 1e3,
        )
        self._log(_KIND_OF_OUTCOME[outcome.status], outcome.describe(), outcome.code)
        return outcome

    def _set_phase_from(self, name: str) -> Workphase:
        try:
            phase = Workphase(name.strip())
        except ValueError:
            return self._phase
        self._set_phase(phase)
        return phase

    def _set_phase(self, phase: Workphase) -> None:
        with self._state_lock:
            changed = phase is not self._phase
            self._phase = phase
            listeners = list(self._phase_listeners)
        if changed:
            for cb in listeners:
                _call(cb, phase)

    def _log(self, kind: str, text: str, code: int | None = None) -> None:
        entry = LinkLogEntry(self._wall(), kind, text, code)
        with self._state_lock:
            listeners = list(self._log_listeners)
        for cb in listeners:
            _call(cb, entry)

    # ------------------------------------------------------------ listener
    def _on_message(self, message, peer: str) -> None:
        """Reader thread: positions, flags and phase reports (queues of streamed devices emptied)."""
        name = message.device_name
        if name in _STREAMED:
            self._client.clear(name)
            if name == CURRENT_POSITION and isinstance(message, TransformMessage):
                self._update_position(np.array(message.matrix_lps))
            elif isinstance(message, StringMessage):
                with self._state_lock:
                    if name == INSERTION_DEPTH:
                        try:
                            self._flags[name] = float(message.text)
                        except ValueError:
                            return
                    else:
                        self._flags[name] = message.text.strip() == "1"
                    pos = self._position
                    if pos is not None:
                        self._position = _with_flags(pos, self._flags)
            return
        if isinstance(message, StatusMessage):
            if name == CURRENT_STATUS and message.ok:
                self._set_phase_from(message.error_name)
            elif name in Workphase.__members__ and message.ok and name != self._phase.value:
                # STATUS <PHASE> OK: e.g. the end of a move, or a phase another client set.
                self._set_phase_from(name)
            if name == Workphase.MOVE_TO_TARGET.value and message.ok:
                self._log("received", "MOVE_TO_TARGET: arrived", int(message.code))

    def _on_link_state(self, state: LinkState) -> None:
        # A robot we are not connected to is in no phase we know of.
        if state is LinkState.DISCONNECTED:
            self._set_phase(Workphase.UNDEFINED)

    def _update_position(self, pose: np.ndarray) -> None:
        with self._state_lock:
            pos = RobotPosition(
                pose_lps=pose,
                in_targeting_position=self._flags[IS_IN_TARGETING_POS],
                reached_target=self._flags[HAS_REACHED_TARGET],
                insertion_depth_mm=self._flags[INSERTION_DEPTH],
                time_s=self._clock(),
            )
            self._position = pos
            listeners = list(self._position_listeners)
        with self._position_event:
            self._position_seq += 1
            self._position_event.notify_all()
        for cb in listeners:
            _call(cb, pos)


class _NoLock:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _with_flags(pos: RobotPosition, flags: dict) -> RobotPosition:
    return RobotPosition(
        pose_lps=pos.pose_lps,
        in_targeting_position=flags[IS_IN_TARGETING_POS],
        reached_target=flags[HAS_REACHED_TARGET],
        insertion_depth_mm=flags[INSERTION_DEPTH],
        time_s=pos.time_s,
    )


def _matrix(matrix_lps) -> np.ndarray:
    m = np.asarray(matrix_lps, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        from navapp.errors import InputError

        raise InputError(f"a robot transform must be a finite 4x4 matrix, got shape {m.shape}")
    return m


def _code_name(code) -> str:
    try:
        return Code(int(code)).name.lower().replace("_", " ")
    except ValueError:
        return f"code {int(code)}"


def _describe_sent(message) -> str:
    if isinstance(message, StringMessage):
        return f"STRING {message.device_name} {message.text!r}"
    return f"{type(message).__name__.removesuffix('Message').upper()} {message.device_name}"


def _call(cb, arg) -> None:
    try:
        cb(arg)
    except Exception:
        log.exception("robot link listener failed")
