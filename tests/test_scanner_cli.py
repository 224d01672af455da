"""``navapp sim-scanner``: a real subprocess streaming the demo volume, and bad arguments."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from navapp.cli import main
from navapp.scanner import ScannerLink


def test_sim_scanner_subprocess_streams_until_interrupted(no_thread_leak, tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "navapp",
            "sim-scanner",
            "--volume",
            "demo",
            "--port",
            "0",
            "--rate",
            "20",
            "--size",
            "64",
            "64",
        ],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        lines = []
        port = None
        deadline = time.monotonic() + 60
        while port is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"scanner bridge on 127\.0\.0\.1:(\d+)", line)
            if m:
                port = int(m.group(1))
        assert port is not None, "".join(lines)
        link = ScannerLink("127.0.0.1", port)
        try:
            assert link.connect(5)
            assert link.start_sequence().accepted
            frame = link.wait_frame(5.0)
            assert frame is not None and frame.pixels.shape == (64, 64)
            assert frame.pixels.max() > 100  # the phantom, not an empty slice
            assert link.stop_sequence().accepted
        finally:
            link.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0
        assert "START_SEQUENCE" in err and "stopped after" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["sim-scanner", "--sequence", "/no/such/folder"], "not a sequence folder"),
        (["sim-scanner", "--volume", "/no/such.nrrd", "--port", "0"], "no/such.nrrd"),
        (["sim-scanner", "--volume", "demo", "--rate", "0"], "--rate"),
        (["sim-scanner", "--volume", "demo", "--robot", "nohost"], "HOST:PORT"),
    ],
)
def test_sim_scanner_bad_arguments_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err
