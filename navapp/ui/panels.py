"""The side panel's four tabs (thesis Figures 4.2-4.5): Main, Navigation, Robot Controller,
Simulated.

The tabs are thin: they show the session and turn clicks into calls on the
window's controller (:class:`navapp.ui.main_window.MainWindow`), which owns the
links and the workers. They hold no copy of the plan: every value shown comes
from the session's change notifications.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QRadioButton,
    QSlider,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from navapp.geometry import lps_to_ras
from navapp.guidance import tip_uncertainty_text
from navapp.session import LinkState, volume_box_ras
from navapp.ui.widgets import AxisControl, LinkBox, MatrixTable, PointEditor, number_box

if TYPE_CHECKING:  # pragma: no cover
    from navapp.ui.main_window import MainWindow

__all__ = ["MainTab", "NavigationTab", "RobotTab", "SimulatedTab"]

#: Workphase buttons of the Robot Controller tab, in the protocol's order.
PHASE_BUTTONS = (
    "START_UP",
    "CALIBRATION",
    "PLANNING",
    "TARGETING",
    "MOVE_TO_TARGET",
    "MANUAL",
    "STOP",
)

#: Objects listed in the Main tab with a visibility toggle (scene object names).
SCENE_OBJECTS = (
    ("slices_3d", "Slice planes in 3D"),
    ("target", "Target"),
    ("entry", "Entry"),
    ("path", "Planned path"),
    ("robot", "Robot"),
    ("needle", "Needle"),
    ("frame", "Live MR frame"),
    ("tracked", "Tracked needle (live)"),
)


#: The RAS coordinate each slice moves along: axial S, coronal A, sagittal R.
SLICE_RAS_INDEX = {"axial": 2, "coronal": 1, "sagittal": 0}


class MainTab(QWidget):
    """Volume load/unload, slices, 3D objects, OpenIGTLink links (thesis Fig. 4.2)."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__()
        self.window = window
        layout = QVBoxLayout(self)

        vol_box = QGroupBox("Volume")
        vol = QGridLayout(vol_box)
        self.volume_label = QLabel("no volume loaded")
        self.volume_label.setWordWrap(True)
        self.load_button = QPushButton("Load volume...")
        self.demo_button = QPushButton("Load demo volume")
        self.unload_button = QPushButton("Unload")
        vol.addWidget(self.volume_label, 0, 0, 1, 3)
        vol.addWidget(self.load_button, 1, 0)
        vol.addWidget(self.demo_button, 1, 1)
        vol.addWidget(self.unload_button, 1, 2)
        layout.addWidget(vol_box)

        slice_box = QGroupBox("Slices")
        grid = QGridLayout(slice_box)
        self.slice_checks: dict[str, QCheckBox] = {}
        self.slice_axes: dict[str, AxisControl] = {}
        # axial moves along S, coronal along A, sagittal along R (RAS index 2, 1, 0)
        for row, (name, label) in enumerate((("axial", "S"), ("coronal", "A"), ("sagittal", "R"))):
            check = QCheckBox(name.capitalize())
            check.setChecked(True)
            axis = AxisControl(label)
            grid.addWidget(check, row, 0)
            grid.addWidget(axis, row, 1)
            self.slice_checks[name] = check
            self.slice_axes[name] = axis
            check.toggled.connect(lambda on, n=name: window.set_slice_visible(n, on))
            axis.edited.connect(lambda value, n=name: self._slice_edited(n, value))
        self.plane_opacity = number_box(
            5,
            100,
            100,
            10,
            " %",
            "Opacity of the slice planes in the 3D view: lower it to see the needle, the"
            " path and the live frame behind them",
        )
        grid.addWidget(QLabel("3D planes"), 3, 0)
        grid.addWidget(self.plane_opacity, 3, 1)
        self.plane_opacity.valueChanged.connect(lambda v: window.set_plane_opacity(v / 100.0))
        self.projections = QCheckBox("Path and needles projected onto the slices")
        self.projections.setChecked(True)
        self.projections.setToolTip(
            "Draw the planned path and the needles dimmed where they leave the slice (their"
            " projection onto it); bright where they cross it"
        )
        self.projections.toggled.connect(window.set_projections_visible)
        grid.addWidget(self.projections, 4, 0, 1, 2)
        self.reset_views_button = QPushButton("Reset views")
        grid.addWidget(self.reset_views_button, 5, 0, 1, 2)
        layout.addWidget(slice_box)

        obj_box = QGroupBox("3D objects")
        obj = QVBoxLayout(obj_box)
        self.objects = QListWidget()
        self.objects.setMaximumHeight(150)
        for key, label in SCENE_OBJECTS:
            item = QListWidgetItem(label)
            item.setData(Qt.ItemDataRole.UserRole, key)
            item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable)
            item.setCheckState(Qt.CheckState.Checked)
            self.objects.addItem(item)
        self.objects.itemChanged.connect(self._object_toggled)
        obj.addWidget(self.objects)
        layout.addWidget(obj_box)

        link_box = QGroupBox("OpenIGTLink")
        links = QVBoxLayout(link_box)
        self.robot_link = LinkBox("Robot controller", 18936)
        self.scanner_link = LinkBox("Scanner", 18940)
        links.addWidget(self.robot_link)
        links.addWidget(self.scanner_link)
        scan_row = QHBoxLayout()
        self.start_sequence_button = QPushButton("Start sequence")
        self.stop_sequence_button = QPushButton("Stop sequence")
        self.plane_button = QPushButton("Scan plane along path")
        for b in (self.start_sequence_button, self.stop_sequence_button, self.plane_button):
            scan_row.addWidget(b)
        links.addLayout(scan_row)
        layout.addWidget(link_box)
        layout.addStretch(1)

        self.load_button.clicked.connect(lambda: window.open_volume_dialog())
        self.demo_button.clicked.connect(window.load_demo_volume)
        self.unload_button.clicked.connect(window.unload_volume)
        self.reset_views_button.clicked.connect(window.reset_views)
        self.robot_link.connect_requested.connect(window.connect_robot)
        self.robot_link.disconnect_requested.connect(window.disconnect_robot)
        self.scanner_link.connect_requested.connect(window.connect_scanner)
        self.scanner_link.disconnect_requested.connect(window.disconnect_scanner)
        self.start_sequence_button.clicked.connect(lambda: window.links.scanner.start_sequence())
        self.stop_sequence_button.clicked.connect(lambda: window.links.scanner.stop_sequence())
        self.plane_button.clicked.connect(lambda: window.links.scanner.send_plane_along_path())

        session = window.session
        session.subscribe(
            self._on_change, ["volume", "slice_point_lps", "robot_link", "scanner_link"]
        )
        for field in ("volume", "robot_link", "scanner_link"):
            self._on_change(field, session.get(field))

    def _slice_edited(self, name: str, value: float) -> None:
        point = self.window.session.slice_point_lps
        if point is None:
            return
        ras = lps_to_ras(point)
        ras[SLICE_RAS_INDEX[name]] = value
        self.window.set_slice_point_ras(ras)

    def _object_toggled(self, item: QListWidgetItem) -> None:
        key = item.data(Qt.ItemDataRole.UserRole)
        self.window.set_object_visible(key, item.checkState() == Qt.CheckState.Checked)

    def _on_change(self, field: str, value) -> None:
        if field == "volume":
            loaded = value is not None
            self.unload_button.setEnabled(loaded)
            for axis in self.slice_axes.values():
                axis.setEnabled(loaded)
            if loaded:
                meta = value.metadata
                what = meta.series_description or meta.source or "volume"
                ni, nj, nk = value.size_ijk
                sp = value.spacing
                self.volume_label.setText(
                    f"<b>{what}</b><br>{ni} x {nj} x {nk} voxels, "
                    f"{sp[0]:.2f} x {sp[1]:.2f} x {sp[2]:.2f} mm"
                    + (f", {meta.modality}" if meta.modality else "")
                )
                lo, hi = volume_box_ras(value)
                for name, index in SLICE_RAS_INDEX.items():
                    self.slice_axes[name].set_range(lo[index], hi[index])
            else:
                self.volume_label.setText("no volume loaded")
        elif field == "slice_point_lps" and value is not None:
            ras = lps_to_ras(value)
            for name, index in SLICE_RAS_INDEX.items():
                self.slice_axes[name].set_value(ras[index])
        elif field == "robot_link":
            self.robot_link.show_status(value)
        elif field == "scanner_link":
            self.scanner_link.show_status(value)
            connected = value.state is LinkState.CONNECTED
            for b in (self.start_sequence_button, self.stop_sequence_button, self.plane_button):
                b.setEnabled(connected)


class TrackingPanel(QGroupBox):
    """Live needle tracking: start / stop, status counts, tip, distance to target, time."""

    #: Side (pixels) of the live frame thumbnail.
    IMAGE_SIZE = 170

    def __init__(self, window: MainWindow) -> None:
        super().__init__("Live tracking (scanner frames)")
        self.window = window
        grid = QGridLayout(self)
        self.toggle_button = QPushButton("Start tracking")
        self.toggle_button.setToolTip(
            "Track the needle in the scanner's real-time frames and report its tip to the"
            " robot (NPOS) and the scanner; tracking never moves the robot"
        )
        self.state_label = QLabel("stopped")
        self.plane_button = QPushButton("Scan plane along the needle")
        self.plane_button.setToolTip(
            "PLANE_0 through the robot's needle axis (from its reported pose and depth)"
        )
        self.follow_tip = QCheckBox("Slices follow the tracked tip")
        self.follow_tip.setChecked(True)
        #: Read when tracking starts (fixed while it runs).
        self.needle_diameter = number_box(
            0.2,
            5.0,
            1.2,
            0.05,
            " mm",
            "Outer diameter of the needle (18 G = 1.27 mm, 20 G = 0.91 mm); the simulated"
            " robot's needle sets it when that robot is connected",
            decimals=2,
        )
        self.clock_offset = number_box(
            -10.0,
            10.0,
            0.0,
            0.05,
            " s",
            "Added to each frame's time (the scanner's clock) to put it on this computer's"
            " clock, which stamps the robot's positions; positive when the scanner's clock"
            " is behind",
            decimals=2,
        )
        self.counts_label = QLabel("-")
        self.tip_label = QLabel("-")
        self.distance_label = QLabel("-")
        self.uncertainty_label = QLabel("-")
        self.uncertainty_label.setWordWrap(True)
        self.uncertainty_label.setToolTip(
            "95 % interval of the tracked tip, along and across the needle (cyan ellipse"
            " in the image), and which evidence placed it: the robot's depth alone, the"
            " needle's end seen in the image, or both"
        )
        self.time_label = QLabel("-")
        self.report_label = QLabel("-")
        self.report_label.setWordWrap(True)
        #: The latest tracked frame with the tracked needle drawn on it.
        self.live_image = QLabel("no frame tracked yet")
        self.live_image.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.live_image.setFixedHeight(self.IMAGE_SIZE + 8)
        self.live_image.setToolTip("Latest real-time frame: tracked needle orange, tip magenta")
        grid.addWidget(self.toggle_button, 0, 0)
        grid.addWidget(self.state_label, 0, 1)
        grid.addWidget(self.plane_button, 1, 0)
        grid.addWidget(self.follow_tip, 1, 1)
        for row, (label, widget) in enumerate(
            (
                ("Needle diameter", self.needle_diameter),
                ("Scanner clock offset", self.clock_offset),
                ("Frames", self.counts_label),
                ("Tip (RAS mm)", self.tip_label),
                ("Tip to target", self.distance_label),
                ("Tip uncertainty", self.uncertainty_label),
                ("Time per frame", self.time_label),
                ("Robot (NPOS)", self.report_label),
            ),
            start=2,
        ):
            grid.addWidget(QLabel(label), row, 0)
            grid.addWidget(widget, row, 1)
        grid.addWidget(self.live_image, 10, 0, 1, 2)
        self.toggle_button.clicked.connect(lambda: window.links.tracking.toggle())
        self.plane_button.clicked.connect(lambda: window.send_plane_along_needle())

    def _show_frame(self, update) -> None:
        from PySide6.QtGui import QImage, QPixmap

        from navapp.guidance import tracking_overlay

        rgb = tracking_overlay(update.frame, update)
        rows, cols, _ = rgb.shape
        image = QImage(rgb.data, cols, rows, 3 * cols, QImage.Format.Format_RGB888).copy()
        pixmap = QPixmap.fromImage(image).scaled(
            self.IMAGE_SIZE,
            self.IMAGE_SIZE,
            Qt.AspectRatioMode.KeepAspectRatio,
            Qt.TransformationMode.SmoothTransformation,
        )
        self.live_image.setPixmap(pixmap)

    def show_results(self, results, controller) -> None:
        """Refresh from the session's tracking results and the tracking controller."""
        running = controller.running
        self.toggle_button.setText("Stop tracking" if running else "Start tracking")
        self.state_label.setText("running" if running else "stopped")
        self.needle_diameter.setEnabled(not running)
        self.clock_offset.setEnabled(not running)
        counts = controller.counts
        self.counts_label.setText(
            " · ".join(f"{k} {counts.get(k, 0)}" for k in ("tracked", "predicted", "lost"))
        )
        latest = results[-1] if results else None
        tip = getattr(latest, "tip_ras", None)
        if tip is None:
            self.tip_label.setText("-" if latest is None else "lost")
        else:
            self.tip_label.setText(f"R {tip[0]:.1f}  A {tip[1]:.1f}  S {tip[2]:.1f}")
        distance = getattr(latest, "distance_to_target_mm", None)
        self.distance_label.setText("-" if distance is None else f"{distance:.1f} mm")
        text, warn = tip_uncertainty_text(latest)
        self.uncertainty_label.setText(text)
        self.uncertainty_label.setStyleSheet("color: #c0392b;" if warn else "")
        times = [r.time_ms for r in results[-20:] if hasattr(r, "time_ms")]
        if times:
            self.time_label.setText(
                f"{times[-1]:.1f} ms (median of last {len(times)}: {np.median(times):.1f} ms)"
            )
        else:
            self.time_label.setText("-")
        self.report_label.setText(controller.last_report or "-")
        update = controller.last_update
        if update is not None and update.frame is not None and results:
            self._show_frame(update)


class NavigationTab(QWidget):
    """Target and entry, the planned path, its transform, warnings, send (thesis Fig. 4.3)."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__()
        self.window = window
        layout = QVBoxLayout(self)

        mode_box = QGroupBox("Click in a slice view places")
        mode = QHBoxLayout(mode_box)
        self.mode_none = QRadioButton("nothing (moves slices)")
        self.mode_target = QRadioButton("target [T]")
        self.mode_entry = QRadioButton("entry [E]")
        self.mode_target.setChecked(True)
        for b in (self.mode_none, self.mode_target, self.mode_entry):
            mode.addWidget(b)
        layout.addWidget(mode_box)

        self.target_editor, self.target_show = self._point_box(layout, "Target point")
        self.entry_editor, self.entry_show = self._point_box(layout, "Entry point")

        path_box = QGroupBox("Planned path")
        pb = QVBoxLayout(path_box)
        form = QFormLayout()
        self.length_label = QLabel("-")
        self.angles_label = QLabel("-")
        form.addRow("Insertion depth", self.length_label)
        form.addRow("Angles to robot axis", self.angles_label)
        pb.addLayout(form)
        pb.addWidget(QLabel("Target transform (RAS, z along entry to target)"))
        self.transform = MatrixTable()
        self.transform.clear_matrix()
        pb.addWidget(self.transform)
        self.warnings_label = QLabel()
        self.warnings_label.setWordWrap(True)
        pb.addWidget(self.warnings_label)
        layout.addWidget(path_box)

        buttons = QGridLayout()
        self.save_button = QPushButton("Save plan...")
        self.load_button = QPushButton("Load plan...")
        self.clear_button = QPushButton("Clear plan")
        self.send_button = QPushButton("Send to controller")
        self.send_button.setStyleSheet("font-weight: bold;")
        buttons.addWidget(self.save_button, 0, 0)
        buttons.addWidget(self.load_button, 0, 1)
        buttons.addWidget(self.clear_button, 0, 2)
        buttons.addWidget(self.send_button, 1, 0, 1, 3)
        layout.addLayout(buttons)
        self.verdict_label = QLabel("No target sent.")
        self.verdict_label.setWordWrap(True)
        layout.addWidget(self.verdict_label)
        self.tracking = TrackingPanel(window)
        layout.addWidget(self.tracking)
        layout.addStretch(1)

        self.target_editor.edited.connect(window.set_target_ras)
        self.entry_editor.edited.connect(window.set_entry_ras)
        self.target_show.clicked.connect(lambda: window.show_point_in_slices("target"))
        self.entry_show.clicked.connect(lambda: window.show_point_in_slices("entry"))
        self.save_button.clicked.connect(lambda: window.save_plan())
        self.load_button.clicked.connect(lambda: window.load_plan())
        self.clear_button.clicked.connect(lambda: window.session.set_plan(None))
        self.send_button.clicked.connect(window.send_plan_to_robot)

        s = window.session
        s.subscribe(
            self._on_change,
            ["volume", "target_lps", "entry_lps", "robot_verdict", "calibration_lps", "robot_link"],
        )
        self._refresh()

    @staticmethod
    def _point_box(layout: QVBoxLayout, title: str) -> tuple[PointEditor, QPushButton]:
        """A group box with a point editor and its "Show in slices" button, added to ``layout``."""
        box = QGroupBox(title)
        inner = QVBoxLayout(box)
        editor = PointEditor()
        show = QPushButton("Show in slices")
        inner.addWidget(editor)
        inner.addWidget(show)
        layout.addWidget(box)
        return editor, show

    def placement_mode(self) -> str | None:
        if self.mode_target.isChecked():
            return "target"
        if self.mode_entry.isChecked():
            return "entry"
        return None

    def _on_change(self, field: str, value) -> None:
        if field == "volume" and value is not None:
            lo, hi = volume_box_ras(value)
            margin = 50.0
            self.target_editor.set_ranges(lo - margin, hi + margin)
            self.entry_editor.set_ranges(lo - margin, hi + margin)
        self._refresh()

    def _refresh(self) -> None:
        s = self.window.session
        for point, editor, show in (
            (s.target_lps, self.target_editor, self.target_show),
            (s.entry_lps, self.entry_editor, self.entry_show),
        ):
            if point is not None:
                editor.set_ras(lps_to_ras(point))
            show.setEnabled(point is not None)
        plan = s.plan
        connected = s.robot_link.state is LinkState.CONNECTED
        self.save_button.setEnabled(plan is not None)
        self.send_button.setEnabled(plan is not None and not plan.is_degenerate and connected)
        if plan is None or plan.is_degenerate:
            self.length_label.setText("-" if plan is None else "0.0 mm")
            self.angles_label.setText("-")
            self.transform.clear_matrix()
        else:
            self.length_label.setText(f"<b>{plan.length_mm:.1f} mm</b>")
            a = plan.angles(s.calibration_lps)
            self.angles_label.setText(
                f"{a.total_deg:.1f}° (horizontal {a.horizontal_deg:+.1f}°, vertical {a.vertical_deg:+.1f}°)"
            )
            self.transform.set_matrix(plan.target_transform_ras())
        warnings = s.plan_warnings()
        if warnings:
            self.warnings_label.setText(
                "<br>".join(
                    f"<span style='color:#c0392b'>&#9888; {w.message}</span>" for w in warnings
                )
            )
        else:
            self.warnings_label.setText("")
        verdict = s.robot_verdict
        if verdict is None:
            if plan is None:
                self.verdict_label.setText("Place a target and an entry point.")
            elif not connected:
                self.verdict_label.setText("Connect the robot controller to send the plan.")
            else:
                self.verdict_label.setText("Plan not sent yet.")
        elif verdict.reachable:
            pos = ""
            if verdict.reachable_pose_lps is not None:
                r = lps_to_ras(verdict.reachable_pose_lps[:3, 3])
                pos = f" at R {r[0]:.1f}, A {r[1]:.1f}, S {r[2]:.1f}"
            self.verdict_label.setText(
                f"<span style='color:#1b8a3a'><b>Reachable</b></span>: the robot can reach the target{pos}."
            )
        else:
            self.verdict_label.setText(
                f"<span style='color:#c0392b'><b>Refused</b></span>: {verdict.reason or 'target not reachable'}"
            )


class RobotTab(QWidget):
    """Workphases, command log, position, manual targets, calibration (thesis Fig. 4.4)."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__()
        self.window = window
        layout = QVBoxLayout(self)

        phase_box = QGroupBox("Workphase")
        pg = QGridLayout(phase_box)
        self.phase_label = QLabel()
        pg.addWidget(self.phase_label, 0, 0, 1, 4)
        self.phase_buttons: dict[str, QPushButton] = {}
        for n, name in enumerate(PHASE_BUTTONS):
            button = QPushButton(name)
            button.clicked.connect(lambda _=False, p=name: window.request_phase(p))
            pg.addWidget(button, 1 + n // 4, n % 4)
            self.phase_buttons[name] = button
        layout.addWidget(phase_box)

        pos_box = QGroupBox("Robot position")
        pf = QFormLayout(pos_box)
        self.position_label = QLabel("-")
        self.distance_label = QLabel("-")
        self.depth_label = QLabel("-")
        pf.addRow("Current position (RAS)", self.position_label)
        pf.addRow("Distance to target", self.distance_label)
        pf.addRow("Insertion depth", self.depth_label)
        layout.addWidget(pos_box)

        manual_box = QGroupBox("Manual target (RAS)")
        mb = QVBoxLayout(manual_box)
        self.manual_editor = PointEditor()
        mb.addWidget(self.manual_editor)
        row = QHBoxLayout()
        self.manual_from_plan = QPushButton("Take planned target")
        self.manual_send = QPushButton("Send manual target")
        row.addWidget(self.manual_from_plan)
        row.addWidget(self.manual_send)
        mb.addLayout(row)
        self.manual_verdict = QLabel("")
        self.manual_verdict.setWordWrap(True)
        mb.addWidget(self.manual_verdict)
        layout.addWidget(manual_box)

        cal_box = QGroupBox("Calibration (robot to scanner, RAS)")
        cb = QVBoxLayout(cal_box)
        self.calibration = MatrixTable(editable=True)
        cb.addWidget(self.calibration)
        row = QHBoxLayout()
        self.calibration_load = QPushButton("Load from file...")
        self.calibration_send = QPushButton("Send calibration")
        row.addWidget(self.calibration_load)
        row.addWidget(self.calibration_send)
        cb.addLayout(row)
        layout.addWidget(cal_box)

        log_box = QGroupBox("Commands and acknowledgements")
        lb = QVBoxLayout(log_box)
        self.log_table = QTableWidget(0, 4)
        self.log_table.setHorizontalHeaderLabels(["time", "kind", "message", "code"])
        header = self.log_table.horizontalHeader()
        header.setSectionResizeMode(0, QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(1, QHeaderView.ResizeMode.ResizeToContents)
        header.setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        header.setSectionResizeMode(3, QHeaderView.ResizeMode.ResizeToContents)
        self.log_table.verticalHeader().setVisible(False)
        self.log_table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.log_table.setMinimumHeight(140)
        lb.addWidget(self.log_table)
        layout.addWidget(log_box, 1)

        self.manual_from_plan.clicked.connect(self._take_plan)
        self.manual_send.clicked.connect(
            lambda: window.send_manual_target(self.manual_editor.ras())
        )
        self.calibration_load.clicked.connect(lambda: window.load_calibration())
        self.calibration_send.clicked.connect(self._send_calibration)

        s = window.session
        s.subscribe(
            self._on_change,
            [
                "robot_phase",
                "robot_position_lps",
                "target_lps",
                "log",
                "robot_link",
                "calibration_lps",
            ],
        )
        self._shown_log = 0
        self._on_change("robot_phase", s.robot_phase)
        self._on_change("robot_link", s.robot_link)

    def _take_plan(self) -> None:
        target = self.window.session.target_lps
        if target is not None:
            self.manual_editor.set_ras(lps_to_ras(target))

    def _send_calibration(self) -> None:
        try:
            matrix = self.calibration.matrix()
        except ValueError as exc:
            self.window.show_error("Calibration", f"Calibration matrix: {exc}")
            return
        self.window.send_calibration_ras(matrix)

    def show_manual_verdict(self, verdict) -> None:
        if verdict.reachable:
            self.manual_verdict.setText(
                "<span style='color:#1b8a3a'><b>Reachable</b></span> (manual target)"
            )
        else:
            self.manual_verdict.setText(
                f"<span style='color:#c0392b'><b>Refused</b></span>: {verdict.reason or 'not reachable'}"
            )

    def set_depth(self, depth_mm: float | None) -> None:
        self.depth_label.setText("-" if depth_mm is None else f"{depth_mm:.1f} mm")

    def _on_change(self, field: str, value) -> None:
        s = self.window.session
        if field == "robot_phase":
            colour = "#c0392b" if value == "EMERGENCY" else "#1f4e79"
            self.phase_label.setText(
                f"Current phase: <b><span style='color:{colour}'>{value}</span></b>"
            )
        elif field == "robot_link":
            connected = value.state is LinkState.CONNECTED
            for button in self.phase_buttons.values():
                button.setEnabled(connected)
            self.manual_send.setEnabled(connected)
            self.calibration_send.setEnabled(connected)
        elif field == "calibration_lps" and value is not None:
            from navapp.geometry import matrix_lps_to_ras

            self.calibration.set_matrix(matrix_lps_to_ras(value))
        elif field == "log":
            self._append_log(value)
        if field in ("robot_position_lps", "target_lps"):
            pose = s.robot_position_lps
            if pose is None:
                self.position_label.setText("-")
            else:
                r = lps_to_ras(pose[:3, 3])
                self.position_label.setText(f"R {r[0]:.1f}, A {r[1]:.1f}, S {r[2]:.1f} mm")
            d = s.distance_to_target_mm()
            self.distance_label.setText("-" if d is None else f"{d:.1f} mm")

    def _append_log(self, entries) -> None:
        new = [e for e in entries if e.source in ("robot", "app", "scanner")]
        if len(new) < self._shown_log:
            self.log_table.setRowCount(0)
            self._shown_log = 0
        for entry in new[self._shown_log :]:
            row = self.log_table.rowCount()
            self.log_table.insertRow(row)
            values = (
                entry.clock,
                f"{entry.source} {entry.kind}",
                entry.text,
                "" if entry.code is None else str(entry.code),
            )
            for col, text in enumerate(values):
                item = QTableWidgetItem(text)
                if entry.kind in ("refused", "timeout", "error"):
                    item.setForeground(Qt.GlobalColor.red)
                self.log_table.setItem(row, col, item)
        self._shown_log = len(new)
        self.log_table.scrollToBottom()


class SimulatedTab(QWidget):
    """Virtual robot in 3D, needle rotation, MR transparency, simulators (thesis Fig. 4.5)."""

    def __init__(self, window: MainWindow) -> None:
        super().__init__()
        self.window = window
        layout = QVBoxLayout(self)

        sim_box = QGroupBox("Simulators (in-process, loopback)")
        sg = QGridLayout(sim_box)
        self.robot_port, self.robot_button, self.robot_state = self._simulator_rows(
            sg, 0, "Virtual robot port", "Start virtual robot"
        )
        self.scanner_port, self.scanner_button, self.scanner_state = self._simulator_rows(
            sg, 2, "Simulated scanner port", "Start simulated scanner"
        )
        self.auto_connect = QCheckBox("Connect to them when started")
        self.auto_connect.setChecked(True)
        sg.addWidget(self.auto_connect, 4, 0, 1, 2)
        self.insert_button = QPushButton("Insert needle to target (virtual robot)")
        self.insert_button.setToolTip(
            "Simulated insertion: the virtual robot must be in MOVE_TO_TARGET at the target pose"
        )
        self.insert_button.setEnabled(False)
        sg.addWidget(self.insert_button, 5, 0, 1, 2)
        layout.addWidget(sim_box)

        view_box = QGroupBox("Simulated view")
        vf = QFormLayout(view_box)
        self.needle_rotation = QSlider(Qt.Orientation.Horizontal)
        self.needle_rotation.setRange(0, 360)
        self.needle_rotation_label = QLabel("0°")
        row = QHBoxLayout()
        row.addWidget(self.needle_rotation, 1)
        row.addWidget(self.needle_rotation_label)
        vf.addRow("Needle rotation", row)
        self.mr_opacity = QSlider(Qt.Orientation.Horizontal)
        self.mr_opacity.setRange(0, 100)
        self.mr_opacity.setValue(100)
        self.mr_opacity_label = QLabel("0 %")
        row2 = QHBoxLayout()
        row2.addWidget(self.mr_opacity, 1)
        row2.addWidget(self.mr_opacity_label)
        vf.addRow("MR transparency", row2)
        self.show_robot = QCheckBox("Show robot in 3D")
        self.show_robot.setChecked(True)
        vf.addRow(self.show_robot)
        self.needle_curvature = number_box(0.0, 0.02, 0.0, 0.001, " 1/mm", decimals=4)
        vf.addRow("Needle curvature", self.needle_curvature)
        layout.addWidget(view_box)
        layout.addStretch(1)

        self.robot_button.clicked.connect(window.toggle_virtual_robot)
        self.scanner_button.clicked.connect(window.toggle_simulated_scanner)
        self.insert_button.clicked.connect(lambda: window.links.simulators.insert_needle())
        self.needle_rotation.valueChanged.connect(self._rotation)
        self.mr_opacity.valueChanged.connect(self._opacity)
        self.show_robot.toggled.connect(lambda on: window.set_object_visible("robot", on))
        self.needle_curvature.valueChanged.connect(window.set_needle_curvature)

    @staticmethod
    def _simulator_rows(
        grid: QGridLayout, row: int, port_label: str, start_text: str
    ) -> tuple[QSpinBox, QPushButton, QLabel]:
        """A simulator's port (0 = any free one), start button and state in rows ``row``
        and ``row + 1`` of ``grid``."""
        port = QSpinBox()
        port.setRange(0, 65535)
        port.setValue(0)
        port.setSpecialValueText("any free port")
        button = QPushButton(start_text)
        state = QLabel("stopped")
        grid.addWidget(QLabel(port_label), row, 0)
        grid.addWidget(port, row, 1)
        grid.addWidget(button, row + 1, 0)
        grid.addWidget(state, row + 1, 1)
        return port, button, state

    def _rotation(self, degrees: int) -> None:
        self.needle_rotation_label.setText(f"{degrees}°")
        self.window.set_needle_rotation(float(degrees))

    def _opacity(self, value: int) -> None:
        self.mr_opacity_label.setText(f"{100 - value} %")
        self.window.set_mr_opacity(value / 100.0)

    def show_simulators(self, robot_port: int | None, scanner_port: int | None) -> None:
        self.robot_button.setText("Stop virtual robot" if robot_port else "Start virtual robot")
        self.insert_button.setEnabled(bool(robot_port))
        self.robot_state.setText(
            f"listening on 127.0.0.1:{robot_port}" if robot_port else "stopped"
        )
        self.scanner_button.setText(
            "Stop simulated scanner" if scanner_port else "Start simulated scanner"
        )
        self.scanner_state.setText(
            f"listening on 127.0.0.1:{scanner_port}" if scanner_port else "stopped"
        )
