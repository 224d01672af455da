"""``navapp sim-robot``: a real subprocess served until SIGINT, and bad arguments."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from navapp.cli import main
from navapp.robot.link import RobotLink
from navapp.robot.protocol import Workphase


def _port_from(proc: subprocess.Popen, pattern: str) -> tuple[int, list[str]]:
    lines: list[str] = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(pattern, line)
        if m:
            return int(m.group(1)), lines
    raise AssertionError("no port announced:\n" + "".join(lines))


def test_sim_robot_subprocess_serves_until_interrupted(no_thread_leak):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "navapp", "sim-robot", "--port", "0"],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        port, _ = _port_from(proc, r"virtual robot on 127\.0\.0\.1:(\d+)")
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
