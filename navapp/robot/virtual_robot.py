"""A virtual needle-guide robot that speaks the robot side of the BRP protocol.

:class:`VirtualRobot` listens on OpenIGTLink (default 127.0.0.1, port 0 =
ephemeral; the CLI uses 18936) and behaves as ``shared/specs/brp-robot-protocol.md``
says a robot controller does:

- workphase requests (STRING ``CMD_<id>``) answered with ``ACK_<id>``,
  ``CURRENT_STATUS`` and ``<PHASE>``, judged by :mod:`navapp.robot.protocol`;
- calibration ``CLB_<id>`` (echo, then STATUS ``CALIBRATION`` 1 or 10), targets
  ``TGT_<id>`` (echo, then STATUS ``TARGET`` 1 with ``REACHABLE_TARGET``, or 10),
  needle feedback ``NPOS_<id>`` (STATUS ``ACK_<id>``: 1 still reachable, 10 not,
  13 without a target), position polls (``CURRENT_POSITION``, ``IS_IN_TARGETING_POS``,
  ``HAS_REACHED_TARGET``), unknown strings (STATUS ``ACK_<name>`` code 0);
- motion only in MOVE_TO_TARGET (to the last reachable target) or MANUAL (library
  calls), at the kinematic model's speeds, on a motion thread that streams
  ``CURRENT_POSITION`` at ``stream_rate_hz``; STOP halts, EMERGENCY halts at once
  (from the socket reader, before the command is even queued) and disables the motors;
- simulated needle insertion, library-only (the protocol has no insertion command):
  :meth:`VirtualRobot.insert` in MOVE_TO_TARGET (aligned) or MANUAL advances the
  needle and reports the depth over time as the tip of ``CURRENT_POSITION`` and a
  STRING ``INSERTION_DEPTH`` (mm, an extension other peers can ignore).

Coordinates: messages are LPS (the codec does RAS on the wire). The robot frame
is ``inverse(calibration) @ patient``: the calibration's columns are the robot's
axes in patient LPS. Before any calibration the robot reports positions with the
default calibration :data:`DEFAULT_CALIBRATION_LPS` (robot axes = RAS).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navapp.geometry import LPS_RAS_FLIP, is_rigid
from navapp.igtl.connection import IgtlServer, NotConnectedError
from navapp.igtl.messages import StatusMessage, StringMessage, TransformMessage
from navapp.robot.kinematics import (
    JointPath,
    JointState,
    NeedleGuideKinematics,
    Reachability,
    plan_insertion,
    plan_move,
)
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
    MAX_DEVICE_NAME,
    NPOS_PREFIX,
    REACHABLE_TARGET,
    TARGET_STATUS,
    TGT_PREFIX,
    Code,
    Workphase,
    WorkphaseMachine,
    parse_workphase,
    query_id_from_device,
    transition_verdict,
)

__all__ = [
    "DEFAULT_CALIBRATION_LPS",
    "DEFAULT_PORT",
    "MotionResult",
    "NeedleState",
    "RobotSnapshot",
    "VirtualRobot",
]

log = logging.getLogger(__name__)

DEFAULT_PORT = 18936
#: Robot-to-patient transform before any calibration: robot x, y, z = R, A, S.
DEFAULT_CALIBRATION_LPS = LPS_RAS_FLIP.copy()

#: Aligned when within these of the target's joint solution.
ALIGN_TOL_MM = 0.5
ALIGN_TOL_DEG = 0.5
#: Target reached when the tip is within this of it.
REACHED_TOL_MM = 1.0


@dataclass(frozen=True)
class NeedleState:
    """Where the virtual needle is, LPS mm.

    Attributes:
        guide_exit_lps: (3,) where the needle leaves the guide (the skin side).
        direction_lps: (3,) unit insertion direction.
        depth_mm: insertion depth (needle length out of the guide).
        tip_lps: (3,) needle tip (``guide_exit + depth * direction``).
        diameter_mm: needle outer diameter.
    """

    guide_exit_lps: np.ndarray
    direction_lps: np.ndarray
    depth_mm: float
    tip_lps: np.ndarray
    diameter_mm: float = 1.2


@dataclass(frozen=True)
class RobotSnapshot:
    """The virtual robot's state at one instant (thread-safe copy)."""

    phase: Workphase
    joints: JointState
    tip_pose_lps: np.ndarray = field(repr=False)
    moving: bool
    inserting: bool
    motors_enabled: bool
    calibrated: bool
    has_target: bool
    in_targeting_position: bool
    reached_target: bool


@dataclass(frozen=True)
class MotionResult:
    """Whether a library motion request (insert, manual move) was started, and why not."""

    started: bool
    reason: str
    duration_s: float = 0.0


@dataclass
class _Target:
    pose_lps: np.ndarray
    pose_robot: np.ndarray
    reach: Reachability


class VirtualRobot:
    """In-process virtual robot on an OpenIGTLink server (see the module docstring).

    Args:
        host: address to listen on (127.0.0.1 unless you mean otherwise).
        port: TCP port; 0 picks a free one (read :attr:`port` after :meth:`start`).
        kinematics: the robot's model (default :class:`NeedleGuideKinematics`).
        stream_rate_hz: CURRENT_POSITION stream rate while moving.
        needle_diameter_mm: reported in :class:`NeedleState`.
        auto_insert_mm_s: when set, simulate the operator inserting the needle to the
            target depth at this speed once a MOVE_TO_TARGET move has arrived (the
            robot stays in MOVE_TO_TARGET; STOP / EMERGENCY halt it like any motion).
            For stand-alone demos, where nobody can call :meth:`insert`.
        clock: monotonic seconds, for motion timing.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        kinematics: NeedleGuideKinematics | None = None,
        stream_rate_hz: float = 20.0,
        needle_diameter_mm: float = 1.2,
        auto_insert_mm_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.kinematics = kinematics or NeedleGuideKinematics()
        if not stream_rate_hz > 0:
            raise ValueError(f"stream rate must be positive, got {stream_rate_hz}")
        self._period = 1.0 / float(stream_rate_hz)
        self._needle_diameter = float(needle_diameter_mm)
        if auto_insert_mm_s is not None and not auto_insert_mm_s > 0:
            raise ValueError(f"auto-insertion speed must be positive, got {auto_insert_mm_s}")
        self._auto_insert = auto_insert_mm_s
        self._clock = clock
        self._server = IgtlServer(host=host, port=port)
        self._lock = threading.RLock()
        self._machine = WorkphaseMachine()
        self._calibration = DEFAULT_CALIBRATION_LPS.copy()
        self._joints = JointState()
        self._target: _Target | None = None
        self._motors_enabled = False
        # Motion: a path, its start time, its kind, and a generation counter that
        # any halt bumps so a running motion thread stops at its next tick.
        self._path: JointPath | None = None
        self._path_t0 = 0.0
        self._path_kind = ""
        self._generation = 0
        self._wake = threading.Event()
        # Messages are handled on the socket reader threads, one at a time.
        self._handle_lock = threading.Lock()
        self._received: collections.deque = collections.deque(maxlen=10000)
        self._motion_thread: threading.Thread | None = None
        self._running = False
        self._listeners: list[Callable[[RobotSnapshot], None]] = []
        self._server.add_listener(self._on_message)

    # ---------------------------------------------------------------- life
    def start(self) -> VirtualRobot:
        """Start listening and serving. Returns self."""
        if self._running:
            return self
        self._server.start()  # raises OSError when the port is taken: nothing started
        self._running = True
        self._motion_thread = threading.Thread(
            target=self._motion_loop, name="virtual-robot-motion", daemon=True
        )
        self._motion_thread.start()
        log.info("virtual robot listening on %s:%d", self.host, self.port)
        return self

    def stop(self) -> None:
        """Halt motion, stop serving and close every connection (joins all threads)."""
        if not self._running:
            return
        self._running = False
        self._halt("robot shut down", disable_motors=True)
        self._wake.set()
        if self._motion_thread is not None:
            self._motion_thread.join(timeout=5.0)
        self._server.stop()
        log.info("virtual robot stopped")

    def __enter__(self) -> VirtualRobot:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def host(self) -> str:
        return getattr(self._server, "host", "127.0.0.1")

    # ------------------------------------------------------------- observe
    @property
    def phase(self) -> Workphase:
        with self._lock:
            return self._machine.current

    @property
    def joints(self) -> JointState:
        with self._lock:
            self._advance_locked()
            return self._joints

    @property
    def calibration_lps(self) -> np.ndarray:
        """4x4 robot-to-patient transform in use (LPS)."""
        with self._lock:
            return self._calibration.copy()

    def add_listener(self, callback: Callable[[RobotSnapshot], None]) -> None:
        """Call ``callback(snapshot)`` after each phase change and each motion tick (robot threads)."""
        self._listeners.append(callback)

    def received(self) -> tuple:
        """Every message received so far (most recent 10000), in order; for tests and logs."""
        with self._lock:
            return tuple(self._received)

    def snapshot(self) -> RobotSnapshot:
        with self._lock:
            self._advance_locked()
            return RobotSnapshot(
                phase=self._machine.current,
                joints=self._joints,
                tip_pose_lps=self._tip_pose_locked(),
                moving=self._path is not None,
                inserting=self._path is not None and self._path_kind == "insert",
                motors_enabled=self._motors_enabled,
                calibrated=self._machine.calibrated,
                has_target=self._target is not None,
                in_targeting_position=self._in_targeting_position_locked(),
                reached_target=self._reached_target_locked(),
            )

    def needle(self) -> NeedleState:
        """The needle now (LPS): guide exit, direction, depth, tip."""
        with self._lock:
            self._advance_locked()
            j = self._joints
            exit_robot = self.kinematics.guide_exit(j)
            tip_pose = self._tip_pose_locked()
            exit_lps = (self._calibration @ np.append(exit_robot, 1.0))[:3]
            return NeedleState(
                guide_exit_lps=exit_lps,
                direction_lps=tip_pose[:3, 2].copy(),
                depth_mm=j.depth_mm,
                tip_lps=tip_pose[:3, 3].copy(),
                diameter_mm=self._needle_diameter,
            )

    def wait_until_still(self, timeout: float) -> bool:
        """Block until no motion runs (True) or ``timeout`` seconds pass (False)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                self._advance_locked()
                if self._path is None:
                    return True
            time.sleep(0.01)
        return False

    # ----------------------------------------------------- library motions
    def insert(self, depth_mm: float, speed_mm_s: float | None = None) -> MotionResult:
        """Drive the needle to ``depth_mm`` along the current alignment (simulated insertion).

        Allowed in MOVE_TO_TARGET once aligned (not while the guide moves) and in
        MANUAL; the depth must lie in the workspace and ``speed_mm_s`` (default the
        insertion speed limit) may not exceed the limit. Streams CURRENT_POSITION
        and INSERTION_DEPTH while the needle moves.
        """
        limit = self.kinematics.speeds.insertion_mm_s
        speed = limit if speed_mm_s is None else float(speed_mm_s)
        with self._lock:
            self._advance_locked()
            phase = self._machine.current
            if phase not in (Workphase.MOVE_TO_TARGET, Workphase.MANUAL):
                return MotionResult(False, f"insertion needs MOVE_TO_TARGET or MANUAL, not {phase}")
            if self._path is not None and self._path_kind != "insert":
                return MotionResult(False, "the guide is still moving")
            if not self._motors_enabled:
                return MotionResult(False, "motors are disabled")
            lo, hi = self.kinematics.limits.depth_mm
            if not (lo <= depth_mm <= hi):
                return MotionResult(False, f"depth {depth_mm:g} mm outside [{lo:g}, {hi:g}]")
            if not (0 < speed <= limit + 1e-9):
                return MotionResult(False, f"speed {speed:g} mm/s outside (0, {limit:g}]")
            path = plan_insertion(self._joints, float(depth_mm), speed)
            self._start_path_locked(path, "insert")
            log.info("insertion to %.1f mm at %.1f mm/s (%.1f s)", depth_mm, speed, path.duration_s)
            return MotionResult(True, "inserting", path.duration_s)

    def insert_to_target(self, speed_mm_s: float | None = None) -> MotionResult:
        """Insert to the depth of the current target (see :meth:`insert`)."""
        with self._lock:
            if self._target is None:
                return MotionResult(False, "no target")
            depth = self._target.reach.joints.depth_mm
        return self.insert(depth, speed_mm_s)

    def manual_move(self, joints: JointState) -> MotionResult:
        """In MANUAL, move to ``joints`` (inside the workspace) at the speed limits."""
        with self._lock:
            self._advance_locked()
            if self._machine.current is not Workphase.MANUAL:
                return MotionResult(
                    False, f"manual motion needs MANUAL, not {self._machine.current}"
                )
            if not self._motors_enabled:
                return MotionResult(False, "motors are disabled")
            bad = self.kinematics.limits.violations(joints)
            if bad:
                return MotionResult(False, "; ".join(bad))
            path = plan_move(self._joints, joints, self.kinematics.speeds)
            self._start_path_locked(path, "manual")
            return MotionResult(True, "moving", path.duration_s)

    # ----------------------------------------------------------- receiving
    def _on_message(self, message, peer) -> None:
        """Socket reader thread: record, halt at once on EMERGENCY, then handle in order."""
        # The robot reads messages through this listener: keep the server's queues empty.
        self._server.clear(message.device_name)
        with self._lock:
            self._received.append(message)
        if (
            isinstance(message, StringMessage)
            and message.device_name.startswith(CMD_PREFIX)
            and parse_workphase(message.text) is Workphase.EMERGENCY
        ):
            self._halt("EMERGENCY", disable_motors=True)
        if not self._running:
            return
        with self._handle_lock:
            try:
                self._handle(message, peer)
            except Exception:  # a bad message must never stop the robot
                log.exception("virtual robot: error handling %r", message.device_name)

    def _handle(self, message, peer) -> None:
        name = message.device_name
        if isinstance(message, StringMessage):
            if name.startswith(CMD_PREFIX):
                self._handle_phase_request(message, peer)
            elif name == CURRENT_POSITION:
                self._send_position(to=peer)
            else:
                self._reply(
                    StatusMessage(
                        _ack_name(name),
                        Code.UNKNOWN,
                        status_string=f"unknown string {name!r}"[:200],
                    ),
                    peer,
                )
        elif isinstance(message, TransformMessage):
            if name.startswith(CLB_PREFIX):
                self._handle_calibration(message, peer)
            elif name.startswith(TGT_PREFIX):
                self._handle_target(message, peer)
            elif name.startswith(NPOS_PREFIX):
                self._handle_needle_feedback(message, peer)
            else:
                log.info("virtual robot: ignoring TRANSFORM %s", name)
        else:
            log.info("virtual robot: ignoring %s %s", type(message).__name__, name)

    # ------------------------------------------------------------- phases
    def _handle_phase_request(self, message: StringMessage, peer) -> None:
        qid = query_id_from_device(message.device_name, CMD_PREFIX) or ""
        self._reply(StringMessage(_fit(ACK_PREFIX + qid), message.text), peer)
        requested = parse_workphase(message.text)
        ready: StatusMessage | None = None
        path: JointPath | None = None
        with self._lock:
            self._advance_locked()
            current = self._machine.current
            if requested is None:
                status = StatusMessage(
                    CURRENT_STATUS,
                    Code.UNKNOWN,
                    error_name=current.value,
                    status_string=f"unknown workphase {message.text[:40]!r}",
                )
            else:
                verdict = (
                    None
                    if self._needs_target(current, requested)
                    else self._machine.request(requested)
                )
                if verdict is None:
                    status = StatusMessage(
                        CURRENT_STATUS,
                        Code.NOT_READY,
                        error_name=current.value,
                        status_string="MOVE_TO_TARGET needs a reachable target",
                    )
                elif not verdict.allowed:
                    status = StatusMessage(
                        CURRENT_STATUS,
                        verdict.code,
                        error_name=current.value,
                        status_string=verdict.reason,
                    )
                else:
                    status = StatusMessage(CURRENT_STATUS, Code.OK, error_name=requested.value)
                    ready, path = self._enter_locked(current, requested)
        self._reply(status, peer)
        if path is not None:
            # Motion starts after the ACK and CURRENT_STATUS are out, as the spec orders.
            with self._lock:
                if self._machine.current is Workphase.MOVE_TO_TARGET and self._motors_enabled:
                    self._start_path_locked(path, "target")
        log.info(
            "phase request %s %r -> %s (code %d)",
            qid,
            message.text,
            self.phase.value,
            int(status.code),
        )
        if ready is not None:
            self._reply(ready, peer)
        self._notify()

    def _needs_target(self, current: Workphase, requested: Workphase) -> bool:
        """MOVE_TO_TARGET without a reachable target has nothing to move to (refused, 13)."""
        if requested is not Workphase.MOVE_TO_TARGET or self._target is not None:
            return False
        # Let the table refuse first (code 5) when the transition itself is forbidden.
        v = transition_verdict(
            current,
            requested,
            came_from=self._machine.came_from,
            calibrated=self._machine.calibrated,
        )
        return v.allowed

    def _enter_locked(
        self, previous: Workphase, phase: Workphase
    ) -> tuple[StatusMessage | None, JointPath | None]:
        """Actions on entering ``phase``.

        Returns the STATUS <PHASE> to send now (None when it comes later) and, for
        MOVE_TO_TARGET, the path to start once the acknowledgements are sent.
        """
        ready = StatusMessage(phase.value, Code.OK)
        if phase in (Workphase.STOP, Workphase.EMERGENCY):
            self._halt_locked(phase.value, disable_motors=True)
            return ready, None
        if phase is Workphase.MOVE_TO_TARGET:
            self._motors_enabled = True
            if previous is Workphase.MOVE_TO_TARGET and self._path is not None:
                if self._path_kind == "target":
                    return None, None  # on its way; the final status comes on arrival
                return ready, None  # aligned and inserting
            assert self._target is not None
            depth = self._joints.depth_mm if self._aligned_locked() else 0.0
            goal = self._target.reach.joints.with_depth(depth)
            return None, plan_move(self._joints, goal, self.kinematics.speeds)
        if phase is Workphase.MANUAL:
            if previous is not Workphase.MANUAL:
                self._halt_locked("MANUAL", disable_motors=False)
            self._motors_enabled = True
            return ready, None
        # START_UP, PLANNING, CALIBRATION, TARGETING: the robot holds still.
        if previous is not phase:
            self._halt_locked(phase.value, disable_motors=True)
        return ready, None

    # --------------------------------------------------- calibration/target
    def _handle_calibration(self, message: TransformMessage, peer) -> None:
        qid = query_id_from_device(message.device_name, CLB_PREFIX) or ""
        self._reply(TransformMessage(_fit(ACK_PREFIX + qid), message.matrix_lps), peer)
        m = np.asarray(message.matrix_lps, dtype=np.float64)
        with self._lock:
            phase = self._machine.current
            if phase is not Workphase.CALIBRATION:
                status = StatusMessage(
                    CALIBRATION_STATUS,
                    Code.ACCESS_DENIED,
                    status_string=f"calibration is accepted in CALIBRATION, not {phase.value}",
                )
            elif not is_rigid(m, tol=1e-5):
                status = StatusMessage(
                    CALIBRATION_STATUS,
                    Code.CONFIG_ERROR,
                    status_string="calibration matrix is not a rigid transform",
                )
            else:
                self._calibration = m.copy()
                self._machine.calibrated = True
                self._target = None  # a target expressed with the old registration is void
                status = StatusMessage(CALIBRATION_STATUS, Code.OK)
        log.info("calibration %s: code %d", qid, int(status.code))
        self._reply(status, peer)

    def _handle_target(self, message: TransformMessage, peer) -> None:
        qid = query_id_from_device(message.device_name, TGT_PREFIX) or ""
        self._reply(TransformMessage(_fit(ACK_PREFIX + qid), message.matrix_lps), peer)
        pose = np.asarray(message.matrix_lps, dtype=np.float64)
        reachable_msg = None
        with self._lock:
            phase = self._machine.current
            if phase is not Workphase.TARGETING:
                status = StatusMessage(
                    TARGET_STATUS,
                    Code.ACCESS_DENIED,
                    status_string=f"targets are accepted in TARGETING, not {phase.value}",
                )
            elif not is_rigid(pose, tol=1e-4):
                status = StatusMessage(
                    TARGET_STATUS,
                    Code.CONFIG_ERROR,
                    subcode=1,
                    status_string="target matrix is not a rigid transform",
                )
            else:
                pose_robot = np.linalg.inv(self._calibration) @ pose
                reach = self.kinematics.inverse(_rigidify(pose_robot))
                if reach.reachable:
                    self._target = _Target(pose, pose_robot, reach)
                    status = StatusMessage(TARGET_STATUS, Code.OK)
                    reachable_msg = TransformMessage(
                        REACHABLE_TARGET, self._calibration @ reach.pose
                    )
                else:
                    self._target = None
                    status = StatusMessage(
                        TARGET_STATUS,
                        Code.CONFIG_ERROR,
                        subcode=2,
                        status_string=("outside the workspace: " + reach.reason)[:250],
                    )
        log.info("target %s: code %d %s", qid, int(status.code), status.status_string)
        self._reply(status, peer)
        if reachable_msg is not None:
            self._reply(reachable_msg, peer)

    def _handle_needle_feedback(self, message: TransformMessage, peer) -> None:
        qid = query_id_from_device(message.device_name, NPOS_PREFIX) or ""
        m = np.asarray(message.matrix_lps, dtype=np.float64)
        name = _fit(ACK_PREFIX + qid)
        with self._lock:
            self._advance_locked()
            target = self._target
            depth = self._joints.depth_mm
            inv = np.linalg.inv(self._calibration)
        if target is None:
            status = StatusMessage(name, Code.NOT_READY, status_string="no target")
        else:
            tip = (inv @ np.append(m[:3, 3], 1.0))[:3]
            direction = inv[:3, :3] @ m[:3, 2]
            try:
                ok, _miss, reason = self.kinematics.target_still_reachable(
                    tip, direction, target.pose_robot[:3, 3], depth
                )
            except ValueError as exc:
                ok, reason = False, str(exc)
            status = StatusMessage(
                name,
                Code.OK if ok else Code.CONFIG_ERROR,
                error_name="REACHABLE" if ok else "UNREACHABLE",
                status_string=reason[:250],
            )
        log.info("needle feedback %s: code %d %s", qid, int(status.code), status.status_string)
        self._reply(status, peer)

    # ------------------------------------------------------------- motion
    def _start_path_locked(self, path: JointPath, kind: str) -> None:
        self._generation += 1
        self._path = path
        self._path_kind = kind
        self._path_t0 = self._clock()
        self._wake.set()

    def _halt(self, why: str, *, disable_motors: bool) -> None:
        with self._lock:
            self._halt_locked(why, disable_motors=disable_motors)

    def _halt_locked(self, why: str, *, disable_motors: bool) -> None:
        if self._path is not None:
            self._joints = self._path.at(self._clock() - self._path_t0)
            log.info("motion halted (%s) at %s", why, self._joints)
        self._path = None
        self._path_kind = ""
        self._generation += 1
        if disable_motors:
            self._motors_enabled = False

    def _advance_locked(self) -> None:
        """Bring ``_joints`` to now along the running path (the thread only paces the stream)."""
        if self._path is not None:
            self._joints = self._path.at(self._clock() - self._path_t0)

    def _motion_loop(self) -> None:
        while self._running:
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            while self._running:
                with self._lock:
                    if self._path is None:
                        break
                    generation = self._generation
                    t = self._clock() - self._path_t0
                    self._joints = self._path.at(t)
                    finished = self._path.finished(t)
                    kind = self._path_kind
                    messages = self._position_messages_locked(streaming=True)
                    if finished:
                        self._path = None
                        self._path_kind = ""
                for msg in messages:
                    self._broadcast(msg, generation)
                if finished:
                    if kind == "target":
                        self._broadcast(
                            StatusMessage(Workphase.MOVE_TO_TARGET.value, Code.OK), None
                        )
                        with self._lock:
                            last = self._position_messages_locked(streaming=True)
                        for msg in last:
                            self._broadcast(msg, None)
                        if self._auto_insert is not None:
                            started = self.insert_to_target(self._auto_insert)
                            log.info("simulated insertion after arrival: %s", started.reason)
                    log.info("%s motion finished at %s", kind, self._joints)
                    self._notify()
                    break
                self._notify()
                time.sleep(self._period)

    def _broadcast(self, message, generation: int | None) -> None:
        if generation is not None:
            with self._lock:
                if generation != self._generation:
                    return
        try:
            self._server.send(_stamped(message))
        except Exception:
            log.exception("virtual robot: broadcast of %s failed", message.device_name)

    # ----------------------------------------------------------- position
    def _tip_pose_locked(self) -> np.ndarray:
        roll = self._target.pose_robot if self._target is not None else None
        return self._calibration @ self.kinematics.forward(self._joints, roll_reference=roll)

    def _aligned_locked(self) -> bool:
        if self._target is None:
            return False
        base, angle = self._joints.alignment_distance(self._target.reach.joints)
        return base <= ALIGN_TOL_MM and angle <= ALIGN_TOL_DEG

    def _in_targeting_position_locked(self) -> bool:
        return self._aligned_locked()

    def _reached_target_locked(self) -> bool:
        if self._target is None or not self._aligned_locked():
            return False
        tip = self._tip_pose_locked()[:3, 3]
        return float(np.linalg.norm(tip - self._target.pose_lps[:3, 3])) <= REACHED_TOL_MM

    def _position_messages_locked(self, *, streaming: bool) -> list:
        # INSERTION_DEPTH (an extension) goes first, so a peer that pairs it with the
        # next CURRENT_POSITION sees both from the same instant; then the spec's answer.
        msgs = [
            StringMessage(INSERTION_DEPTH, f"{self._joints.depth_mm:.3f}"),
            TransformMessage(CURRENT_POSITION, self._tip_pose_locked()),
        ]
        if not streaming:
            aligned = self._in_targeting_position_locked()
            reached = self._reached_target_locked()
            msgs.append(StringMessage(IS_IN_TARGETING_POS, "1" if aligned else "0"))
            msgs.append(StringMessage(HAS_REACHED_TARGET, "1" if reached else "0"))
        return msgs

    def _send_position(self, to) -> None:
        with self._lock:
            self._advance_locked()
            msgs = self._position_messages_locked(streaming=False)
        for m in msgs:
            self._reply(m, to)

    # ---------------------------------------------------------------- send
    def _reply(self, message, peer) -> None:
        try:
            self._server.send(_stamped(message), to=peer)
        except NotConnectedError:
            log.info("virtual robot: %s not sent, %s is gone", message.device_name, peer)
        except Exception:
            log.exception("virtual robot: reply %s failed", message.device_name)

    def _notify(self) -> None:
        if not self._listeners:
            return
        snap = self.snapshot()
        for cb in list(self._listeners):
            try:
                cb(snap)
            except Exception:
                log.exception("virtual robot listener failed")


def _stamped(message):
    """The message with the current wall-clock time as its timestamp (as the reference robot does)."""
    if message.timestamp:
        return message
    return dataclasses.replace(message, timestamp=time.time())


def _fit(name: str) -> str:
    """Device names are at most 20 bytes: keep the head (ids are short, this is a guard)."""
    return name[:MAX_DEVICE_NAME]


def _ack_name(name: str) -> str:
    return _fit(ACK_PREFIX + name)


def _rigidify(m: np.ndarray) -> np.ndarray:
    """Re-orthonormalise a nearly rigid 4x4 (float32 wire rounding) by SVD."""
    u, _, vt = np.linalg.svd(m[:3, :3])
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    out = m.copy()
    out[:3, :3] = r
    out[3] = [0, 0, 0, 1]
    return out
