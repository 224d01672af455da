"""RobotLink against the VirtualRobot over real sockets on 127.0.0.1 (ephemeral ports).

Covers every workphase transition of the spec's table (allowed, and refused with
code 5), calibration, targeting, motion with its CURRENT_POSITION stream,
EMERGENCY and STOP mid-move, polling, needle feedback, unknown strings, a robot
that never answers, and that the link never moves the robot on its own.
"""

from __future__ import annotations

import itertools
import socket
import threading
import time

import numpy as np
import pytest
from brp_spec import spec_allows

from navapp.geometry import make_rigid, orthonormal_frame
from navapp.igtl.connection import IgtlClient, IgtlServer
from navapp.igtl.messages import StatusMessage, StringMessage, TransformMessage
from navapp.robot.kinematics import JointState, NeedleGuideKinematics, SpeedLimits
from navapp.robot.link import Outcome, RobotLink
from navapp.robot.protocol import Code, Workphase
from navapp.robot.virtual_robot import VirtualRobot

W = Workphase
FAST = SpeedLimits(base_mm_s=200.0, angle_deg_s=200.0, insertion_mm_s=200.0)

PHASES = [
    W.START_UP,
    W.CALIBRATION,
    W.PLANNING,
    W.TARGETING,
    W.MOVE_TO_TARGET,
    W.MANUAL,
    W.STOP,
    W.EMERGENCY,
]


def make_robot(speeds: SpeedLimits = FAST, **kw) -> VirtualRobot:
    return VirtualRobot(kinematics=NeedleGuideKinematics(speeds=speeds), **kw).start()


@pytest.fixture
def robot(no_thread_leak):
    r = make_robot()
    yield r
    r.stop()


@pytest.fixture
def link(robot):
    lk = RobotLink("127.0.0.1", robot.port, timeout_s=2.0)
    assert lk.connect(5.0)
    yield lk
    lk.close()


def calibration() -> np.ndarray:
    """A rigid robot-to-patient transform (LPS): robot z along patient S, rotated, offset."""
    rot = orthonormal_frame([0.1, -0.2, 1.0], hint=[1.0, 0.3, 0.0])
    return make_rigid(rot, [12.0, -30.0, -80.0])


def reachable_target(robot: VirtualRobot, clb: np.ndarray, joints=None) -> np.ndarray:
    """A target pose (LPS) the robot reaches with ``joints`` (tip at that depth)."""
    j = joints or JointState(10.0, -6.0, 8.0, -5.0, 40.0)
    return clb @ robot.kinematics.forward(j)


def ok(outcome):
    assert outcome.accepted, outcome.describe()
    return outcome


def drive_to(link: RobotLink, robot: VirtualRobot, phase: Workphase) -> None:
    """Put the robot in ``phase`` by allowed requests only (calibrated, with a target)."""
    clb = calibration()
    ok(link.start_up())
    ok(link.calibration())
    ok(link.send_calibration(clb))
    if phase is W.CALIBRATION:
        return
    if phase is W.START_UP:
        ok(link.start_up())
    elif phase is W.MANUAL:
        ok(link.manual())
    elif phase is W.STOP:
        ok(link.stop())
    else:
        ok(link.planning())
        if phase is W.PLANNING:
            return
        ok(link.targeting())
        ok(link.send_target(reachable_target(robot, clb)))
        if phase is W.MOVE_TO_TARGET:
            ok(link.move_to_target(wait_arrival=True, timeout=5.0))
    assert robot.phase is phase


def request(link: RobotLink, phase: Workphase):
    if phase is W.MOVE_TO_TARGET:
        return link.move_to_target()
    if phase is W.MANUAL:
        return link.manual()
    if phase is W.EMERGENCY:
        return link.emergency()
    return link.request_phase(phase)


# ------------------------------------------------------------------ transitions
@pytest.mark.parametrize(
    ("current", "requested"),
    [(c, r) for c, r in itertools.product(PHASES, PHASES) if c is not W.EMERGENCY],
    ids=lambda p: p.value,
)
def test_transition_table(link, robot, current, requested):
    drive_to(link, robot, current)
    outcome = request(link, requested)
    allowed = spec_allows(current, requested)
    if allowed:
        assert outcome.accepted, outcome.describe()
        assert robot.phase is requested
        assert link.phase is requested
        expected_wait = (
            ("CURRENT_STATUS",)
            if requested in (W.MOVE_TO_TARGET, W.EMERGENCY)
            else (
                "CURRENT_STATUS",
                requested.value,
            )
        )
        assert outcome.waited_for[1:] == expected_wait
    else:
        assert outcome.refused and outcome.code == Code.ACCESS_DENIED, outcome.describe()
        assert robot.phase is current
        assert link.phase is current


@pytest.mark.parametrize("came_from", [W.START_UP, W.TARGETING, W.MOVE_TO_TARGET, W.MANUAL])
@pytest.mark.parametrize("requested", PHASES, ids=lambda p: p.value)
def test_emergency_goes_back_only_where_it_came_from(link, robot, came_from, requested):
    drive_to(link, robot, came_from)
    ok(link.emergency())
    outcome = request(link, requested)
    if requested in (came_from, W.STOP, W.EMERGENCY):
        assert outcome.accepted, outcome.describe()
        assert robot.phase is requested
    else:
        assert outcome.code == Code.ACCESS_DENIED, outcome.describe()
        assert robot.phase is W.EMERGENCY


def test_first_request_from_undefined(link, robot):
    assert robot.phase is W.UNDEFINED
    out = link.planning()
    assert out.refused and out.code == Code.ACCESS_DENIED
    ok(link.start_up())


def test_phase_request_answers_in_the_spec_order(robot):
    with IgtlClient("127.0.0.1", robot.port, stale_after_s=None) as client:
        order = []
        client.add_listener(lambda m, peer: order.append((type(m).__name__, m.device_name)))
        client.send(StringMessage("CMD_000001", "START_UP"))
        assert client.wait_for("START_UP", 2.0) is not None
        assert order == [
            ("StringMessage", "ACK_000001"),
            ("StatusMessage", "CURRENT_STATUS"),
            ("StatusMessage", "START_UP"),
        ]
        ack = client.get_nowait("ACK_000001")
        assert ack.text == "START_UP"
        status = client.get_nowait("CURRENT_STATUS")
        assert status.code == Code.OK and status.error_name == "START_UP"


# -------------------------------------------------------- calibration, targets
def test_calibration_rigid_and_not(link, robot):
    ok(link.start_up())
    ok(link.calibration())
    bad = calibration()
    bad[:3, 0] *= 1.01
    out = link.send_calibration(bad)
    assert out.refused and out.code == Code.CONFIG_ERROR
    assert out.waited_for[1:] == ("CALIBRATION",)
    assert not robot.snapshot().calibrated
    out = ok(link.send_calibration(calibration()))
    assert out.code == Code.OK
    assert np.allclose(robot.calibration_lps, calibration(), atol=1e-5)
    # Outside CALIBRATION a calibration is refused (code 5) and changes nothing.
    ok(link.planning())
    out = link.send_calibration(np.eye(4))
    assert out.code == Code.ACCESS_DENIED
    assert np.allclose(robot.calibration_lps, calibration(), atol=1e-5)


def test_targeting_before_calibration_is_not_ready(link, robot):
    ok(link.start_up())
    ok(link.calibration())
    ok(link.planning())
    out = link.targeting()
    assert out.refused and out.code == Code.NOT_READY
    assert robot.phase is W.PLANNING


def test_reachable_target_returns_the_reachable_pose(link, robot):
    drive_to(link, robot, W.TARGETING)
    target = reachable_target(robot, calibration(), JointState(-20, 15, -12, 18, 70))
    out = ok(link.send_target(target))
    assert out.code == Code.OK
    assert out.waited_for[1:] == ("TARGET", "REACHABLE_TARGET")
    assert np.allclose(out.pose_lps[:3, 3], target[:3, 3], atol=1e-3)
    assert np.allclose(out.pose_lps[:3, 2], target[:3, 2], atol=1e-5)


def test_unreachable_target_is_refused_with_code_10(link, robot):
    drive_to(link, robot, W.TARGETING)
    far = reachable_target(robot, calibration(), JointState(0, 0, 0, 0, 400))
    out = link.send_target(far)
    assert out.refused and out.code == Code.CONFIG_ERROR
    assert out.pose_lps is None
    assert "depth_mm" in out.message
    # Nothing to move to now: MOVE_TO_TARGET is not ready and the robot stays.
    out = link.move_to_target()
    assert out.code == Code.NOT_READY
    assert robot.phase is W.TARGETING
    assert robot.joints == JointState()


def test_target_outside_targeting_is_refused(link, robot):
    drive_to(link, robot, W.PLANNING)
    out = link.send_target(reachable_target(robot, calibration()))
    assert out.code == Code.ACCESS_DENIED


# -------------------------------------------------------------------- motion
def test_move_streams_positions_then_reports_arrival(no_thread_leak):
    robot = make_robot(SpeedLimits(base_mm_s=60, angle_deg_s=60, insertion_mm_s=60))
    link = RobotLink("127.0.0.1", robot.port)
    try:
        assert link.connect(5)
        drive_to(link, robot, W.TARGETING)
        goal = JointState(30.0, -20.0, 10.0, 15.0, 50.0)
        target = reachable_target(robot, calibration(), goal)
        ok(link.send_target(target))
        seen = []
        link.add_position_listener(seen.append)
        out = ok(link.move_to_target())
        assert out.waited_for[1:] == ("CURRENT_STATUS",)
        arrival = ok(link.wait_for_arrival(timeout=5.0))
        assert arrival.code == Code.OK
        time.sleep(0.1)  # the last CURRENT_POSITION follows the status
        assert len(seen) >= 5
        tips = np.array([p.tip_lps for p in seen])
        aligned = calibration() @ robot.kinematics.forward(goal.with_depth(0.0))
        home = calibration() @ robot.kinematics.forward(JointState())
        # The guide moves at the speed limit, so the stream shows positions on the way.
        on_the_way = [
            t
            for t in tips
            if np.linalg.norm(t - home[:3, 3]) > 1.0 and np.linalg.norm(t - aligned[:3, 3]) > 1.0
        ]
        assert len(on_the_way) >= 3
        assert np.allclose(seen[-1].tip_lps, aligned[:3, 3], atol=1e-3)
        poll = ok(link.poll_position())
        assert np.allclose(poll.pose_lps[:3, 3], aligned[:3, 3], atol=1e-3)
        time.sleep(0.05)
        assert link.position.in_targeting_position is True
        assert link.position.reached_target is False
    finally:
        link.close()
        robot.stop()


def _start_long_move(link, robot):
    drive_to(link, robot, W.TARGETING)
    goal = JointState(40.0, 40.0, 25.0, -25.0, 60.0)
    ok(link.send_target(reachable_target(robot, calibration(), goal)))
    ok(link.move_to_target())
    time.sleep(0.3)
    assert robot.snapshot().moving
    return goal


@pytest.mark.parametrize("halt", ["emergency", "stop"])
def test_halt_mid_move(no_thread_leak, halt):
    robot = make_robot(SpeedLimits())  # realistic speeds: the move takes ~5 s
    link = RobotLink("127.0.0.1", robot.port)
    try:
        assert link.connect(5)
        goal = _start_long_move(link, robot)
        out = ok(link.emergency() if halt == "emergency" else link.stop())
        snap = robot.snapshot()
        assert not snap.moving and not snap.motors_enabled
        first = ok(link.poll_position()).pose_lps
        held = robot.joints
        time.sleep(0.3)
        second = ok(link.poll_position()).pose_lps
        assert np.array_equal(first, second)
        assert robot.joints == held
        assert held != goal.with_depth(0.0)
        assert robot.phase is (W.EMERGENCY if halt == "emergency" else W.STOP)
        assert out.phase is robot.phase
        # No arrival is ever reported for the halted move.
        assert link.client.get_nowait("MOVE_TO_TARGET") is None
    finally:
        link.close()
        robot.stop()


def test_emergency_is_not_held_up_by_a_pending_request(no_thread_leak):
    """A request waiting on a silent peer does not delay EMERGENCY."""
    with IgtlServer("127.0.0.1", 0, stale_after_s=None) as silent:
        link = RobotLink("127.0.0.1", silent.port, timeout_s=1.0)
        try:
            assert link.connect(5)
            done = threading.Event()
            t = threading.Thread(target=lambda: (link.start_up(), done.set()))
            t.start()
            time.sleep(0.1)
            t0 = time.monotonic()
            out = link.emergency(timeout=0.2)
            assert out.timed_out  # nobody answers, but it was sent at once
            assert time.monotonic() - t0 < 2.0
            assert not done.is_set()
            t.join(5)
        finally:
            link.close()


# ------------------------------------------------------------------ polling
def test_position_polling_runs_and_stops(link, robot):
    seen = []
    link.add_position_listener(seen.append)
    link.start_polling(rate_hz=20.0)
    assert link.polling
    deadline = time.monotonic() + 5
    while len(seen) < 4 and time.monotonic() < deadline:
        time.sleep(0.02)
    link.stop_polling()
    assert not link.polling
    assert len(seen) >= 4
    assert link.last_poll is not None and link.last_poll.accepted
    polls = [m for m in robot.received() if m.device_name == "CURRENT_POSITION"]
    assert all(isinstance(m, StringMessage) and m.text == "CURRENT_POSITION" for m in polls)
    time.sleep(0.2)
    assert len([m for m in robot.received() if m.device_name == "CURRENT_POSITION"]) == len(polls)
    assert seen[-1].in_targeting_position is False
    assert seen[-1].insertion_depth_mm == pytest.approx(0.0)


def test_poll_answer_is_the_spec_triple(robot):
    with IgtlClient("127.0.0.1", robot.port, stale_after_s=None) as client:
        client.send(StringMessage("CURRENT_POSITION", "CURRENT_POSITION"))
        pos = client.wait_for("CURRENT_POSITION", 2.0)
        assert isinstance(pos, TransformMessage)
        assert client.wait_for("IS_IN_TARGETING_POS", 2.0).text == "0"
        assert client.wait_for("HAS_REACHED_TARGET", 2.0).text == "0"


# ---------------------------------------------------------------- feedback
def test_needle_pose_feedback(link, robot):
    drive_to(link, robot, W.PLANNING)
    ok(link.targeting())
    out = link.send_needle_pose(np.eye(4))
    assert out.code == Code.NOT_READY  # no target yet
    clb = calibration()
    target = reachable_target(robot, clb, JointState(0, 0, 0, 0, 60))
    ok(link.send_target(target))
    on_line = target.copy()
    on_line[:3, 3] = target[:3, 3] - 20.0 * target[:3, 2]
    out = ok(link.send_needle_pose(on_line))
    assert out.code == Code.OK and out.waited_for == ("ACK_" + out.query_id,)
    off_line = on_line.copy()
    off_line[:3, 3] += 6.0 * target[:3, 0]
    out = link.send_needle_pose(off_line)
    assert out.refused and out.code == Code.CONFIG_ERROR
    assert "misses" in out.message


# ----------------------------------------------------------------- strings
def test_unknown_string_and_unknown_phase(robot):
    with IgtlClient("127.0.0.1", robot.port, stale_after_s=None) as client:
        client.send(StringMessage("HELLO", "world"))
        ack = client.wait_for("ACK_HELLO", 2.0)
        assert isinstance(ack, StatusMessage) and ack.code == Code.UNKNOWN
        client.send(StringMessage("CMD_42", "FLY"))
        assert client.wait_for("ACK_42", 2.0).text == "FLY"
        status = client.wait_for("CURRENT_STATUS", 2.0)
        assert status.code == Code.UNKNOWN
        assert robot.phase is W.UNDEFINED


def test_garbage_matrix_target_is_config_error(link, robot):
    drive_to(link, robot, W.TARGETING)
    skew = reachable_target(robot, calibration())
    skew[:3, :3] *= 1.5
    out = link.send_target(skew)
    assert out.code == Code.CONFIG_ERROR and out.pose_lps is None


# ---------------------------------------------------------- silent robots
def test_robot_that_never_answers_times_out(no_thread_leak):
    with IgtlServer("127.0.0.1", 0, stale_after_s=None) as silent:
        link = RobotLink("127.0.0.1", silent.port, timeout_s=0.3)
        try:
            assert link.connect(5)
            for call in (link.start_up, link.move_to_target, lambda: link.send_target(np.eye(4))):
                t0 = time.monotonic()
                out = call()
                assert out.timed_out, out.describe()
                assert time.monotonic() - t0 >= 0.25
                assert "within" in out.message
            assert link.poll_position(timeout=0.2).timed_out
            assert link.phase is W.UNDEFINED
            assert silent.pending() == 4  # it did receive every request
        finally:
            link.close()


def test_plain_tcp_peer_that_reads_nothing(no_thread_leak):
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    accepted = []
    t = threading.Thread(target=lambda: accepted.append(listener.accept()[0]))
    t.start()
    link = RobotLink("127.0.0.1", listener.getsockname()[1], timeout_s=0.3)
    try:
        assert link.connect(5)
        out = link.emergency()
        assert out.timed_out
        out = link.targeting()
        assert out.timed_out
    finally:
        link.close()
        t.join(5)
        for s in accepted:
            s.close()
        listener.close()


def test_not_connected_outcome(no_thread_leak):
    link = RobotLink("127.0.0.1", 9, timeout_s=0.2)  # never connected
    out = link.start_up()
    assert out.status == Outcome.NOT_CONNECTED
    link.close()


# ---------------------------------------------------------------- safety
def test_link_never_moves_the_robot_on_its_own(link, robot):
    entries = []
    link.add_log_listener(entries.append)
    drive_to(link, robot, W.TARGETING)
    link.start_polling(rate_hz=20.0)
    ok(link.send_needle_pose(reachable_target(robot, calibration())))
    time.sleep(0.4)
    ok(link.planning())
    ok(link.stop())
    link.stop_polling()
    texts = [m.text for m in robot.received() if isinstance(m, StringMessage)]
    assert "MOVE_TO_TARGET" not in texts and "MANUAL" not in texts
    assert robot.joints == JointState()
    with pytest.raises(ValueError):
        link.request_phase(W.MOVE_TO_TARGET)
    with pytest.raises(ValueError):
        link.request_phase("MANUAL")
    assert any(e.kind == "ack" for e in entries)
    assert all(e.kind in {"sent", "ack", "refused", "timeout", "received", "info"} for e in entries)


def test_deterministic_query_ids(robot):
    ids = iter(f"Q{i:03d}" for i in range(100))
    link = RobotLink("127.0.0.1", robot.port, query_ids=lambda: next(ids))
    try:
        assert link.connect(5)
        a = ok(link.start_up())
        b = ok(link.calibration())
        assert (a.query_id, b.query_id) == ("Q000", "Q001")
        names = [m.device_name for m in robot.received()]
        assert names[:2] == ["CMD_Q000", "CMD_Q001"]
    finally:
        link.close()


# ---------------------------------------------------------------- insertion
def test_simulated_insertion_reports_depth_over_time(no_thread_leak):
    robot = make_robot(SpeedLimits(base_mm_s=200, angle_deg_s=200, insertion_mm_s=100))
    link = RobotLink("127.0.0.1", robot.port)
    try:
        assert link.connect(5)
        drive_to(link, robot, W.MOVE_TO_TARGET)
        refused = robot.insert(500.0)
        assert not refused.started
        seen = []
        link.add_position_listener(seen.append)
        started = robot.insert_to_target(speed_mm_s=100.0)
        assert started.started and started.duration_s == pytest.approx(0.4, abs=0.01)
        assert robot.wait_until_still(5.0)
        time.sleep(0.1)
        depths = [p.insertion_depth_mm for p in seen if p.insertion_depth_mm is not None]
        assert len(depths) >= 3
        assert all(b >= a for a, b in itertools.pairwise(depths))
        assert depths[-1] == pytest.approx(40.0, abs=1e-3)
        ok(link.poll_position())
        time.sleep(0.05)
        assert link.position.reached_target is True
        needle = robot.needle()
        assert needle.depth_mm == pytest.approx(40.0)
        target = reachable_target(robot, calibration())
        assert np.allclose(needle.tip_lps, target[:3, 3], atol=1e-6)
        # Outside MOVE_TO_TARGET / MANUAL the needle does not move.
        ok(link.stop())
        assert not robot.insert(10.0).started
    finally:
        link.close()
        robot.stop()


def test_injected_clocks_make_outcomes_deterministic(robot):
    entries = []
    ids = iter(f"T{i:03d}" for i in range(100))
    link = RobotLink(
        "127.0.0.1",
        robot.port,
        clock=lambda: 100.0,
        wall_clock=lambda: 1_700_000_000.0,
        query_ids=lambda: next(ids),
    )
    link.add_log_listener(entries.append)
    try:
        assert link.connect(5)
        out = ok(link.start_up())
        assert out.elapsed_s == 0.0 and out.query_id == "T000"
        ok(link.poll_position())
        assert link.position.time_s == 100.0
        assert entries and all(e.time_s == 1_700_000_000.0 for e in entries)
    finally:
        link.close()


def test_frozen_clock_still_times_out(no_thread_leak):
    with IgtlServer("127.0.0.1", 0, stale_after_s=None) as silent:
        link = RobotLink("127.0.0.1", silent.port, timeout_s=0.2, clock=lambda: 5.0)
        try:
            assert link.connect(5)
            assert link.start_up().timed_out
            assert link.poll_position().timed_out
            assert link.send_calibration(np.eye(4)).timed_out
        finally:
            link.close()


def test_robot_that_acknowledges_but_never_reports_status(no_thread_leak):
    """ACK_<id> arrives, CURRENT_STATUS never does: the outcome names what was missing."""
    with IgtlServer("127.0.0.1", 0, stale_after_s=None) as half:

        def ack_only(message, peer):
            if isinstance(message, StringMessage) and message.device_name.startswith("CMD_"):
                half.send(StringMessage("ACK_" + message.device_name[4:], message.text), peer)
            elif isinstance(message, TransformMessage) and message.device_name.startswith("TGT_"):
                half.send(TransformMessage("ACK_" + message.device_name[4:], message.matrix_lps))

        half.add_listener(ack_only)
        link = RobotLink("127.0.0.1", half.port, timeout_s=0.3)
        try:
            assert link.connect(5)
            out = link.start_up()
            assert out.timed_out and "CURRENT_STATUS" in out.message
            assert out.waited_for == ("ACK_" + out.query_id, "CURRENT_STATUS")
            out = link.send_target(np.eye(4))
            assert out.timed_out and "TARGET" in out.message
            assert link.phase is W.UNDEFINED
        finally:
            link.close()


def test_answers_go_to_the_asking_client_and_motion_to_all(no_thread_leak):
    robot = make_robot(SpeedLimits(base_mm_s=100, angle_deg_s=100, insertion_mm_s=100))
    a = RobotLink("127.0.0.1", robot.port)
    b = RobotLink("127.0.0.1", robot.port)
    try:
        assert a.connect(5) and b.connect(5)
        b_positions = []
        b.add_position_listener(b_positions.append)
        drive_to(a, robot, W.TARGETING)
        assert b.phase is W.UNDEFINED  # a's answers were not sent to b
        assert b_positions == []
        ok(a.send_target(reachable_target(robot, calibration(), JointState(20, 10, 5, 5, 30))))
        ok(a.move_to_target(wait_arrival=True, timeout=5.0))
        time.sleep(0.1)
        assert len(b_positions) >= 2  # the CURRENT_POSITION stream reaches every client
        assert b.phase is W.MOVE_TO_TARGET  # it saw the STATUS MOVE_TO_TARGET broadcast
        # b can stop the robot too: any client may.
        ok(b.stop())
        assert robot.phase is W.STOP
    finally:
        a.close()
        b.close()
        robot.stop()


def test_port_taken_starts_nothing(no_thread_leak):
    first = make_robot()
    try:
        second = VirtualRobot(port=first.port)
        with pytest.raises(OSError):
            second.start()
        second.stop()  # harmless: nothing runs
    finally:
        first.stop()


def test_motion_follows_the_speed_limits_on_an_injected_clock(no_thread_leak):
    """With the robot's clock frozen and stepped by hand, positions are exact functions of time."""
    now = [1000.0]
    robot = VirtualRobot(clock=lambda: now[0]).start()  # default, realistic speeds
    link = RobotLink("127.0.0.1", robot.port)
    try:
        assert link.connect(5)
        drive_to(link, robot, W.TARGETING)
        goal = JointState(16.0, -8.0, 10.0, -5.0, 40.0)
        ok(link.send_target(reachable_target(robot, calibration(), goal)))
        ok(link.move_to_target())
        time.sleep(0.05)  # the motion thread ticks, but the robot's time stands still
        assert robot.joints == JointState()
        # 8 mm/s and 10 deg/s: the 16 mm base move is the slowest, so the move takes 2 s.
        now[0] += 1.0
        half = robot.joints
        assert np.allclose(half.as_array(), [8.0, -4.0, 5.0, -2.5, 0.0], atol=1e-4)
        assert half.depth_mm == 0.0  # MOVE_TO_TARGET aligns the guide; it does not insert
        now[0] += 1.0
        arrival = ok(link.wait_for_arrival(timeout=5.0))
        assert arrival.code == Code.OK
        assert np.allclose(robot.joints.as_array(), goal.with_depth(0.0).as_array(), atol=1e-4)
        # Insertion at 5 mm/s: 40 mm in 8 s.
        started = robot.insert_to_target()
        assert started.started and started.duration_s == pytest.approx(8.0, abs=1e-4)
        now[0] += 4.0
        assert robot.needle().depth_mm == pytest.approx(20.0, abs=1e-4)
        ok(link.emergency())
        now[0] += 10.0
        assert robot.needle().depth_mm == pytest.approx(20.0, abs=1e-4)  # halted
    finally:
        link.close()
        robot.stop()


def test_phase_is_forgotten_when_the_link_drops(no_thread_leak):
    robot = make_robot()
    link = RobotLink("127.0.0.1", robot.port)
    phases = []
    link.add_phase_listener(phases.append)
    try:
        assert link.connect(5)
        ok(link.start_up())
        assert link.phase is W.START_UP
        robot.stop()
        deadline = time.monotonic() + 5
        while link.phase is not W.UNDEFINED and time.monotonic() < deadline:
            time.sleep(0.02)
        assert link.phase is W.UNDEFINED
        assert phases[:2] == [W.START_UP, W.UNDEFINED]
    finally:
        link.close()
        robot.stop()
