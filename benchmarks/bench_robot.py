"""Robot and scanner link benchmark, with peers measured in the same run.

1. BRP workphase request, navigation to robot and back on loopback:
   ``RobotLink.request_phase`` against an in-process ``VirtualRobot`` (STRING
   ``CMD_<id>`` -> STRING ``ACK_<id>``, STATUS ``CURRENT_STATUS``, STATUS ``<PHASE>``),
   time until the last answer is in the link's hands. Peer: the same three-answer
   exchange over pyigtl's client and server (STRING answers: pyigtl cannot receive
   STATUS), the server created on the main thread as pyigtl requires.
2. Position poll: ``RobotLink.poll_position`` (STRING CURRENT_POSITION -> TRANSFORM).
3. Reslicing a 256x256 oblique frame from the demo phantom: navapp's numpy
   trilinear ``reslice`` against VTK's ``vtkImageReslice`` (linear) on the same data.

Usage: ``python benchmarks/bench_robot.py [--quick]``; prints a markdown table and
writes ``benchmarks/results/robot.json``.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import pyigtl_string_exchange, summarise, write_results  # noqa: E402

from navapp.geometry import PlaneGeometry, normalize  # noqa: E402
from navapp.imaging.phantom import make_phantom  # noqa: E402
from navapp.robot.link import RobotLink  # noqa: E402
from navapp.robot.virtual_robot import VirtualRobot  # noqa: E402
from navapp.scanner import reslice  # noqa: E402


# ------------------------------------------------------------------- robot
def navapp_phase_and_poll(n: int) -> tuple[dict, dict]:
    robot = VirtualRobot().start()
    link = RobotLink("127.0.0.1", robot.port, stale_after_s=None)
    phase, poll = [], []
    try:
        assert link.connect(5.0)
        for i in range(n + 20):
            t0 = time.perf_counter()
            out = link.start_up()  # START_UP -> START_UP is always allowed
            dt = time.perf_counter() - t0
            assert out.accepted, out.describe()
            if i >= 20:
                phase.append(dt)
        for i in range(n + 20):
            t0 = time.perf_counter()
            out = link.poll_position()
            dt = time.perf_counter() - t0
            assert out.accepted, out.describe()
            if i >= 20:
                poll.append(dt)
    finally:
        link.close()
        robot.stop()
    return summarise(phase), summarise(poll)


def navapp_emergency_while_moving(n: int) -> dict:
    """EMERGENCY round trip (ACK + CURRENT_STATUS) sent while the robot moves.

    The robot halts on the socket reader thread before it answers, so this bounds
    the time from the user's click to motors off, loopback included.
    """
    from navapp.robot.kinematics import JointState

    robot = VirtualRobot().start()
    link = RobotLink("127.0.0.1", robot.port, stale_after_s=None)
    samples = []
    try:
        assert link.connect(5.0)
        for step in (link.start_up, link.calibration):
            assert step().accepted
        assert link.send_calibration(np.eye(4)).accepted
        assert link.planning().accepted and link.targeting().accepted
        far = robot.kinematics.forward(JointState(45.0, -45.0, 25.0, 25.0, 50.0))
        assert link.send_target(far).accepted
        for _ in range(n):
            assert link.move_to_target().accepted  # from TARGETING, then back from EMERGENCY
            time.sleep(0.02)
            assert robot.snapshot().moving
            t0 = time.perf_counter()
            out = link.emergency()
            samples.append(time.perf_counter() - t0)
            assert out.accepted and not robot.snapshot().moving
    finally:
        link.close()
        robot.stop()
    return summarise(samples)


def pyigtl_phase(n: int) -> dict:
    return pyigtl_string_exchange(n, "START_UP", ("ACK", "CURRENT_STATUS", "PHASE"))


# ----------------------------------------------------------------- reslice
def oblique_plane(centre) -> PlaneGeometry:
    row = normalize([0.9, 0.3, 0.2])
    col = normalize(np.cross([0.1, -0.3, 1.0], row))
    return PlaneGeometry.from_centre(centre, row, col, (0.75, 0.75), 256, 256)


def navapp_reslice(volume, plane, n: int) -> tuple[dict, np.ndarray]:
    samples, img = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        img = reslice(volume, plane)
        samples.append(time.perf_counter() - t0)
    return summarise(samples), img


def vtk_reslice(volume, plane, n: int) -> tuple[dict, np.ndarray]:
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkCommonMath import vtkMatrix4x4
    from vtkmodules.vtkImagingCore import vtkImageReslice

    nk, nj, ni = volume.shape
    image = vtkImageData()
    image.SetDimensions(ni, nj, nk)
    image.GetPointData().SetScalars(numpy_to_vtk(volume.voxels.ravel(), deep=True))
    # Work in voxel index space: axes = plane axes expressed in ijk.
    lps_to_ijk = volume.lps_to_ijk
    rows, cols = plane.shape
    m = np.eye(4)
    sr, sc = plane.pixel_spacing
    m[:3, 0] = lps_to_ijk[:3, :3] @ (plane.row_direction * sc)
    m[:3, 1] = lps_to_ijk[:3, :3] @ (plane.column_direction * sr)
    m[:3, 2] = lps_to_ijk[:3, :3] @ plane.normal
    m[:3, 3] = lps_to_ijk[:3, :3] @ plane.origin + lps_to_ijk[:3, 3]
    axes = vtkMatrix4x4()
    for r in range(4):
        for c in range(4):
            axes.SetElement(r, c, m[r, c])
    rs = vtkImageReslice()
    rs.SetInputData(image)
    rs.SetResliceAxes(axes)
    rs.SetOutputDimensionality(2)
    rs.SetOutputSpacing(1.0, 1.0, 1.0)
    rs.SetOutputOrigin(0.0, 0.0, 0.0)
    rs.SetOutputExtent(0, cols - 1, 0, rows - 1, 0, 0)
    rs.SetInterpolationModeToLinear()
    samples = []
    for _ in range(n):
        rs.Modified()
        t0 = time.perf_counter()
        rs.Update()
        samples.append(time.perf_counter() - t0)
    out = vtk_to_numpy(rs.GetOutput().GetPointData().GetScalars()).reshape(rows, cols)
    return summarise(samples), out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    n = 50 if args.quick else 300
    n_img = 10 if args.quick else 40

    phase, poll = navapp_phase_and_poll(n)
    emergency = navapp_emergency_while_moving(20 if args.quick else 60)
    peer_phase = pyigtl_phase(max(20, n // 3))
    volume = make_phantom()
    plane = oblique_plane(volume.center_lps + np.array([5.0, -3.0, 2.0]))
    ours, img = navapp_reslice(volume, plane, n_img)
    theirs, vimg = vtk_reslice(volume, plane, n_img)
    inside = img > 0
    max_diff = float(np.max(np.abs(img[inside] - vimg[inside]))) if inside.any() else 0.0

    rows = [
        ("BRP phase request (3 answers), median ms", phase, peer_phase, "pyigtl"),
        ("position poll, median ms", poll, peer_phase, "pyigtl phase exchange"),
        (
            "EMERGENCY while moving (halted + 2 answers), median ms",
            emergency,
            peer_phase,
            "pyigtl phase exchange",
        ),
        ("reslice 256x256 oblique, median ms", ours, theirs, "vtkImageReslice"),
    ]
    print("| measurement | navapp | peer | peer name | navapp / peer |")
    print("|---|---|---|---|---|")
    for name, a, b, peer in rows:
        ratio = a["median_ms"] / b["median_ms"]
        print(f"| {name} | {a['median_ms']:.3f} | {b['median_ms']:.3f} | {peer} | {ratio:.3f} |")
    print(f"\nreslice agreement inside the volume: max |navapp - vtk| = {max_diff:.3g}")

    result = {
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0],
        },
        "phase_request": {"navapp": phase, "pyigtl": peer_phase},
        "position_poll": {"navapp": poll},
        "emergency_while_moving": {"navapp": emergency},
        "reslice_256": {"navapp": ours, "vtk": theirs, "max_abs_difference": max_diff},
        "quick": args.quick,
    }
    write_results(ROOT / "benchmarks" / "results" / "robot.json", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
