"""Scanner bridge: reslicing, needle void, plane scheduling, and ScannerLink <-> SimulatedScanner
over real sockets on 127.0.0.1 (sequence playback, plane control, start/stop, needle visible)."""

from __future__ import annotations

import itertools
import struct
import time

import numpy as np
import pytest
from link_helpers import wait_frame_at

from navapp.geometry import PlaneGeometry, lps_to_ras, normalize
from navapp.igtl.codec import HEADER_SIZE, encode
from navapp.igtl.connection import IgtlClient
from navapp.igtl.messages import StringMessage, TransformMessage
from navapp.imaging.volume import Volume
from navapp.robot.kinematics import NeedleGuideKinematics, SpeedLimits
from navapp.robot.link import RobotLink
from navapp.robot.virtual_robot import VirtualRobot
from navapp.scanner import (
    NeedleSegment,
    PlaneScheduler,
    ScannerLink,
    SimulatedScanner,
    paint_needle,
    plane_from_matrix,
    plane_matrix,
    plane_matrix_from_wire,
    plane_transform_for_wire,
    reslice,
)
from navapp.sequence import Frame, KinematicFrame, Kinematics, TrackingSequence, write_sequence


def linear_volume() -> tuple[Volume, np.ndarray, float]:
    """A volume whose value is a linear function of LPS (trilinear sampling is exact on it)."""
    shape = (30, 40, 50)  # k, j, i
    affine = np.array(
        [
            [1.2, 0.1, 0.0, -30.0],
            [0.0, 1.1, 0.2, -20.0],
            [0.1, 0.0, 1.5, -25.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    k, j, i = np.indices(shape, dtype=np.float64)
    ijk = np.stack([i, j, k], axis=-1)
    lps = ijk @ affine[:3, :3].T + affine[:3, 3]
    coef = np.array([2.0, -1.0, 0.5])
    values = (lps @ coef + 500.0).astype(np.float32)
    return Volume(values, affine), coef, 500.0


def oblique_plane(centre, rows=40, cols=50, spacing=(0.7, 0.9)) -> PlaneGeometry:
    row_dir = normalize([0.8, 0.5, 0.3])
    col_dir = normalize(np.cross([0.1, -0.4, 0.9], row_dir))
    return PlaneGeometry.from_centre(centre, row_dir, col_dir, spacing, rows, cols)


# ---------------------------------------------------------------- pure parts
def test_reslice_is_exact_on_a_linear_volume():
    vol, coef, offset = linear_volume()
    plane = oblique_plane(vol.center_lps)
    img = reslice(vol, plane)
    assert img.shape == plane.shape and img.dtype == np.float32
    c, r = np.meshgrid(np.arange(plane.columns), np.arange(plane.rows))
    lps = plane.pixel_to_patient(np.column_stack([c.ravel(), r.ravel()]))
    expected = (lps @ coef + offset).reshape(plane.shape)
    assert np.allclose(img, expected, atol=1e-2)


def test_reslice_outside_is_background():
    vol, _, _ = linear_volume()
    far = oblique_plane(vol.center_lps + np.array([500.0, 0, 0]))
    assert np.all(reslice(vol, far, outside=-7.0) == -7.0)


def test_reslice_axis_aligned_plane_equals_a_voxel_slice():
    voxels = np.random.default_rng(1).random((6, 7, 8)).astype(np.float32)
    vol = Volume(voxels, np.diag([2.0, 3.0, 4.0, 1.0]))
    plane = PlaneGeometry([0, 0, 8.0], [1, 0, 0], [0, 1, 0], (3.0, 2.0), 7, 8)
    assert np.allclose(reslice(vol, plane), voxels[2], atol=1e-6)


def test_paint_needle_in_plane_line_ends_at_the_tip():
    plane = PlaneGeometry([0, 0, 0], [1, 0, 0], [0, 1, 0], (1.0, 1.0), 60, 80)
    img = np.full(plane.shape, 1000.0, dtype=np.float32)
    needle = NeedleSegment(np.array([10.0, 30.0, 0.0]), np.array([50.0, 30.0, 0.0]), 1.0)
    out = paint_needle(img, plane, needle)
    assert out[30, 20] < 100 and out[30, 49] < 100  # on the shaft, at the tip
    assert out[30, 55] == 1000 and out[40, 30] == 1000  # past the tip, off the shaft
    assert img[30, 20] == 1000  # the input is untouched


def test_paint_needle_through_the_plane_is_a_dot():
    plane = PlaneGeometry([0, 0, 0], [1, 0, 0], [0, 1, 0], (1.0, 1.0), 40, 40)
    img = np.full(plane.shape, 800.0, dtype=np.float32)
    needle = NeedleSegment(np.array([20.0, 20.0, -30.0]), np.array([20.0, 20.0, 10.0]), 1.2)
    out = paint_needle(img, plane, needle)
    dark = np.argwhere(out < 400)
    assert len(dark) > 0
    assert np.all(np.abs(dark - [20, 20]).max(axis=1) <= 3)
    # A needle that stops short of the plane leaves it untouched.
    short = NeedleSegment(np.array([20.0, 20.0, -30.0]), np.array([20.0, 20.0, -10.0]), 1.2)
    assert np.array_equal(paint_needle(img, plane, short), img)


def test_plane_scheduler_one_change_per_interval():
    s = PlaneScheduler(0.1)
    assert s.offer("a", 0.0) == "a"
    assert s.offer("b", 0.02) is None
    assert s.offer("c", 0.05) is None
    assert s.next_due_in(0.05) == pytest.approx(0.05)
    assert s.due(0.09) is None
    assert s.due(0.10) == "c"  # the latest wins, "b" is never applied
    assert s.due(0.5) is None and s.next_due_in(0.5) is None
    assert s.offer("d", 0.5) == "d"


def test_plane_transform_carries_true_ras_directions_on_the_wire():
    plane = oblique_plane([10.0, -20.0, 30.0])
    m = plane_matrix(plane)
    wire = encode(TransformMessage("PLANE_0", plane_transform_for_wire(m)))
    values = np.array(struct.unpack(">12f", wire[HEADER_SIZE : HEADER_SIZE + 48]))
    assert np.allclose(values[0:3], lps_to_ras(plane.row_direction), atol=1e-6)
    assert np.allclose(values[3:6], lps_to_ras(plane.column_direction), atol=1e-6)
    assert np.allclose(values[6:9], lps_to_ras(plane.normal), atol=1e-6)
    assert np.allclose(values[9:12], lps_to_ras(plane.centre), atol=1e-4)
    back = plane_from_matrix(
        plane_matrix_from_wire(plane_transform_for_wire(m)), 40, 50, (0.7, 0.9)
    )
    assert np.allclose(back.origin, plane.origin) and np.allclose(back.rotation, plane.rotation)


# ------------------------------------------------------------- over sockets
@pytest.fixture
def recorded(tmp_path):
    """A navapp-sequence/1 folder of 6 frames with different oblique planes, as DICOM."""
    frames = []
    rng = np.random.default_rng(7)
    for n in range(6):
        plane = oblique_plane([n * 3.0, -n * 1.0, 2.0 * n], rows=32 + n, cols=40)
        pixels = rng.integers(0, 4000, size=plane.shape).astype(np.float32)
        frames.append(Frame(pixels, plane, instance=n + 1))
    kin = Kinematics(
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        1.2,
        None,
        tuple(KinematicFrame(f.instance, 2.0 * f.instance) for f in frames),
    )
    folder = write_sequence(tmp_path / "seq", frames[::-1], kin)
    return folder, frames


def test_sequence_playback_order_and_geometry(no_thread_leak, recorded):
    folder, frames = recorded
    seq = TrackingSequence.open(folder)
    with SimulatedScanner(sequence=seq.frames(), rate_hz=50.0, loop=False) as scanner:
        link = ScannerLink("127.0.0.1", scanner.port)
        try:
            assert link.connect(5)
            assert link.wait_frame(0.2) is None  # nothing before START_SEQUENCE
            assert link.start_sequence().accepted
            got = [link.wait_frame(5.0) for _ in frames]
            assert all(g is not None for g in got)
            for g, f in zip(got, frames, strict=True):
                assert g.pixels.dtype == np.float32
                assert np.allclose(g.pixels, f.pixels, atol=0.5)
                assert np.allclose(g.geometry.origin, f.geometry.origin, atol=1e-3)
                assert np.allclose(g.geometry.rotation, f.geometry.rotation, atol=1e-5)
                assert np.allclose(g.geometry.pixel_spacing, f.geometry.pixel_spacing, atol=1e-5)
            assert [g.instance for g in got] == list(range(1, 7))
            assert link.wait_frame(0.3) is None  # loop=False: the sequence ended
            time.sleep(0.05)
            stamps = link.image_timestamps
            assert len(stamps) == 6 and stamps == sorted(stamps)
            assert stamps[0] == pytest.approx(got[0].time_s, abs=1e-3)
        finally:
            link.close()


def test_start_stop_and_commands_by_text(no_thread_leak):
    vol, _, _ = linear_volume()
    with SimulatedScanner(volume=vol, rate_hz=40.0, image_size=(32, 32)) as scanner:
        link = ScannerLink("127.0.0.1", scanner.port)
        try:
            assert link.connect(5)
            assert link.start_up().accepted
            assert link.wait_frame(0.2) is None
            assert link.start_sequence().accepted
            assert link.wait_frame(2.0) is not None
            assert scanner.streaming
            out = link.stop_sequence()
            assert out.accepted
            time.sleep(0.1)
            link.clear_frames()
            count = link.frames_received
            assert link.wait_frame(0.3) is None
            assert link.frames_received == count
            assert not scanner.streaming
        finally:
            link.close()
        # The bridge acts on the text whatever the device name.
        with IgtlClient("127.0.0.1", scanner.port, stale_after_s=None) as raw:
            raw.send(StringMessage("SCAN", "START_SEQUENCE"))
            ack = raw.wait_for("ACK_SCAN", 2.0)
            assert ack is not None and ack.text == "START_SEQUENCE"
            assert raw.wait_for("IMAGE", 2.0) is not None
            assert raw.wait_for("IMAGE_TIMESTAMP", 2.0) is not None
            raw.send(StringMessage("CMD_9", "STOP_SEQUENCE"))
            assert raw.wait_for("ACK_9", 2.0).text == "STOP_SEQUENCE"
        assert [t for _, t in scanner.commands()][-2:] == ["START_SEQUENCE", "STOP_SEQUENCE"]


def test_plane_change_is_applied_and_rate_limited(no_thread_leak):
    vol, _, _ = linear_volume()
    with SimulatedScanner(volume=vol, rate_hz=30.0, image_size=(24, 28)) as scanner:
        link = ScannerLink("127.0.0.1", scanner.port)
        try:
            assert link.connect(5)
            target = oblique_plane(vol.center_lps + np.array([3.0, -2.0, 1.0]))
            assert link.send_plane(target)
            deadline = time.monotonic() + 5
            while not scanner.applied_planes() and time.monotonic() < deadline:
                time.sleep(0.01)
            assert link.start_sequence().accepted
            frame = link.wait_frame(2.0)
            expected = plane_from_matrix(plane_matrix(target), 24, 28, (1.0, 1.0))
            assert np.allclose(frame.geometry.centre, expected.centre, atol=1e-3)
            assert np.allclose(frame.geometry.rotation, expected.rotation, atol=1e-5)
            assert np.allclose(frame.pixels, np.rint(reslice(vol, frame.geometry)), atol=1.0)
            # A burst of plane changes: at most one applied per 100 ms, the latest wins.
            burst = [
                oblique_plane(vol.center_lps + np.array([float(n), 0.0, 0.0])) for n in range(6)
            ]
            for p in burst:
                assert link.send_plane(p, index=1)
            deadline = time.monotonic() + 5
            last = burst[-1].centre
            while time.monotonic() < deadline:
                applied = scanner.applied_planes()
                if np.allclose(applied[-1][1].centre, last, atol=1e-3):
                    break
                time.sleep(0.02)
            applied = scanner.applied_planes()
            assert np.allclose(applied[-1][1].centre, last, atol=1e-3)
            assert applied[-1][2] == "PLANE_1"
            times = [t for t, _, _ in applied]
            assert all(b - a >= 0.1 - 1e-9 for a, b in itertools.pairwise(times))
            assert len(applied) < 1 + len(burst)  # some of the burst were superseded
        finally:
            link.close()


def test_needle_of_the_virtual_robot_is_visible_at_the_projected_tip(no_thread_leak):
    from navapp.imaging.phantom import make_phantom

    vol = make_phantom()
    kin = NeedleGuideKinematics(speeds=SpeedLimits(200.0, 200.0, 200.0))
    robot = VirtualRobot(kinematics=kin).start()
    entry = np.array([10.0, 5.0, -35.0])
    direction = normalize([0.0, 0.3, 1.0])
    scanner = SimulatedScanner(
        volume=vol, rate_hz=20.0, needle_source=robot.needle, image_size=(128, 128)
    ).start()
    rlink = RobotLink("127.0.0.1", robot.port)
    slink = ScannerLink("127.0.0.1", scanner.port)
    try:
        assert rlink.connect(5) and slink.connect(5)
        for step in (rlink.start_up, rlink.calibration):
            assert step().accepted
        clb = kin.calibration_for_entry(entry, direction, standoff_mm=5.0)
        assert rlink.send_calibration(clb).accepted
        assert rlink.manual().accepted
        assert robot.insert(40.0, 200.0).started
        assert robot.wait_until_still(5.0)
        needle = robot.needle()
        tip = needle.tip_lps
        assert np.allclose(tip, entry + 35.0 * direction, atol=1e-6)
        # A scan plane containing the needle, centred 10 mm before the tip.
        col_dir = normalize(np.cross(direction, [1.0, 0.0, 0.0]))
        plane = PlaneGeometry.from_centre(
            tip - 10.0 * direction, direction, col_dir, (1.0, 1.0), 128, 128
        )
        assert slink.send_plane(plane)
        assert slink.start_sequence().accepted
        frame = wait_frame_at(slink, plane.centre, atol=1e-3, timeout=5)
        assert frame is not None
        plain = reslice(vol, frame.geometry)
        (tip_px,), _ = frame.geometry.patient_to_pixel(tip)
        (shaft_px,), _ = frame.geometry.patient_to_pixel(tip - 5.0 * direction)
        (ahead_px,), _ = frame.geometry.patient_to_pixel(tip + 6.0 * direction)

        def value(img, px):
            return float(img[round(float(px[1])), round(float(px[0]))])

        assert value(plain, shaft_px) > 300  # tissue is bright there without the needle
        assert value(frame.pixels, shaft_px) < 0.2 * value(plain, shaft_px)
        assert value(frame.pixels, tip_px) < 0.2 * value(plain, tip_px)
        assert value(frame.pixels, ahead_px) == pytest.approx(round(value(plain, ahead_px)), abs=1)
    finally:
        slink.close()
        rlink.close()
        scanner.stop()
        robot.stop()


def test_constructor_validation():
    vol, _, _ = linear_volume()
    with pytest.raises(ValueError):
        SimulatedScanner()
    with pytest.raises(ValueError):
        SimulatedScanner(volume=vol, sequence=[])
    with pytest.raises(ValueError):
        SimulatedScanner(volume=vol, rate_hz=0)


def test_rician_noise_option():
    vol, _, _ = linear_volume()
    plane = oblique_plane(vol.center_lps)
    clean = SimulatedScanner(volume=vol, initial_plane=plane)
    noisy = SimulatedScanner(volume=vol, initial_plane=plane, noise_sigma=20.0, seed=3)
    a, b = clean.frame_now().pixels, noisy.frame_now().pixels
    diff = b - a
    assert 10.0 < float(np.std(diff)) < 30.0  # about sigma on a bright image
    assert abs(float(np.mean(diff))) < 5.0
    again = SimulatedScanner(volume=vol, initial_plane=plane, noise_sigma=20.0, seed=3)
    assert np.array_equal(again.frame_now().pixels, b)  # seeded
    with pytest.raises(ValueError):
        SimulatedScanner(volume=vol, noise_sigma=-1.0)
