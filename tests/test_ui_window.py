"""The navigation window under pytest-qt (offscreen platform, OSMesa render windows).

Real Qt widgets, real VTK rendering, the real virtual robot on loopback: clicks at
computed pixel positions place the plan, the plan goes through Markups JSON and
to the robot, EMERGENCY halts it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
from PySide6.QtGui import QMouseEvent, QWheelEvent
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication

from navapp.geometry import lps_to_ras, matrix_lps_to_ras
from navapp.imaging import Volume, VolumeMetadata
from navapp.planning import Plan, load_plan

pytest.importorskip("vtkmodules.vtkRenderingOpenGL2")
from navapp.scene import require_osmesa

try:
    require_osmesa()
except Exception as exc:  # pragma: no cover - machines without libOSMesa
    pytest.skip(f"offscreen rendering unavailable: {exc}", allow_module_level=True)

from navapp.ui.main_window import MainWindow, read_matrix_file


def make_volume() -> Volume:
    """A 96 x 96 x 40 MR-like block (1 x 1 x 2 mm) with a bright ball off-centre, LPS."""
    rng = np.random.default_rng(3)
    k, j, i = np.mgrid[0:40, 0:96, 0:96]
    ball = (i - 40) ** 2 + (j - 50) ** 2 + ((k - 20) * 2) ** 2 < 15**2
    voxels = 200.0 + 600.0 * ball + rng.normal(0, 15, ball.shape)
    return Volume.from_geometry(
        voxels.astype(np.float32),
        spacing=(1.0, 1.0, 2.0),
        origin=(-48.0, -48.0, -40.0),
        metadata=VolumeMetadata(series_description="test block", modality="MR"),
    )


def spin_until(qtbot, condition, timeout_ms: int = 10000) -> None:
    qtbot.waitUntil(lambda: bool(condition()), timeout=timeout_ms)


@pytest.fixture
def loaded(window, qtbot):
    window.session.set_volume(make_volume(), "test block")
    qtbot.wait(20)
    return window


def click_at_ras(qtbot, window, view: str, ras) -> np.ndarray:
    """Left-click where ``ras`` projects in a slice view; returns the display pixel."""
    pane = window.panes[view]
    window.panes[view].render_now()
    xy, distance = window.scene.slice_view(view).ras_to_display(ras)
    assert abs(distance) < 1e-6, "the point must lie on the view's plane"
    pos = pane.display_point(*xy)
    QTest.mouseClick(
        pane.interactor, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, pos
    )
    return xy


def test_clicks_place_target_and_entry_and_show_the_path(loaded, qtbot):
    w = loaded
    point = lps_to_ras(w.session.slice_point_lps)
    target_ras = point + np.array([-12.0, 9.0, 0.0])  # on the axial plane through the slice point
    entry_ras = point + np.array([-20.0, 0.0, -30.0])  # on the coronal plane
    w.navigation_tab.mode_target.setChecked(True)
    click_at_ras(qtbot, w, "axial", target_ras)
    w.navigation_tab.mode_entry.setChecked(True)
    click_at_ras(qtbot, w, "coronal", entry_ras)

    plan = w.session.plan
    assert plan is not None
    pixel_mm = w.scene.slice_view("axial").pixel_spacing_mm
    np.testing.assert_allclose(plan.target_ras, target_ras, atol=pixel_mm)
    np.testing.assert_allclose(
        plan.entry_ras, entry_ras, atol=w.scene.slice_view("coronal").pixel_spacing_mm
    )
    expected = float(np.linalg.norm(target_ras - entry_ras))
    assert plan.length_mm == pytest.approx(expected, abs=2 * pixel_mm)
    assert f"{plan.length_mm:.1f} mm" in w.navigation_tab.length_label.text()
    # The Navigation tab's editors and transform show the same plan.
    np.testing.assert_allclose(w.navigation_tab.target_editor.ras(), plan.target_ras, atol=0.06)
    shown = w.navigation_tab.transform.matrix()
    np.testing.assert_allclose(shown[:3, 3], plan.target_ras, atol=0.06)
    # The scene draws the markers and the path where the plan says.
    np.testing.assert_allclose(w.scene.target.position, plan.target_ras)
    assert w.scene.trajectory.visible
    # The red target marker is drawn at its pixel in the axial view.
    rgb = w.panes["axial"].to_array()
    x, y = (round(v) for v in w.scene.slice_view("axial").ras_to_display(plan.target_ras)[0])
    patch = rgb[y - 4 : y + 5, x - 4 : x + 5].astype(int)
    red = (patch[..., 0] > 150) & (patch[..., 1] < 80) & (patch[..., 2] < 80)
    assert red.sum() >= 10, patch
    far = rgb[y - 4 : y + 5, x + 30 : x + 39].astype(int)  # 30 px away: no marker
    assert not ((far[..., 0] > 150) & (far[..., 1] < 80)).any()


def test_keyboard_places_points_under_the_cursor(loaded, qtbot):
    w = loaded
    pane = w.panes["sagittal"]
    pane.render_now()
    point = lps_to_ras(w.session.slice_point_lps)
    wanted = point + np.array([0.0, 10.0, -14.0])
    xy, _ = w.scene.slice_view("sagittal").ras_to_display(wanted)
    move_mouse(pane.interactor, pane.display_point(*xy))
    assert w._hover is not None and w._hover[0] == "sagittal"
    assert "cursor R" in w.status_cursor.text()
    QTest.keyClick(w, Qt.Key.Key_T)
    np.testing.assert_allclose(
        lps_to_ras(w.session.target_lps),
        wanted,
        atol=w.scene.slice_view("sagittal").pixel_spacing_mm,
    )
    QTest.keyClick(w, Qt.Key.Key_E)
    np.testing.assert_allclose(w.session.entry_lps, w.session.target_lps)
    # A zero-length path is a warning, and the send button stays disabled.
    assert "apart" in w.navigation_tab.warnings_label.text()
    assert not w.navigation_tab.send_button.isEnabled()


def test_slice_controls_and_wheel_move_the_slices(loaded, qtbot):
    w = loaded
    before = w.session.slice_point_lps.copy()
    w.main_tab.slice_axes["axial"].spin.setValue(float(lps_to_ras(before)[2] + 6.0))
    assert w.session.slice_point_lps[2] == pytest.approx(before[2] + 6.0)
    np.testing.assert_allclose(w.scene.slice_point, lps_to_ras(w.session.slice_point_lps))
    pane = w.panes["axial"]
    pos = QPoint(pane.interactor.width() // 2, pane.interactor.height() // 2)
    event = QWheelEvent(
        QPointF(pos),
        QPointF(pane.interactor.mapToGlobal(pos)),
        QPoint(0, 0),
        QPoint(0, 120),
        Qt.MouseButton.NoButton,
        Qt.KeyboardModifier.NoModifier,
        Qt.ScrollPhase.NoScrollPhase,
        False,
    )
    QApplication_send(pane.interactor, event)
    assert w.session.slice_point_lps[2] == pytest.approx(
        before[2] + 6.0 + 1.0
    )  # one 1 mm step up (S)
    assert w.main_tab.slice_axes["axial"].value() == pytest.approx(
        lps_to_ras(w.session.slice_point_lps)[2], abs=0.05
    )
    # Placing with "nothing" moves the other slices to the clicked point.
    w.navigation_tab.mode_none.setChecked(True)
    point = lps_to_ras(w.session.slice_point_lps) + np.array([5.0, -7.0, 0.0])
    click_at_ras(qtbot, w, "axial", point)
    np.testing.assert_allclose(lps_to_ras(w.session.slice_point_lps), point, atol=1.0)


def test_3d_plane_opacity_control(loaded):
    w = loaded
    view = w.scene.views["3d"]
    assert w.main_tab.plane_opacity.value() == 100 and view.plane_opacity == 1.0
    opaque = w.panes["3d"].to_array().astype(int)
    w.main_tab.plane_opacity.setValue(40)
    assert view.plane_opacity == pytest.approx(0.4)
    translucent = w.panes["3d"].to_array().astype(int)
    # the planes let the background through: the view gets nearer its colour
    background = opaque[0, 0]
    assert np.abs(translucent - background).sum() < 0.9 * np.abs(opaque - background).sum()


def test_projection_checkbox_reaches_the_scene(loaded):
    w = loaded
    assert w.main_tab.projections.isChecked()
    assert w.scene.trajectory.projection_visible and w.scene.needle.projection_visible
    w.main_tab.projections.setChecked(False)
    assert not w.scene.trajectory.projection_visible
    assert not w.scene.needle.projection_visible


def QApplication_send(widget, event) -> None:
    QApplication.sendEvent(widget, event)


def move_mouse(widget, pos: QPoint) -> None:
    """A mouse-move event (QTest.mouseMove only moves the cursor on the offscreen platform)."""
    event = QMouseEvent(
        QEvent.Type.MouseMove,
        QPointF(pos),
        QPointF(widget.mapToGlobal(pos)),
        Qt.MouseButton.NoButton,
        Qt.MouseButton.NoButton,
        Qt.KeyboardModifier.NoModifier,
    )
    QApplication.sendEvent(widget, event)


def test_plan_round_trip_through_markups_json(loaded, qtbot, tmp_path, monkeypatch):
    w = loaded
    w.session.set_plan(Plan.from_ras([-10.5, 20.25, 3.0], [-20.0, 18.0, -40.0]))
    path = tmp_path / "plan.mrk.json"
    monkeypatch.setattr(w, "ask_save_path", lambda *args: str(path))
    w.action_save_plan.trigger()
    doc = json.loads(path.read_text())
    assert doc["markups"][0]["coordinateSystem"] == "LPS"
    assert [p["label"] for p in doc["markups"][0]["controlPoints"]] == ["Target", "Entry"]
    saved = w.session.plan
    w.navigation_tab.clear_button.click()
    assert w.session.plan is None
    monkeypatch.setattr(w, "ask_open_path", lambda *args: str(path))
    w.action_load_plan.trigger()
    assert w.session.plan == saved == load_plan(path)
    # A broken file is an error message naming the field, not a traceback.
    doc["markups"][0]["controlPoints"][0]["position"] = [1, "x"]
    path.write_text(json.dumps(doc))
    w.action_load_plan.trigger()
    assert "controlPoints[0].position" in w.last_error
    assert w.session.plan == saved


def test_plan_outside_the_volume_warns(loaded):
    w = loaded
    w.session.set_plan(Plan.from_ras([0, 0, 0], [0, 0, -200.0]))
    assert "outside the loaded volume" in w.navigation_tab.warnings_label.text()


def robot_setup(w, qtbot):
    """Start the in-process virtual robot from the Simulated tab and calibrate it."""
    w.simulated_tab.robot_button.click()
    spin_until(qtbot, lambda: w.session.robot_link.state.value == "connected")
    robot = w.links.simulators.robot
    assert w.session.robot_link.port == robot.port
    w.robot_tab.phase_buttons["START_UP"].click()
    spin_until(qtbot, lambda: w.session.robot_phase == "START_UP")
    plan = w.session.plan
    calibration = np.eye(4)
    calibration[:3, 3] = plan.target_ras - np.array(
        [0.0, 0.0, 100.0]
    )  # base plane 100 mm below the target
    w.robot_tab.calibration.set_matrix(calibration)
    w.robot_tab.calibration_send.click()
    spin_until(qtbot, lambda: w.session.calibration_lps is not None)
    np.testing.assert_allclose(matrix_lps_to_ras(w.session.calibration_lps), calibration)
    return robot


def test_send_plan_to_virtual_robot_move_and_emergency(loaded, qtbot, monkeypatch):
    w = loaded
    centre = lps_to_ras(w.session.volume.center_lps)
    w.session.set_plan(Plan.from_ras(centre, centre + np.array([-6.0, 0.0, -50.0])))
    robot = robot_setup(w, qtbot)
    assert w.navigation_tab.send_button.isEnabled()
    w.navigation_tab.send_button.click()
    spin_until(qtbot, lambda: w.session.robot_verdict is not None)
    verdict = w.session.robot_verdict
    assert verdict.reachable, verdict
    np.testing.assert_allclose(verdict.reachable_pose_lps[:3, 3], w.session.target_lps, atol=1e-3)
    assert w.session.robot_phase == "TARGETING"
    assert "Reachable" in w.navigation_tab.verdict_label.text()
    received = [m.device_name for m in robot.received()]
    assert any(name.startswith("TGT_") for name in received)

    # MOVE_TO_TARGET asks first; "No" sends nothing.
    asked = []
    monkeypatch.setattr(w, "confirm", lambda title, text: asked.append(text) or False)
    w.robot_tab.phase_buttons["MOVE_TO_TARGET"].click()
    assert asked and w.session.robot_phase == "TARGETING"
    assert not any(
        m.device_name.startswith("CMD_") and getattr(m, "text", "") == "MOVE_TO_TARGET"
        for m in robot.received()
    )
    monkeypatch.setattr(w, "confirm", lambda title, text: True)
    w.robot_tab.phase_buttons["MOVE_TO_TARGET"].click()
    spin_until(qtbot, lambda: w.session.robot_phase == "MOVE_TO_TARGET")
    # The guide moves at the robot's speeds; positions stream into the session and the 3D model.
    spin_until(qtbot, lambda: robot.snapshot().in_targeting_position, timeout_ms=20000)
    spin_until(qtbot, lambda: not robot.snapshot().moving)
    qtbot.wait(400)  # a few position polls (5 Hz)
    pose = w.session.robot_position_lps
    np.testing.assert_allclose(pose[:3, 2], w.session.plan.direction_lps, atol=1e-3)
    assert w.scene.robot.visible
    assert "mm" in w.robot_tab.distance_label.text()

    # Simulated insertion (Simulated tab): the needle advances and is drawn in the views.
    w.simulated_tab.insert_button.click()
    spin_until(qtbot, lambda: (w.session.insertion_depth_mm or 0.0) > 2.0, timeout_ms=10000)
    assert w.scene.needle.visible
    assert "mm" in w.robot_tab.depth_label.text()

    # EMERGENCY from another tab: the robot halts at once and the phase changes.
    w.tabs.setCurrentIndex(0)
    assert w.emergency_button.isVisible()
    w.emergency_button.click()
    spin_until(qtbot, lambda: w.session.robot_phase == "EMERGENCY")
    snap = robot.snapshot()
    assert snap.phase.value == "EMERGENCY" and not snap.moving and not snap.motors_enabled
    depth = robot.needle().depth_mm
    qtbot.wait(300)
    assert robot.needle().depth_mm == depth, "the needle stopped"
    assert "EMERGENCY" in w.status_robot.text()
    kinds = [(e.kind, e.text) for e in w.session.log]
    assert any(k == "ack" and "EMERGENCY accepted" in t for k, t in kinds)
    # The log table shows commands and acknowledgements.
    assert w.robot_tab.log_table.rowCount() >= 8


def test_manual_target_from_the_robot_tab(loaded, qtbot):
    w = loaded
    centre = lps_to_ras(w.session.volume.center_lps)
    w.session.set_plan(Plan.from_ras(centre, centre + np.array([0.0, 0.0, -50.0])))
    robot = robot_setup(w, qtbot)
    w.robot_tab.manual_from_plan.click()
    np.testing.assert_allclose(w.robot_tab.manual_editor.ras(), centre, atol=0.06)
    w.robot_tab.manual_editor.axes[0].spin.setValue(float(centre[0] + 4.0))
    w.robot_tab.manual_send.click()
    spin_until(
        qtbot,
        lambda: (
            "manual" in w.robot_tab.manual_verdict.text()
            or "Refused" in w.robot_tab.manual_verdict.text()
        ),
    )
    assert "Reachable" in w.robot_tab.manual_verdict.text()
    tgt = [m for m in robot.received() if m.device_name.startswith("TGT_")][-1]
    np.testing.assert_allclose(
        lps_to_ras(tgt.matrix_lps[:3, 3]), centre + np.array([4.0, 0.0, 0.0]), atol=0.06
    )
    assert w.session.robot_verdict is None  # the plan's verdict is not the manual target's


def test_unreachable_target_is_refused_with_the_reason(loaded, qtbot):
    w = loaded
    centre = lps_to_ras(w.session.volume.center_lps)
    w.session.set_plan(Plan.from_ras(centre, centre + np.array([0.0, 0.0, -50.0])))
    robot_setup(w, qtbot)
    # Now a plan whose direction the guide cannot tilt to (80 degrees off the insertion axis).
    w.session.set_plan(Plan.from_ras(centre, centre + np.array([-30.0, 0.0, -6.0])))
    w.navigation_tab.send_button.click()
    spin_until(qtbot, lambda: w.session.robot_verdict is not None)
    assert not w.session.robot_verdict.reachable
    assert "Refused" in w.navigation_tab.verdict_label.text()
    assert [x.code for x in w.session.plan_warnings()] == ["unreachable"]
    assert "cannot reach" in w.navigation_tab.warnings_label.text()


def test_escape_key_is_emergency_and_without_robot_it_says_so(window, qtbot):
    QTest.keyClick(window, Qt.Key.Key_Escape)
    assert "EMERGENCY" in window.statusBar().currentMessage()
    assert window.session.log[-1].text == "EMERGENCY pressed"


def test_unload_and_layouts(loaded, qtbot):
    w = loaded
    for name in ("3D only", "Axial only", "3D and axial", "Four-up"):
        w.layout_actions[name].trigger()
        assert w.layout_name == name
    assert w.panes["coronal"].isVisible()
    w.main_tab.unload_button.click()
    assert w.session.volume is None
    assert "no volume" in w.status_volume.text()
    assert not w.scene.views["axial"].image_prop.GetVisibility()


def test_read_matrix_file(tmp_path):
    path = tmp_path / "m.txt"
    path.write_text("1 0 0 10\n0 1 0 20\n0 0 1 30\n0 0 0 1\n")
    m = read_matrix_file(path)
    assert m[0, 3] == 10 and m[2, 3] == 30
    path.write_text("1 2 3")
    from navapp.errors import InputError

    with pytest.raises(InputError, match="16 numbers"):
        read_matrix_file(path)


def test_simulated_scanner_streams_frames_into_the_3d_view(loaded, qtbot):
    w = loaded
    centre = lps_to_ras(w.session.volume.center_lps)
    w.session.set_plan(Plan.from_ras(centre, centre + np.array([-5.0, 0.0, -30.0])))
    assert not w.main_tab.start_sequence_button.isEnabled()
    w.simulated_tab.scanner_button.click()
    qtbot.waitUntil(lambda: w.session.scanner_link.state.value == "connected", timeout=10000)
    scanner = w.links.simulators.scanner
    assert "listening" in w.simulated_tab.scanner_state.text()
    w.main_tab.plane_button.click()
    w.main_tab.start_sequence_button.click()
    qtbot.waitUntil(lambda: w.links.scanner.frames_received >= 2, timeout=10000)
    assert scanner.streaming
    applied = [plane for _t, plane, _name in scanner.applied_planes()]
    assert applied, "PLANE_0 reached the scanner"
    np.testing.assert_allclose(
        applied[-1].centre, (w.session.target_lps + w.session.entry_lps) / 2, atol=1e-3
    )
    assert w.scene.frame.visible
    assert "frames" in w.status_scanner.text()
    w.main_tab.stop_sequence_button.click()
    qtbot.waitUntil(lambda: not scanner.streaming, timeout=5000)
    w.simulated_tab.scanner_button.click()  # stop it: the link goes down with it
    assert w.links.simulators.scanner is None
    assert w.session.scanner_link.state.value == "disconnected"


def test_connecting_to_nothing_reports_an_error_and_cancel_works(window, qtbot):
    import socket

    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    window.links.robot.CONNECT_TIMEOUT_S = 0.5
    window.connect_robot("127.0.0.1", port)
    assert window.session.robot_link.state.value == "connecting"
    assert window.progress.isVisible() and window.cancel_button.isVisible()
    qtbot.waitUntil(lambda: window.session.robot_link.state.value == "error", timeout=10000)
    assert f"127.0.0.1:{port}" in window.last_error
    assert not window.progress.isVisible()
    # A second attempt cancelled from the status bar goes back to disconnected.
    window.links.robot.CONNECT_TIMEOUT_S = 2.0
    window.connect_robot("127.0.0.1", port)
    window.cancel_button.click()
    assert window.session.robot_link.state.value == "disconnected"
    assert not window.cancel_button.isVisible()
    # The UI is free at once; the connect job itself ends within its timeout.
    qtbot.waitUntil(lambda: not window.links.robot._executor.busy, timeout=6000)
    assert window.session.robot_link.state.value == "disconnected"


def test_visibility_toggles_opacity_and_needle_controls(loaded, qtbot):
    w = loaded
    w.session.set_plan(Plan.from_ras([0, 0, 0], [5, 0, -40]))
    assert w.scene.target.visible
    item = w.main_tab.objects.item(1)  # "Target"
    assert item.text() == "Target"
    item.setCheckState(Qt.CheckState.Unchecked)
    assert not w.scene.target.visible
    item.setCheckState(Qt.CheckState.Checked)
    assert w.scene.target.visible
    w.main_tab.slice_checks["axial"].setChecked(False)
    assert not w.scene.views["axial"].image_prop.GetVisibility()
    w.main_tab.slice_checks["axial"].setChecked(True)
    assert w.scene.views["axial"].image_prop.GetVisibility()
    w.simulated_tab.mr_opacity.setValue(30)
    assert w.scene.views["3d"].image_property.GetOpacity() == pytest.approx(0.3)
    assert w.simulated_tab.mr_opacity_label.text() == "70 %"
    # The simulated needle follows the robot's depth, bent and turned by the Simulated tab.
    from navapp.geometry import make_rigid, orthonormal_frame

    direction = w.session.plan.direction_lps
    tip = w.session.entry_lps + 20.0 * direction  # the robot reports the tip, 20 mm in
    w.session.set_robot_position(make_rigid(orthonormal_frame(direction), tip))
    w.set_insertion_depth(20.0)
    assert w.scene.needle.visible
    straight_tip = w.scene.needle.tip.copy()
    np.testing.assert_allclose(straight_tip, lps_to_ras(tip), atol=1e-6)
    w.simulated_tab.needle_curvature.setValue(0.01)
    bent_tip = w.scene.needle.tip.copy()
    assert np.linalg.norm(bent_tip - straight_tip) > 1.0
    w.simulated_tab.needle_rotation.setValue(180)
    turned_tip = w.scene.needle.tip.copy()
    assert np.linalg.norm(turned_tip - bent_tip) > 2.0
    assert w.simulated_tab.needle_rotation_label.text() == "180°"


def test_close_while_loading_stops_the_worker(qtbot, tmp_path, no_thread_leak):
    win = MainWindow(recent_path=tmp_path / "recent.json")
    qtbot.addWidget(win)
    win.show()
    task = win.load_demo_volume()
    win.close()
    assert not task.isRunning()
    assert win.session.volume is None


def test_tracking_results_show_the_tracked_tip(loaded):
    from navapp.tracking.result import TipSource, TrackResult, TrackStatus

    w = loaded
    tip = np.array([3.0, -4.0, 5.0])
    result = TrackResult(
        instance=1,
        status=TrackStatus.TRACKED,
        tip_lps=tip,
        tip_pixel=np.array([10.0, 20.0]),
        direction_lps=np.array([0.0, 0.0, 1.0]),
        model=None,
        detection=None,
        prediction=None,
        tip_source=TipSource.FUSED,
        insertion_depth_mm=30.0,
        time_ms=5.0,
    )
    w.session.add_tracking_result(result)
    assert w.tracked_tip.visible
    np.testing.assert_allclose(w.tracked_tip.position, lps_to_ras(tip))
    lost = TrackResult(
        instance=2,
        status=TrackStatus.LOST,
        tip_lps=None,
        tip_pixel=None,
        direction_lps=None,
        model=None,
        detection=None,
        prediction=None,
        tip_source=TipSource.KINEMATICS,
        insertion_depth_mm=30.0,
        time_ms=5.0,
    )
    w.session.add_tracking_result(lost)
    assert not w.tracked_tip.visible


def test_calibration_from_a_file_into_the_robot_tab(window, tmp_path, monkeypatch):
    path = tmp_path / "zframe.txt"
    path.write_text("# Z-frame registration\n1, 0, 0, 5\n0, 1, 0, -3\n0, 0, 1, -80\n")
    monkeypatch.setattr(window, "ask_open_path", lambda *args: str(path))
    window.robot_tab.calibration_load.click()
    np.testing.assert_allclose(window.robot_tab.calibration.matrix()[:3, 3], [5, -3, -80])
    # A non-rigid matrix is refused before anything is sent.
    window.robot_tab.calibration.item(0, 0).setText("2")
    window.send_calibration_ras(window.robot_tab.calibration.matrix())
    assert "not a rigid transform" in window.last_error
    assert not window.robot_tab.calibration_send.isEnabled()  # no robot connected
    window.robot_tab.calibration.item(0, 1).setText("x")
    with pytest.raises(ValueError, match="row 1, column 2"):
        window.robot_tab.calibration.matrix()


def test_dicom_folder_with_two_series_asks_which(window, qtbot, tmp_path, monkeypatch):
    from navapp.imaging import DicomWriteOptions, write_dicom_series

    folder = tmp_path / "two series"
    small = make_volume()
    k, j, i = np.mgrid[0:12, 0:32, 0:32]
    other = Volume.from_geometry(
        (100.0 + i + j + k).astype(np.float32), (2.0, 2.0, 3.0), (-32.0, -32.0, -18.0)
    )
    write_dicom_series(
        small,
        folder,
        DicomWriteOptions(series_description="T2 AX big", series_number=3, uid_seed="a"),
    )
    write_dicom_series(
        other,
        folder,
        DicomWriteOptions(series_description="T1 small", series_number=7, uid_seed="b"),
    )
    offered = []

    def choose(title, label, items, default):
        offered.extend(items)
        return next(n for n, text in enumerate(items) if "T1 small" in text)

    monkeypatch.setattr(window, "choose_item", choose)
    window.open_dicom_folder(folder)
    qtbot.waitUntil(lambda: window.session.volume is not None, timeout=20000)
    assert len(offered) == 2 and "T2 AX big" in offered[0]  # the default (largest MR) first
    assert window.session.volume.size_ijk == (32, 32, 12)
    assert window.session.volume.metadata.series_description == "T1 small"
    # Reset views brings the slices back to the volume centre.
    window.set_slice_point_ras([5.0, 5.0, 5.0])
    window.action_reset_views.trigger()
    np.testing.assert_allclose(window.session.slice_point_lps, window.session.volume.center_lps)


def test_end_to_end_on_the_demo_volume(window, qtbot, tmp_path, monkeypatch):
    """The issue's workflow in one go: File > Open demo volume, clicks, Markups round trip,
    the plan to the in-process virtual robot, EMERGENCY, unload."""
    w = window
    w.action_open_demo.trigger()
    qtbot.waitUntil(lambda: w.session.volume is not None, timeout=30000)
    qtbot.wait(20)
    # Target in the phantom's inclusion (axial plane through its centre), entry 40 mm below.
    w.session.set_slice_point([0.0, 0.0, 0.0])
    target_ras = np.array([-8.0, 5.0, 0.0])
    w.navigation_tab.mode_target.setChecked(True)
    click_at_ras(qtbot, w, "axial", target_ras)
    w.show_point_in_slices("target")
    entry_ras = lps_to_ras(w.session.slice_point_lps) + np.array([-4.0, 0.0, -40.0])
    w.navigation_tab.mode_entry.setChecked(True)
    click_at_ras(qtbot, w, "coronal", entry_ras)
    plan = w.session.plan
    np.testing.assert_allclose(
        plan.target_ras, target_ras, atol=w.scene.slice_view("axial").pixel_spacing_mm
    )
    np.testing.assert_allclose(
        plan.entry_ras, entry_ras, atol=w.scene.slice_view("coronal").pixel_spacing_mm
    )
    assert plan.length_mm == pytest.approx(np.linalg.norm(target_ras - entry_ras), abs=1.0)
    assert w.session.plan_warnings() == ()
    # Markups JSON round trip through the File menu.
    path = tmp_path / "demo plan.mrk.json"
    monkeypatch.setattr(w, "ask_save_path", lambda *args: str(path))
    monkeypatch.setattr(w, "ask_open_path", lambda *args: str(path))
    w.action_save_plan.trigger()
    w.session.set_plan(None)
    w.action_load_plan.trigger()
    assert w.session.plan == plan
    # The virtual robot's verdict, then EMERGENCY.
    robot = robot_setup(w, qtbot)
    w.navigation_tab.send_button.click()
    qtbot.waitUntil(lambda: w.session.robot_verdict is not None, timeout=10000)
    assert w.session.robot_verdict.reachable
    QTest.keyClick(w, Qt.Key.Key_Escape)
    qtbot.waitUntil(lambda: w.session.robot_phase == "EMERGENCY", timeout=10000)
    assert robot.snapshot().phase.value == "EMERGENCY"
    w.action_unload.trigger()
    assert w.session.volume is None


def test_editing_one_coordinate_keeps_the_others_exact(loaded):
    w = loaded
    w.session.set_plan(Plan.from_ras([1.2345, -6.789, 3.14159], [0.0, 0.0, -40.0]))
    w.navigation_tab.target_editor.axes[2].spin.setValue(5.0)  # S only
    np.testing.assert_allclose(w.session.plan.target_ras, [1.2345, -6.789, 5.0])
    w.navigation_tab.entry_editor.axes[0].slider.setValue(-25)  # R slider: -2.5 mm
    np.testing.assert_allclose(w.session.plan.entry_ras, [-2.5, 0.0, -40.0])
