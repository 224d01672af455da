"""The BRP link against programs built on the OpenIGTLink reference library, both ways.

Two small C++ programs (tests/igtl_peers/brp_navigation.cxx and brp_robot.cxx,
compiled into a temporary folder with g++ against ``libopenigtlink-dev``):

- ``brp_navigation`` plays the navigation side from a script against the
  :class:`VirtualRobot`: it sends STRING and TRANSFORM messages packed by the reference
  library and prints every answer after checking its CRC with the reference
  unpacker; the test checks the answers' order, codes, error names and RAS matrices.
- ``brp_robot`` is a minimal robot (it accepts everything) answering as the protocol
  promises; :class:`RobotLink` drives it and must read its reference-packed answers
  (outcomes, REACHABLE_TARGET and CURRENT_POSITION converted from RAS).

Skipped, with the reason, when g++ or the library is missing.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from igtl_peers.peers import Program, build, free_port

from navapp.geometry import make_rigid, matrix_lps_to_ras, orthonormal_frame
from navapp.robot.kinematics import JointState
from navapp.robot.link import RobotLink
from navapp.robot.protocol import Code, Workphase
from navapp.robot.virtual_robot import VirtualRobot

pytestmark = pytest.mark.interop


@pytest.fixture(scope="module")
def brp_client() -> Path:
    return build("brp_navigation.cxx")


@pytest.fixture(scope="module")
def brp_robot() -> Path:
    return build("brp_robot.cxx")


def _wire(matrix_ras: np.ndarray) -> str:
    """12 numbers: rotation columns then translation, as the TRANSFORM body orders them."""
    m = np.asarray(matrix_ras, dtype=np.float64)
    return " ".join(f"{v:.9g}" for v in [*m[:3, 0], *m[:3, 1], *m[:3, 2], *m[:3, 3]])


def _run(exe: Path, port: int, script: list[str]) -> list[str]:
    done = subprocess.run(
        [str(exe), "127.0.0.1", str(port)],
        input="\n".join(script) + "\n",
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


def _answers(lines: list[str], device: str) -> list[list[str]]:
    """The received messages after ``SENT ... device`` up to the next SENT."""
    out, inside = [], False
    for line in lines:
        if line.startswith("SENT "):
            inside = line.split()[2] == device
            continue
        if inside:
            out.append(line.split(" ", 3) if line.startswith("RECV STRING") else line.split())
    return out


def _matrix(fields: list[str]) -> np.ndarray:
    return np.array([float(v) for v in fields[3:19]]).reshape(4, 4)


def test_reference_navigation_client_drives_the_virtual_robot(brp_client, no_thread_leak):
    robot = VirtualRobot().start()
    try:
        rot = orthonormal_frame([0.2, -0.1, 1.0], hint=[1.0, 0.2, 0.0])
        clb_lps = make_rigid(rot, [15.0, -10.0, -90.0])
        clb_ras = matrix_lps_to_ras(clb_lps)
        pose_lps = clb_lps @ robot.kinematics.forward(JointState(12.0, -8.0, 6.0, -9.0, 55.0))
        target_ras = matrix_lps_to_ras(pose_lps)
        far_ras = matrix_lps_to_ras(clb_lps @ robot.kinematics.forward(JointState(depth_mm=400)))
        skew = clb_ras.copy()
        skew[:3, 0] *= 1.02
        script = [
            "STRING CMD_000001 START_UP START_UP",
            "STRING CMD_000002 PLANNING CURRENT_STATUS",
            "STRING CMD_000003 CALIBRATION CALIBRATION",
            f"TRANSFORM CLB_000004 {_wire(skew)} CALIBRATION",
            f"TRANSFORM CLB_000005 {_wire(clb_ras)} CALIBRATION",
            "STRING CMD_000006 PLANNING PLANNING",
            "STRING CMD_000007 TARGETING TARGETING",
            f"TRANSFORM TGT_000008 {_wire(target_ras)} REACHABLE_TARGET",
            f"TRANSFORM TGT_000009 {_wire(far_ras)} TARGET",
            "STRING CURRENT_POSITION CURRENT_POSITION HAS_REACHED_TARGET",
            "STRING HELLO world ACK_HELLO",
        ]
        lines = _run(brp_client, robot.port, script)
        assert not [x for x in lines if x.startswith(("CRCFAIL", "TIMEOUT", "CLOSED"))], lines

        assert _answers(lines, "CMD_000001") == [
            ["RECV", "STRING", "ACK_000001", "START_UP"],
            ["RECV", "STATUS", "CURRENT_STATUS", "1", "0", "[START_UP]", "[]"],
            ["RECV", "STATUS", "START_UP", "1", "0", "[]", "[]"],
        ]
        refused = _answers(lines, "CMD_000002")
        assert refused[0] == ["RECV", "STRING", "ACK_000002", "PLANNING"]
        assert refused[1][2:6] == ["CURRENT_STATUS", "5", "0", "[START_UP]"]

        bad = _answers(lines, "CLB_000004")
        assert bad[0][2] == "ACK_000004"
        assert np.allclose(_matrix(bad[0]), skew, atol=1e-4)  # the echo
        assert bad[1][2:4] == ["CALIBRATION", "10"]
        good = _answers(lines, "CLB_000005")
        assert good[1][2:4] == ["CALIBRATION", "1"]
        assert np.allclose(robot.calibration_lps, clb_lps, atol=1e-5)

        target = _answers(lines, "TGT_000008")
        assert [a[2] for a in target] == ["ACK_000008", "TARGET", "REACHABLE_TARGET"]
        assert target[1][3] == "1"
        reach = _matrix(target[2])
        assert np.allclose(reach[:3, 3], target_ras[:3, 3], atol=1e-3)
        assert np.allclose(reach[:3, 2], target_ras[:3, 2], atol=1e-5)

        far = _answers(lines, "TGT_000009")
        assert [a[2] for a in far] == ["ACK_000009", "TARGET"]
        assert far[1][3] == "10"

        poll = _answers(lines, "CURRENT_POSITION")
        names = [a[2] for a in poll]
        assert names[-3:] == ["CURRENT_POSITION", "IS_IN_TARGETING_POS", "HAS_REACHED_TARGET"]
        home = matrix_lps_to_ras(clb_lps @ robot.kinematics.forward(JointState()))
        position = _matrix(poll[names.index("CURRENT_POSITION")])
        assert np.allclose(position[:3, 3], home[:3, 3], atol=1e-3)

        unknown = _answers(lines, "HELLO")
        assert unknown[0][2:4] == ["ACK_HELLO", "0"]
        assert robot.joints == JointState()  # nothing in that script moves the robot
    finally:
        robot.stop()


def test_robot_link_drives_a_reference_library_robot(brp_robot, no_thread_leak):
    import time

    port = free_port()
    peer = Program([str(brp_robot), str(port)])
    link = RobotLink("127.0.0.1", port, timeout_s=3.0)
    try:
        deadline = time.monotonic() + 10
        while not link.connect(0.5) and time.monotonic() < deadline:
            pass
        assert link.is_connected
        out = link.start_up()
        assert out.accepted and out.phase is Workphase.START_UP
        assert out.waited_for == ("ACK_" + out.query_id, "CURRENT_STATUS", "START_UP")
        assert link.calibration().accepted
        clb = make_rigid(orthonormal_frame([0.0, 0.3, 1.0]), [5.0, -6.0, 7.0])
        assert link.send_calibration(clb).accepted
        target = make_rigid(orthonormal_frame([0.2, -0.1, 1.0]), [10.0, 20.0, 30.0])
        out = link.send_target(target)
        assert out.accepted and out.code == Code.OK
        assert np.allclose(out.pose_lps, target, atol=1e-5)  # LPS -> RAS -> LPS
        out = link.poll_position()
        assert out.accepted
        tip_ras = np.array([[0, -1, 0, 11], [1, 0, 0, -22], [0, 0, 1, 33], [0, 0, 0, 1.0]])
        assert np.allclose(link.position.pose_lps, matrix_lps_to_ras(tip_ras), atol=1e-6)
        time.sleep(0.05)
        assert link.position.in_targeting_position is True
        assert link.position.reached_target is False
        assert link.send_needle_pose(target).accepted
        assert link.stop().accepted
    finally:
        link.close()
        peer.proc.wait(timeout=10)
        peer.stop()
    lines = peer.output()
    got = [x.split()[:3] for x in lines if x.startswith("GOT")]
    kinds = [g[2].split("_")[0] for g in got]
    assert kinds == ["CMD", "CMD", "CLB", "TGT", "CURRENT", "NPOS", "CMD"]
    texts = [x.split()[3] for x in lines if x.startswith("GOT STRING CMD_")]
    assert texts == ["START_UP", "CALIBRATION", "STOP"]
    # The calibration arrived in RAS on the wire.
    clb_line = next(x for x in lines if x.startswith("GOT TRANSFORM CLB_"))
    wire = np.array([float(v) for v in clb_line.split()[3:]]).reshape(3, 4)
    assert np.allclose(wire, matrix_lps_to_ras(clb)[:3], atol=1e-5)
