"""``navapp sim-scanner``: a real subprocess streaming the demo volume, and bad arguments."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
from link_helpers import announced_port, start_navapp, wait_frame_at

from navapp.cli import main
from navapp.scanner import ScannerLink


def test_sim_scanner_subprocess_streams_until_interrupted(no_thread_leak, tmp_path):
    proc = start_navapp(
        "sim-scanner", "--volume", "demo", "--port", "0", "--rate", "20", "--size", "64", "64"
    )
    try:
        port = announced_port(proc, r"scanner bridge on 127\.0\.0\.1:(\d+)")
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


def _drain(proc: subprocess.Popen) -> None:
    import threading

    threading.Thread(target=proc.stderr.read, daemon=True).start()


def test_sim_robot_and_sim_scanner_processes_show_the_inserted_needle(no_thread_leak):
    """The whole loop across processes: robot moves and inserts, the scanner paints it."""
    import numpy as np

    from navapp.geometry import PlaneGeometry, normalize
    from navapp.imaging.phantom import load_demo_volume
    from navapp.robot.kinematics import NeedleGuideKinematics
    from navapp.robot.link import RobotLink
    from navapp.scanner import reslice

    volume = load_demo_volume()  # written once into the test cache, shared with the child
    robot = start_navapp("sim-robot", "--port", "0", "--speed-scale", "20", "--auto-insert", "100")
    scanner = None
    try:
        robot_port = announced_port(robot, r"virtual robot on 127\.0\.0\.1:(\d+)")
        _drain(robot)
        scanner = start_navapp(
            "sim-scanner",
            "--volume",
            "demo",
            "--port",
            "0",
            "--rate",
            "20",
            "--size",
            "96",
            "96",
            "--robot",
            f"127.0.0.1:{robot_port}",
        )
        scanner_port = announced_port(scanner, r"scanner bridge on 127\.0\.0\.1:(\d+)")
        _drain(scanner)

        kin = NeedleGuideKinematics()
        entry = np.array([-8.0, 6.0, -30.0])
        direction = normalize([0.2, 0.0, 1.0])
        clb = kin.calibration_for_entry(entry, direction, standoff_mm=5.0)
        target = clb.copy()
        target[:3, 3] = entry + 30.0 * direction
        rlink = RobotLink("127.0.0.1", robot_port)
        slink = ScannerLink("127.0.0.1", scanner_port)
        try:
            assert rlink.connect(5) and slink.connect(5)
            for step in (rlink.start_up, rlink.calibration):
                assert step().accepted
            assert rlink.send_calibration(clb).accepted
            assert rlink.planning().accepted and rlink.targeting().accepted
            assert rlink.send_target(target).accepted
            assert rlink.move_to_target(wait_arrival=True, timeout=10.0).accepted
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                out = rlink.poll_position()
                pos = rlink.position
                if out.accepted and pos.reached_target and pos.insertion_depth_mm > 34.9:
                    break
                time.sleep(0.05)
            assert rlink.position.reached_target, rlink.position
            tip = rlink.position.tip_lps
            assert np.allclose(tip, target[:3, 3], atol=1e-2)
            col = normalize(np.cross(direction, [0.0, 1.0, 0.0]))
            plane = PlaneGeometry.from_centre(
                tip - 10 * direction, direction, col, (1.0, 1.0), 96, 96
            )
            assert slink.send_plane(plane)
            assert slink.start_sequence().accepted
            frame = wait_frame_at(slink, plane.centre, atol=1e-2, timeout=10)
            assert frame is not None
            plain = reslice(volume, frame.geometry)
            (px,), _ = frame.geometry.patient_to_pixel(tip - 4.0 * direction)
            c, r = round(float(px[0])), round(float(px[1]))
            assert plain[r, c] > 300
            assert frame.pixels[r, c] < 0.2 * plain[r, c]
            assert slink.stop_sequence().accepted
        finally:
            slink.close()
            rlink.close()
        for proc in (scanner, robot):
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=20)
            assert proc.returncode == 0
    finally:
        for proc in (scanner, robot):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
