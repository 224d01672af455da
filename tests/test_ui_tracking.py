"""Live tracking in the window (pytest-qt, offscreen, OSMesa): real robot, scanner and tracker.

The virtual robot and the simulated scanner run in-process on loopback (the Simulated
tab's simulators); the test stands in for the operator at the robot (its own console
connection moves the robot to the target; the insertion is the virtual robot's library
call). The window's tracking worker tracks the scanner's frames off the GUI thread.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("vtkmodules.vtkRenderingOpenGL2")
from navapp.scene import require_osmesa

try:
    require_osmesa()
except Exception as exc:  # pragma: no cover - machines without libOSMesa
    pytest.skip(f"offscreen rendering unavailable: {exc}", allow_module_level=True)

from navapp.geometry import lps_to_ras
from navapp.guidance import GuidanceUpdate, LiveTracker
from navapp.robot.link import RobotLink
from navapp.tracking import TrackStatus
from navapp.ui.app import demo_calibration_ras, demo_plan_lps


def test_start_tracking_needs_both_links(window, monkeypatch):
    errors = []
    monkeypatch.setattr(window, "show_error", lambda title, text: errors.append(text))
    window.navigation_tab.tracking.toggle_button.click()
    assert not window.links.tracking.running
    assert errors and "robot" in errors[0] and "scanner" in errors[0]
    assert window.navigation_tab.tracking.state_label.text() == "stopped"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_live_tracking_in_the_window_draws_the_tracked_needle(window, qtbot, monkeypatch):
    w = window
    stepped_on = set()
    original_step = LiveTracker.step

    def recording_step(self, frame, skipped_frames=0):
        stepped_on.add(threading.current_thread().name)
        return original_step(self, frame, skipped_frames)

    monkeypatch.setattr(LiveTracker, "step", recording_step)
    w.load_demo_volume()
    qtbot.waitUntil(lambda: w.session.volume is not None, timeout=30000)
    target, entry = demo_plan_lps(w.session.volume)
    w.session.set_target(target)
    w.session.set_entry(entry)
    sims = w.links.simulators
    sims.start_robot(0, connect=True)
    sims.start_scanner(0, connect=True)
    qtbot.waitUntil(lambda: w.links.robot.connected and w.links.scanner.connected, timeout=10000)
    w.request_phase("START_UP")
    qtbot.waitUntil(lambda: w.links.robot.wait_idle(0.0), timeout=10000)
    w.send_calibration_ras(demo_calibration_ras(w.session.plan))
    qtbot.waitUntil(lambda: w.session.calibration_lps is not None, timeout=10000)
    w.send_plan_to_robot()
    qtbot.waitUntil(lambda: w.session.robot_verdict is not None, timeout=10000)
    assert w.session.robot_verdict.reachable

    robot = sims.robot
    # The operator at the robot's console (not the window) moves the robot to the target.
    arrival = []

    def operator() -> None:
        console = RobotLink("127.0.0.1", robot.port, timeout_s=2.0)
        try:
            assert console.connect(5.0)
            arrival.append(console.move_to_target(wait_arrival=True, timeout=20.0))
        finally:
            console.close()

    thread = threading.Thread(target=operator, name="test-operator")
    thread.start()
    qtbot.waitUntil(lambda: not thread.is_alive(), timeout=25000)
    assert arrival and arrival[0].accepted
    needle = robot.needle()
    qtbot.waitUntil(
        lambda: (
            w.session.robot_position_lps is not None
            and np.linalg.norm(w.session.robot_position_lps[:3, 3] - needle.tip_lps) < 0.1
        ),
        timeout=5000,
    )
    sent_planes = []
    w.links.scanner.link.add_log_listener(lambda kind, text: sent_planes.append(text))
    w.navigation_tab.tracking.plane_button.click()  # PLANE_0 along the robot's needle
    assert any("PLANE_0" in text for text in sent_planes)
    w.links.scanner.start_sequence()

    navapp_sent_before = len(robot.received())
    panel = w.navigation_tab.tracking
    panel.needle_diameter.setValue(2.0)  # the simulated robot's needle overrides it
    panel.clock_offset.setValue(0.0)  # simulators and window share this clock
    panel.toggle_button.click()
    assert w.links.tracking.running
    loop_config = w.links.tracking.worker.loop.config
    assert loop_config.needle_diameter_mm == pytest.approx(needle.diameter_mm)
    assert panel.needle_diameter.value() == pytest.approx(needle.diameter_mm, abs=0.01)
    assert loop_config.scanner_clock_offset_s == 0.0
    assert not panel.needle_diameter.isEnabled() and not panel.clock_offset.isEnabled()
    assert w.navigation_tab.tracking.toggle_button.text() == "Stop tracking"
    gui_thread = threading.current_thread()
    tracker_threads = [t for t in threading.enumerate() if t.name == "tracking"]
    assert tracker_threads and tracker_threads[0] is not gui_thread

    assert robot.insert(15.0).started  # the operator's insertion (library call)
    qtbot.waitUntil(
        lambda: (
            sum(
                1
                for u in w.session.tracking
                if u.status is TrackStatus.TRACKED and u.depth_mm >= 12.0 and u.reports
            )
            >= 1
        ),
        timeout=20000,
    )
    updates = w.session.tracking
    assert all(isinstance(u, GuidanceUpdate) and u.frame is None for u in updates)
    latest = updates[-1]
    assert latest.tip_lps is not None
    # The tracked needle actor and the tip marker show the latest update.
    assert w.tracked_needle.visible and w.tracked_tip.visible
    np.testing.assert_allclose(w.tracked_needle.tip, lps_to_ras(latest.tip_lps))
    np.testing.assert_allclose(w.tracked_needle.points, latest.needle_points_ras)
    # ... and the tip's 95 % interval along the needle, centred on the tip.
    assert w.tracked_interval.visible
    ends = np.array([w.tracked_interval._line.GetPoint1(), w.tracked_interval._line.GetPoint2()])
    np.testing.assert_allclose(ends.mean(axis=0), lps_to_ras(latest.tip_lps), atol=1e-9)
    assert np.linalg.norm(ends[1] - ends[0]) == pytest.approx(2 * latest.tip_interval_mm[0])
    # ... near the virtual needle: its guide exit and its axis.
    rel = latest.tip_lps - needle.guide_exit_lps
    lateral = rel - (rel @ needle.direction_lps) * needle.direction_lps
    assert np.linalg.norm(lateral) < 1.0
    assert abs(rel @ needle.direction_lps - latest.depth_mm) < 1.5
    # The panel's numbers.
    panel = w.navigation_tab.tracking
    counts = w.links.tracking.counts
    assert sum(counts.values()) == len(updates)
    assert f"tracked {counts['tracked']}" in panel.counts_label.text()
    assert panel.tip_label.text().startswith("R ")
    assert panel.distance_label.text().endswith(" mm")
    assert "ms" in panel.time_label.text()
    assert panel.uncertainty_label.text().startswith("\u00b1")
    assert "mm along" in panel.uncertainty_label.text() and "placed by" in (
        panel.uncertainty_label.text()
    )
    assert panel.report_label.text().startswith("NPOS")
    assert panel.live_image.pixmap() is not None and not panel.live_image.pixmap().isNull()
    # Slices follow the tracked tip.
    np.testing.assert_allclose(w.session.slice_point_lps, latest.tip_lps)

    # The tracker ran on the tracking thread only, never on the GUI thread.
    assert stepped_on == {"tracking"}
    panel.toggle_button.click()
    assert not w.links.tracking.running
    assert not any(t.name == "tracking" and t.is_alive() for t in threading.enumerate())
    robot.wait_until_still(10.0)
    # The window sent the robot nothing but position polls and NPOS while tracking.
    for message in robot.received()[navapp_sent_before:]:
        name = message.device_name
        assert name == "CURRENT_POSITION" or name.startswith("NPOS_"), name
