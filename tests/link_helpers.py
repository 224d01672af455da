"""Helpers for the link tests (igtl, robot, scanner): polling, ``navapp`` sub-processes, frames."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np


def wait_until(cond, timeout: float = 5.0, step: float = 0.01) -> bool:
    """Poll ``cond()`` every ``step`` s until it is true or ``timeout`` s pass; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step)
    return cond()


def start_navapp(*argv: str) -> subprocess.Popen:
    """``python -m navapp <argv>`` with stderr piped (text, unbuffered) for its log lines."""
    return subprocess.Popen(
        [sys.executable, "-m", "navapp", *argv],
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def announced_port(proc: subprocess.Popen, pattern: str, timeout: float = 60.0) -> int:
    """The port in the first stderr line matching ``pattern`` (one group); fails after ``timeout`` s."""
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(pattern, line)
        if m:
            return int(m.group(1))
    raise AssertionError("no port announced:\n" + "".join(lines))


def wait_frame_at(link, centre_lps, atol: float, timeout: float):
    """The first frame from ``link`` (a ScannerLink) whose plane centre is ``centre_lps``
    within ``atol`` mm, waiting up to ``timeout`` s; None when none came."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        f = link.wait_frame(1.0)
        if f is not None and np.allclose(f.geometry.centre, centre_lps, atol=atol):
            return f
    return None
