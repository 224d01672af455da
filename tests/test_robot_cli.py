"""``navapp sim-robot``: a real subprocess served until SIGINT, and bad arguments."""

from __future__ import annotations

import signal
import threading

import pytest
from link_helpers import announced_port, start_navapp

from navapp.cli import main
from navapp.robot.link import RobotLink
from navapp.robot.protocol import Workphase


def test_sim_robot_subprocess_serves_until_interrupted(no_thread_leak):
    proc = start_navapp("sim-robot", "--port", "0")
    try:
        port = announced_port(proc, r"virtual robot on 127\.0\.0\.1:(\d+)", timeout=30)
        link = RobotLink("127.0.0.1", port)
        try:
            assert link.connect(5)
            out = link.start_up()
            assert out.accepted and out.phase is Workphase.START_UP
        finally:
            link.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0
        assert "START_UP" in err and "navapp sim-robot: stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_sim_robot_in_process_stops_on_request(no_thread_leak):
    from navapp.cli import build_parser
    from navapp.commands.links import run_sim_robot

    args = build_parser().parse_args(["sim-robot", "--port", "0", "--speed-scale", "2"])
    stop = threading.Event()
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("rc", run_sim_robot(args, stop)))
    t.start()
    stop.set()
    t.join(10)
    assert result["rc"] == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["sim-robot", "--port", "70000"],
        ["sim-robot", "--port", "0", "--speed-scale", "0"],
    ],
)
def test_sim_robot_bad_arguments_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "navapp: error:" in capsys.readouterr().err


def test_sim_robot_port_in_use_exit_2(capsys):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        assert main(["sim-robot", "--port", str(s.getsockname()[1])]) == 2
        assert "cannot listen" in capsys.readouterr().err
    finally:
        s.close()
