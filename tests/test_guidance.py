"""Live guidance: LiveTracker bookkeeping, and the whole loop on loopback sockets.

The loop test runs the real parts: the virtual robot (BRP over OpenIGTLink), the
simulated scanner reslicing the demo phantom in the plane of the needle and painting
the robot's needle, the navigation's RobotLink and ScannerLink, and the tracker.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from navapp.geometry import make_rigid, matrix_lps_to_ras, orthonormal_frame
from navapp.guidance import (
    NEEDLE_TIP_DEVICE,
    OVERLAY_NEEDLE,
    OVERLAY_UNCERTAINTY,
    GuidanceConfig,
    GuidanceLoop,
    GuidanceUpdate,
    GuidePose,
    LiveTracker,
    guide_exit_pose,
    needle_bend_direction,
    needle_pose_matrix,
    scan_plane_along,
    simulated_scanner_tracker_config,
    tip_uncertainty_text,
    tracking_overlay,
)
from navapp.igtl.messages import StringMessage, TransformMessage
from navapp.imaging import PhantomSpec
from navapp.imaging.phantom import make_phantom
from navapp.planning import Plan, demo_calibration_ras, demo_plan
from navapp.robot.link import RobotLink
from navapp.robot.virtual_robot import VirtualRobot
from navapp.scanner import NeedleSegment, ScannerLink, SimulatedScanner, paint_needle, reslice
from navapp.sequence import Frame
from navapp.tracking import TrackStatus

#: Tracked frames must put the tip this close (mm) to the virtual robot's true tip.
#: Measured on the loopback test below (1 mm pixels, 1.2 mm needle, Rician noise sigma
#: 40 on a ~700 signal, 20 mm at 5 mm/s, 10 frames/s): median 0.09 mm, max 0.27 mm over
#: three runs; 0.49 mm at most over a 30 mm insertion. The bound is one pixel. Without
#: the simulated void's tip offset (simulated_scanner_tracker_config) the error is 2.6 mm.
TIP_BOUND_MM = 1.0


@pytest.fixture(scope="module")
def phantom():
    return make_phantom()


def _pose(tip, direction) -> np.ndarray:
    return needle_pose_matrix(tip, direction)


# ------------------------------------------------------------ bookkeeping
def test_guide_pose_is_tip_minus_depth_along_the_axis():
    tracker = LiveTracker()
    d = np.array([0.0, 0.6, 0.8])
    entry = np.array([10.0, -5.0, 30.0])
    tracker.update_robot(_pose(entry + 12.0 * d, d), 12.0, time_s=100.0)
    guide = tracker.guide
    assert np.allclose(guide.entry_lps, entry)
    assert np.allclose(guide.direction_lps, d)
    assert tracker.depth_at() == pytest.approx(12.0)


def test_depth_is_interpolated_at_the_frame_time_and_a_moved_guide_starts_over():
    tracker = LiveTracker()
    d = np.array([0.0, 0.0, 1.0])
    entry = np.zeros(3)
    for t, depth in ((10.0, 5.0), (11.0, 10.0), (12.0, 20.0)):
        tracker.update_robot(_pose(entry + depth * d, d), depth, time_s=t)
    first = tracker.guide
    assert tracker.depth_at(10.5) == pytest.approx(7.5)
    assert tracker.depth_at(11.75) == pytest.approx(17.5)
    assert tracker.depth_at(9.0) == pytest.approx(5.0)
    assert tracker.depth_at(None) == pytest.approx(20.0)
    # within the tolerance: the same insertion
    tracker.update_robot(_pose(entry + [0.3, 0, 0] + 21.0 * d, d), 21.0, time_s=12.5)
    assert tracker.guide is first
    # the guide moved 5 mm: a new insertion, the old depths are forgotten
    tracker.update_robot(_pose(entry + [5.0, 0, 0] + 3.0 * d, d), 3.0, time_s=13.0)
    assert tracker.guide is not first
    assert tracker.depth_at(10.0) == pytest.approx(3.0)


def test_without_reported_depth_the_tip_advance_along_the_axis_is_the_depth():
    tracker = LiveTracker()
    d = np.array([0.0, 0.0, 1.0])
    start = np.array([1.0, 2.0, 3.0])
    tracker.update_robot(_pose(start, d), None, time_s=1.0)
    tracker.update_robot(_pose(start + 7.0 * d, d), None, time_s=2.0)
    assert np.allclose(tracker.guide.entry_lps, start)
    assert tracker.depth_at() == pytest.approx(7.0)
    # turned by 5 degrees: a new insertion from where the tip is now
    turned = np.array([np.sin(np.radians(5.0)), 0.0, np.cos(np.radians(5.0))])
    tracker.update_robot(_pose(start + 7.0 * d, turned), None, time_s=3.0)
    assert np.allclose(tracker.guide.entry_lps, start + 7.0 * d)
    assert tracker.depth_at() == pytest.approx(0.0)


def test_guide_pose_tolerances():
    a = GuidePose(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    b = GuidePose(np.array([0.5, 0.0, 0.0]), np.array([0.0, np.sin(0.01), np.cos(0.01)]))
    assert not b.differs_from(a, 1.0, 1.0)
    assert b.differs_from(a, 0.4, 1.0)
    assert b.differs_from(a, 1.0, 0.5)


def test_needle_pose_matrix_and_scan_plane():
    d = np.array([0.6, 0.0, 0.8])
    m = needle_pose_matrix([1.0, 2.0, 3.0], d)
    assert np.allclose(m[:3, 3], [1, 2, 3])
    assert np.allclose(m[:3, 2], d)
    assert np.allclose(m[:3, :3].T @ m[:3, :3], np.eye(3))
    plane = scan_plane_along([0.0, 0.0, 0.0], d, 60.0, size=(100, 120))
    assert plane.shape == (100, 120)
    assert np.allclose(plane.centre, 30.0 * d)
    assert np.allclose(plane.row_direction, d)
    _, w = plane.patient_to_pixel(np.vstack([np.zeros(3), 50.0 * d]))
    assert np.allclose(w, 0.0)


def test_step_on_a_painted_frame_tracks_the_tip(phantom):
    """One plain-data step after another, no sockets: frames painted at growing depths."""
    from dataclasses import replace

    from navapp.tracking.result import Z_95

    d = np.array([0.13, 0.0, 0.99])
    d /= np.linalg.norm(d)
    entry = np.asarray(phantom.center_lps) - 25.0 * d
    plane = scan_plane_along(entry, d, 60.0)
    tracker = LiveTracker(tracker_config=simulated_scanner_tracker_config(1.2))
    frame = Frame(reslice(phantom, plane), plane, 1, 0.0)
    tracker.update_robot(_pose(entry, d), 0.0, time_s=0.0)
    assert tracker.step(frame) is None  # no needle out yet: nothing to track
    errors = []
    for i, depth in enumerate(np.arange(4.0, 34.0, 1.0), start=2):
        t = float(i)
        tracker.update_robot(_pose(entry + depth * d, d), float(depth), time_s=t)
        tip = entry + depth * d
        pixels = paint_needle(reslice(phantom, plane), plane, NeedleSegment(entry, tip))
        update = tracker.step(Frame(pixels, plane, i, t))
        assert update.insertion == 1
        assert update.depth_mm == pytest.approx(depth)
        if update.status is TrackStatus.TRACKED:
            errors.append(float(np.linalg.norm(update.tip_lps - tip)))
            pts = update.needle_points_lps
            assert np.allclose(pts[-1], update.tip_lps)
            assert np.linalg.norm(pts[0] - entry) < 1.0
    assert len(errors) >= 25
    assert max(errors) <= TIP_BOUND_MM
    # The drawn overlay: the frame in grey, the tracked needle in orange up to the tip.
    rgb = tracking_overlay(update.frame, update)
    assert rgb.shape == (*plane.shape, 3) and rgb.dtype == np.uint8
    # grey pixels have R == G == B; the orange needle R well above B (antialiased line)
    orange = (rgb[..., 0].astype(int) - rgb[..., 2]) > 60
    assert OVERLAY_NEEDLE[0] - OVERLAY_NEEDLE[2] > 200
    rows, cols = np.nonzero(orange)
    on_needle, _ = plane.patient_to_pixel(update.needle_points_lps)
    assert orange.sum() > 20
    assert cols.max() <= on_needle[-1, 0] + 1 and cols.min() >= on_needle[0, 0] - 1
    assert np.all(np.abs(rows - on_needle[-1, 1]) <= 1.5)
    plain = tracking_overlay(update.frame, None)
    assert np.all(plain[..., 0] == plain[..., 1])
    # The tip's 95 % interval: a cyan ellipse around the tip, long along the needle.
    along, across = update.tip_interval_mm
    assert 0.0 < across < along
    assert OVERLAY_UNCERTAINTY[2] - OVERLAY_UNCERTAINTY[0] > 200
    assert np.count_nonzero((rgb[..., 2].astype(int) - rgb[..., 0]) > 100) > 0
    # as the robot's depth alone would leave it: 3 mm sigma, 5.9 mm each way along
    wide = replace(update, result=replace(update.result, tip_sigma_along_mm=3.0))
    wide_rgb = tracking_overlay(update.frame, wide).astype(int)
    cyan = (wide_rgb[..., 2] - wide_rgb[..., 0]) > 100
    rows, cols = np.nonzero(cyan)
    tip_px = plane.patient_to_pixel(update.tip_lps[None, :])[0][0]
    offsets_mm = np.column_stack([cols - tip_px[0], rows - tip_px[1]]) * plane.pixel_spacing[0]
    needle_px = plane.patient_to_pixel(update.tip_lps + update.direction_lps)[0][0] - tip_px
    along_axis = needle_px / np.linalg.norm(needle_px)
    along_mm = offsets_mm @ along_axis
    across_mm = offsets_mm @ np.array([-along_axis[1], along_axis[0]])
    assert along_mm.max() == pytest.approx(Z_95 * 3.0, abs=1.5)
    assert along_mm.min() == pytest.approx(-Z_95 * 3.0, abs=1.5)
    assert np.abs(across_mm).max() <= 2.0
    # The guide moves 5 mm: a new insertion, a new tracker.
    moved = entry + np.array([5.0, 0.0, 0.0])
    tracker.update_robot(_pose(moved + 10.0 * d, d), 10.0, time_s=100.0)
    again = tracker.step(Frame(reslice(phantom, plane), plane, 99, 100.0))
    assert again.insertion == 2 and np.allclose(again.guide.entry_lps, moved)


# ------------------------------------------------------------ the loop on sockets
def _to_targeting(link: RobotLink, plan: Plan) -> None:
    for outcome in (link.start_up(), link.calibration()):
        assert outcome.accepted, outcome.describe()
    assert link.send_calibration(matrix_lps_to_ras(demo_calibration_ras(plan))).accepted
    assert link.planning().accepted
    assert link.targeting().accepted
    pose = make_rigid(orthonormal_frame(plan.direction_lps), plan.target_lps)
    assert link.send_target(pose).accepted


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_loop_on_loopback_tracks_the_virtual_needle_and_reports_npos(phantom, no_thread_leak):
    plan = demo_plan(PhantomSpec().inclusion_center, phantom.bounds_lps)
    target = plan.target_lps
    truth: list[tuple[float, np.ndarray]] = []  # (time painted, true tip) per frame
    robot = VirtualRobot().start()
    closers = [robot.stop]
    try:
        nav = RobotLink("127.0.0.1", robot.port, timeout_s=2.0)
        closers.insert(0, nav.close)
        assert nav.connect(5.0)
        _to_targeting(nav, plan)
        # The simulated operator at the robot's console (its own connection, not navapp):
        operator = RobotLink("127.0.0.1", robot.port, timeout_s=2.0)
        closers.insert(0, operator.close)
        assert operator.connect(5.0)
        assert operator.move_to_target(wait_arrival=True, timeout=30.0).accepted
        needle = robot.needle()
        plane = scan_plane_along(needle.guide_exit_lps, needle.direction_lps, 60.0)

        def painted_needle():
            state = robot.needle()
            truth.append((time.time(), state.tip_lps.copy()))
            return state

        scanner = SimulatedScanner(
            volume=phantom,
            rate_hz=10.0,
            needle_source=painted_needle,
            initial_plane=plane,
            image_size=(160, 160),
            streaming=True,
            noise_sigma=40.0,
        ).start()
        closers.insert(0, scanner.stop)
        scan = ScannerLink("127.0.0.1", scanner.port)
        closers.insert(0, scan.close)
        assert scan.connect(5.0)
        nav.start_polling(10.0)
        closers.insert(0, nav.stop_polling)
        loop = GuidanceLoop(
            nav,
            scan,
            GuidanceConfig(report_interval_s=0.3),
            simulated_scanner_tracker_config(needle.diameter_mm),
            target_lps=target,
        ).attach()
        closers.insert(0, loop.detach)
        before = len(robot.received())
        started = operator_insert = robot.insert(20.0)  # the simulated operator's library call
        assert started.started, operator_insert.reason
        updates = []
        deadline = time.monotonic() + started.duration_s + 0.8
        while time.monotonic() < deadline:
            got = loop.next_frame(0.5)
            if got is None:
                continue
            update = loop.process(*got)
            if update is not None:
                updates.append(update)
        during = robot.received()[before:]
    finally:
        for close in closers:
            close()

    tracked = [u for u in updates if u.status is TrackStatus.TRACKED]
    assert len(updates) >= 15
    assert len(tracked) >= 0.7 * len(updates)
    times = np.array([t for t, _ in truth])
    errors = []
    for u in tracked:
        true_tip = truth[int(np.argmin(np.abs(times - u.frame_time_s)))][1]
        errors.append(float(np.linalg.norm(u.tip_lps - true_tip)))
    assert max(errors) <= TIP_BOUND_MM, errors
    assert all(u.insertion == 1 for u in updates)
    final = updates[-1]
    assert final.distance_to_target_mm == pytest.approx(
        float(np.linalg.norm(final.tip_lps - target))
    )
    # NPOS went out for tracked frames, rate-limited, and the robot acknowledged them.
    npos = [m for m in during if m.device_name.startswith("NPOS_")]
    reported = [r for u in updates for r in u.reports if r.to == "robot"]
    assert npos and len(npos) == len(reported)
    assert len(npos) <= started.duration_s / 0.3 + 2
    assert all(r.sent and r.accepted for r in reported)
    assert all(u.status is TrackStatus.TRACKED for u in updates if u.reports)
    assert any(r.to == "scanner" and r.sent for u in updates for r in u.reports)
    # Nothing but position polls and NPOS reached the robot while tracking: no motion command.
    for m in during:
        if isinstance(m, StringMessage):
            assert m.device_name == "CURRENT_POSITION", m
        else:
            assert isinstance(m, TransformMessage) and m.device_name.startswith("NPOS_"), m
    assert NEEDLE_TIP_DEVICE == "NEEDLE_TIP"


def test_loop_without_links_takes_offered_frames_newest_first(no_thread_leak):
    loop = GuidanceLoop().attach()
    plane = scan_plane_along(np.zeros(3), [0, 0, 1], 40.0, size=(32, 32))
    frames = [Frame(np.zeros((32, 32), np.float32), plane, i, float(i)) for i in (1, 2, 3)]
    for f in frames:
        loop.offer_frame(f)
    frame, skipped = loop.next_frame(0.1)
    assert frame.instance == 3 and skipped == 2
    assert loop.next_frame(0.05) is None
    assert loop.process(frame) is None  # no robot position yet
    waiter_result = []
    waiter = threading.Thread(target=lambda: waiter_result.append(loop.next_frame(5.0)))
    waiter.start()
    time.sleep(0.05)
    loop.detach()
    waiter.join(2.0)
    assert waiter_result == [None]


def test_guide_exit_pose_moves_the_tip_back_along_an_oblique_axis():
    axis = np.array([0.3, -0.4, 0.866])
    axis /= np.linalg.norm(axis)
    tip_pose = make_rigid(orthonormal_frame(axis), np.array([10.0, -5.0, 40.0]))
    guide = guide_exit_pose(tip_pose, 25.0)
    np.testing.assert_allclose(guide[:3, 3], [10.0, -5.0, 40.0] - 25.0 * axis, atol=1e-12)
    np.testing.assert_array_equal(guide[:3, :3], tip_pose[:3, :3])
    np.testing.assert_allclose(np.linalg.norm(tip_pose[:3, 3] - guide[:3, 3]), 25.0)
    assert guide is not tip_pose and tip_pose[2, 3] == 40.0  # the input is not changed
    np.testing.assert_array_equal(guide_exit_pose(tip_pose, None), tip_pose)
    with pytest.raises(ValueError):
        guide_exit_pose(np.eye(3), 1.0)


def test_needle_bend_direction_turns_the_guide_x_axis_about_its_z_axis():
    axis = np.array([0.2, 0.5, -0.84])
    axis /= np.linalg.norm(axis)
    guide = make_rigid(orthonormal_frame(axis), np.array([1.0, 2.0, 3.0]))
    x, y = guide[:3, 0], guide[:3, 1]
    np.testing.assert_allclose(needle_bend_direction(guide, 0.0), x, atol=1e-12)
    np.testing.assert_allclose(needle_bend_direction(guide, 90.0), y, atol=1e-12)
    np.testing.assert_allclose(needle_bend_direction(guide, 180.0), -x, atol=1e-12)
    bend = needle_bend_direction(guide, 30.0)
    np.testing.assert_allclose(bend, 0.5 * np.sqrt(3.0) * x + 0.5 * y, atol=1e-12)
    assert abs(bend @ axis) < 1e-12 and np.linalg.norm(bend) == pytest.approx(1.0)


def test_scan_plane_along_an_oblique_plan_is_centred_on_its_middle():
    plan = Plan(target_lps=[12.0, -8.0, 35.0], entry_lps=[30.0, 4.0, -10.0])
    plane = scan_plane_along(plan.entry_lps, plan.direction_lps, plan.length_mm)
    np.testing.assert_allclose(plane.centre, (plan.target_lps + plan.entry_lps) / 2, atol=1e-9)
    np.testing.assert_allclose(plane.row_direction, plan.direction_lps, atol=1e-12)
    np.testing.assert_allclose(
        plane.column_direction, orthonormal_frame(plan.direction_lps)[:, 0], atol=1e-12
    )
    assert (plane.rows, plane.columns) == (160, 160)
    assert tuple(plane.pixel_spacing) == (1.0, 1.0)
    # both path ends lie on the plane
    for point in (plan.entry_lps, plan.target_lps):
        assert abs((point - plane.centre) @ plane.normal) < 1e-9


def test_scanner_clock_offset_moves_the_depth_lookup(phantom):
    """A frame stamped by a scanner clock 0.5 s behind navapp's is tracked at the robot's
    depth 0.5 s later (10 mm/s insertion: 5 mm deeper)."""
    d = np.array([0.13, 0.0, 0.99])
    d /= np.linalg.norm(d)
    entry = np.asarray(phantom.center_lps) - 25.0 * d
    plane = scan_plane_along(entry, d, 60.0)
    frame = Frame(reslice(phantom, plane), plane, 1, 101.0)
    depths = {}
    for offset in (0.0, 0.5):
        tracker = LiveTracker(GuidanceConfig(scanner_clock_offset_s=offset))
        for t in np.arange(100.0, 103.01, 0.25):
            depth = 10.0 * (t - 100.0)
            tracker.update_robot(_pose(entry + depth * d, d), depth, time_s=t)
        depths[offset] = tracker.step(frame).depth_mm
    assert depths[0.0] == pytest.approx(10.0)
    assert depths[0.5] == pytest.approx(15.0)
    assert GuidanceConfig(scanner_clock_offset_s=-0.25).robot_time(10.0) == pytest.approx(9.75)
    assert GuidanceConfig().robot_time(None) is None
    with pytest.raises(ValueError, match="needle diameter"):
        GuidanceConfig(needle_diameter_mm=0.0)
    with pytest.raises(ValueError, match="clock offset"):
        GuidanceConfig(scanner_clock_offset_s=float("nan"))


def test_tip_uncertainty_text_warns_when_the_image_has_not_confirmed_the_tip():
    from dataclasses import replace

    from navapp.tracking import TipSource, TrackResult

    result = TrackResult(
        3,
        TrackStatus.TRACKED,
        np.zeros(3),
        np.zeros(2),
        np.array([0.0, 0.0, 1.0]),
        None,
        None,
        None,
        TipSource.KINEMATICS,
        30.0,
        1.0,
        tip_sigma_along_mm=2.0,
        tip_sigma_lateral_mm=0.1,
    )
    guide = GuidePose(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    update = GuidanceUpdate(result, 3, None, 1, guide, 30.0, np.zeros((2, 3)))
    text, warn = tip_uncertainty_text(update)
    assert warn and "\u00b13.9 mm along" in text and "\u00b10.2 mm across" in text
    assert "the robot's depth alone" in text and "not confirmed by the image" in text
    sharp = replace(
        update,
        result=replace(result, tip_source=TipSource.FUSED, tip_sigma_along_mm=0.4),
    )
    text, warn = tip_uncertainty_text(sharp)
    assert not warn and "\u00b10.8 mm along" in text and "the image and the robot" in text
    lost = replace(update, result=replace(result, tip_lps=None, tip_sigma_along_mm=None))
    assert tip_uncertainty_text(lost) == ("lost", False)
    assert tip_uncertainty_text(None) == ("-", False)
