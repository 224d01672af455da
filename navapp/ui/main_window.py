"""The navigation window: four views, the side panel's tabs, menus, status bar.

:class:`MainWindow` is the wiring between the session (the one state), the scene
(VTK views and actors), the link controllers (robot and scanner, off the GUI
thread) and the in-process simulators. Widgets observe the session; user actions
call the window's methods, which change the session or ask a controller.

Nothing here moves the robot on its own: MOVE_TO_TARGET and MANUAL are sent only
from the user's button (MOVE_TO_TARGET after a confirmation).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
from PySide6.QtCore import QPoint, Qt
from PySide6.QtGui import (
    QAction,
    QActionGroup,
    QCloseEvent,
    QImage,
    QKeySequence,
    QPainter,
    QShortcut,
)
from PySide6.QtWidgets import (
    QApplication,
    QFileDialog,
    QGridLayout,
    QInputDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QProgressBar,
    QPushButton,
    QScrollArea,
    QSplitter,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from navapp.errors import InputError, NavappError
from navapp.geometry import (
    is_rigid,
    lps_to_ras,
    matrix_lps_to_ras,
    matrix_ras_to_lps,
    ras_to_lps,
)
from navapp.planning import load_plan, manual_target_pose, save_plan
from navapp.scene import SLICE_VIEW_NAMES, NeedleActor, PointMarker, Scene, TrajectoryLine
from navapp.session import LinkState, Session
from navapp.ui.links import LinkControllers
from navapp.ui.panels import SLICE_RAS_INDEX, MainTab, NavigationTab, RobotTab, SimulatedTab
from navapp.ui.views import ViewPane, offscreen_platform
from navapp.ui.workers import TaskThread

__all__ = ["LAYOUTS", "MainWindow"]

log = logging.getLogger(__name__)

#: View layouts: rows of view names (a name may span: repeated in a row).
LAYOUTS = {
    "Four-up": (("axial", "3d"), ("sagittal", "coronal")),
    "3D and axial": (("axial", "3d"),),
    "3D only": (("3d",),),
    "Axial only": (("axial",),),
}

SHORTCUTS = (
    ("Esc", "EMERGENCY: halt the robot at once"),
    ("Ctrl+Shift+E", "EMERGENCY, also from the app's dialogs"),
    ("T", "place the target under the mouse cursor (slice views)"),
    ("E", "place the entry point under the mouse cursor (slice views)"),
    ("Mouse wheel", "move the slice under the cursor"),
    ("Ctrl+O", "open a DICOM folder"),
    ("Ctrl+Shift+O", "open a NRRD or NIfTI file"),
    ("Ctrl+S", "save the plan (Markups JSON)"),
    ("Ctrl+L", "load a plan"),
    ("Ctrl+R", "reset the views"),
    ("Ctrl+Q", "quit"),
)

RECENT_LIMIT = 8


def default_recent_path() -> Path:
    base = os.environ.get("NAVAPP_CONFIG_DIR")
    if base:
        return Path(base) / "recent.json"
    import platformdirs

    return Path(platformdirs.user_config_dir("navapp")) / "recent.json"


class MainWindow(QMainWindow):
    """The navigation tool's window (see the module docstring).

    Args:
        session: the procedure state (a new one by default).
        recent_path: JSON file listing recent files (default in the user's config dir).
    """

    def __init__(self, session: Session | None = None, recent_path: Path | None = None) -> None:
        super().__init__()
        self.setWindowTitle("navapp - MRI-guided robotic needle navigation")
        self.session = session if session is not None else Session()
        self.scene = Scene(view_size=(300, 300))
        #: The needle tip found by the real-time tracker (session ``tracking`` results).
        self.tracked_tip = self.scene.add_actor(PointMarker(color=(1.0, 0.45, 1.0), radius_mm=1.5))
        #: The needle as the live tracker sees it, from the guide to the tracked tip (orange).
        self.tracked_needle = self.scene.add_actor(
            NeedleActor(color=(1.0, 0.55, 0.05), tip_color=(1.0, 0.45, 1.0), shaft_radius_mm=0.7)
        )
        #: The tracked tip's 95 % interval along the needle (cyan segment through the tip).
        self.tracked_interval = self.scene.add_actor(
            TrajectoryLine(color=(0.16, 0.82, 1.0), width=4.0)
        )
        self.tracked_interval.set_visible(False)
        self.recent_path = Path(recent_path) if recent_path is not None else default_recent_path()
        self.last_error: str | None = None
        self._tasks: set[TaskThread] = set()
        self._current_load: TaskThread | None = None
        self._hover: tuple[str, float, float] | None = None
        self._object_wanted: dict[str, bool] = {}
        self._needle_rotation_deg = 0.0
        self._needle_curvature = 0.0
        self._closing = False
        self._message_boxes: list[QMessageBox] = []

        self.links = LinkControllers(self)

        self._build_views()
        self._build_side_panel()
        self._build_status_bar()
        self._build_menus()
        self._build_shortcuts()
        self.resize(1400, 900)

        self.session.subscribe(self._on_session_change)
        for field in ("volume", "target_lps", "robot_link", "scanner_link", "robot_phase"):
            self._on_session_change(field, self.session.get(field))

    # ================================================================ building
    def _build_views(self) -> None:
        self.panes: dict[str, ViewPane] = {}
        self.view_area = QWidget()
        self.view_grid = QGridLayout(self.view_area)
        self.view_grid.setContentsMargins(0, 0, 0, 0)
        self.view_grid.setSpacing(2)
        for name in ("axial", "3d", "sagittal", "coronal"):
            pane = ViewPane(name, self.scene.views[name])
            pane.clicked.connect(self._view_clicked)
            pane.hovered.connect(self._view_hovered)
            pane.scrolled.connect(self._view_scrolled)
            pane.left.connect(self._view_left)
            self.panes[name] = pane
        self.layout_name = ""
        self.set_layout("Four-up")

    def _build_side_panel(self) -> None:
        side = QWidget()
        side_layout = QVBoxLayout(side)
        side_layout.setContentsMargins(4, 4, 4, 4)
        self.emergency_button = QPushButton("EMERGENCY STOP  [Esc]")
        self.emergency_button.setObjectName("emergency")
        self.emergency_button.setMinimumHeight(64)
        self.emergency_button.setStyleSheet(
            "QPushButton#emergency { background:#d01010; color:white; font-size:20px; font-weight:bold;"
            " border:3px solid #700; border-radius:6px; }"
            " QPushButton#emergency:pressed { background:#900; }"
        )
        self.emergency_button.setToolTip("Halt the robot and disable its motors (Esc)")
        self.emergency_button.clicked.connect(self.emergency)
        side_layout.addWidget(self.emergency_button)

        self.tabs = QTabWidget()
        self.main_tab = MainTab(self)
        self.navigation_tab = NavigationTab(self)
        self.robot_tab = RobotTab(self)
        self.simulated_tab = SimulatedTab(self)
        for tab, title in (
            (self.main_tab, "Main"),
            (self.navigation_tab, "Navigation"),
            (self.robot_tab, "Robot Controller"),
            (self.simulated_tab, "Simulated"),
        ):
            scroll = QScrollArea()
            scroll.setWidgetResizable(True)
            scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
            scroll.setWidget(tab)
            self.tabs.addTab(scroll, title)
        side_layout.addWidget(self.tabs, 1)
        side.setMinimumWidth(450)

        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(self.view_area)
        splitter.addWidget(side)
        splitter.setStretchFactor(0, 3)
        splitter.setStretchFactor(1, 1)
        splitter.setSizes([950, 450])
        self.setCentralWidget(splitter)

    def _build_status_bar(self) -> None:
        bar = self.statusBar()
        self.status_volume = QLabel("no volume")
        self.status_robot = QLabel()
        self.status_scanner = QLabel()
        self.status_cursor = QLabel("cursor: -")
        self.progress = QProgressBar()
        self.progress.setMaximumWidth(180)
        self.progress.setRange(0, 1000)
        self.progress.setVisible(False)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setVisible(False)
        self.cancel_button.clicked.connect(self.cancel_loading)
        for w in (self.status_volume, self.status_robot, self.status_scanner, self.status_cursor):
            w.setTextFormat(Qt.TextFormat.RichText)
            bar.addPermanentWidget(w)
        bar.addPermanentWidget(self.progress)
        bar.addPermanentWidget(self.cancel_button)

    def _build_menus(self) -> None:
        menu = self.menuBar()
        file_menu = menu.addMenu("&File")
        self.action_open_dicom = file_menu.addAction("Open DICOM folder...")
        self.action_open_dicom.setShortcut(QKeySequence("Ctrl+O"))
        self.action_open_dicom.triggered.connect(lambda: self.open_dicom_folder())
        self.action_open_file = file_menu.addAction("Open NRRD / NIfTI file...")
        self.action_open_file.setShortcut(QKeySequence("Ctrl+Shift+O"))
        self.action_open_file.triggered.connect(lambda: self.open_volume_file())
        self.action_open_demo = file_menu.addAction("Open demo volume")
        self.action_open_demo.triggered.connect(self.load_demo_volume)
        self.recent_menu = file_menu.addMenu("Recent files")
        file_menu.addSeparator()
        self.action_save_plan = file_menu.addAction("Save plan...")
        self.action_save_plan.setShortcut(QKeySequence("Ctrl+S"))
        self.action_save_plan.triggered.connect(lambda: self.save_plan())
        self.action_load_plan = file_menu.addAction("Load plan...")
        self.action_load_plan.setShortcut(QKeySequence("Ctrl+L"))
        self.action_load_plan.triggered.connect(lambda: self.load_plan())
        file_menu.addSeparator()
        self.action_unload = file_menu.addAction("Unload volume")
        self.action_unload.triggered.connect(self.unload_volume)
        self.action_save_screenshot = file_menu.addAction("Save screenshot...")
        self.action_save_screenshot.triggered.connect(lambda: self.save_screenshot())
        file_menu.addSeparator()
        self.action_quit = file_menu.addAction("Quit")
        self.action_quit.setShortcut(QKeySequence("Ctrl+Q"))
        self.action_quit.triggered.connect(self.close)
        self._refresh_recent_menu()

        view_menu = menu.addMenu("&View")
        layout_menu = view_menu.addMenu("Layout")
        group = QActionGroup(self)
        self.layout_actions: dict[str, QAction] = {}
        for name in LAYOUTS:
            action = layout_menu.addAction(name)
            action.setCheckable(True)
            action.setChecked(name == self.layout_name)
            action.triggered.connect(lambda _=False, n=name: self.set_layout(n))
            group.addAction(action)
            self.layout_actions[name] = action
        self.action_reset_views = view_menu.addAction("Reset views")
        self.action_reset_views.setShortcut(QKeySequence("Ctrl+R"))
        self.action_reset_views.triggered.connect(self.reset_views)

        help_menu = menu.addMenu("&Help")
        self.action_shortcuts = help_menu.addAction("Keyboard shortcuts")
        self.action_shortcuts.triggered.connect(self.show_shortcuts)
        self.action_about = help_menu.addAction("About navapp")
        self.action_about.triggered.connect(self.show_about)

    def _build_shortcuts(self) -> None:
        self.emergency_shortcuts = []
        # Esc anywhere in the main window; Ctrl+Shift+E even from a dialog of the app.
        for keys, context in (
            ("Esc", Qt.ShortcutContext.WindowShortcut),
            ("Ctrl+Shift+E", Qt.ShortcutContext.ApplicationShortcut),
        ):
            shortcut = QShortcut(QKeySequence(keys), self)
            shortcut.setContext(context)
            shortcut.activated.connect(self.emergency)
            self.emergency_shortcuts.append(shortcut)
        self.target_shortcut = QShortcut(QKeySequence("T"), self)
        self.target_shortcut.activated.connect(lambda: self.place_under_cursor("target"))
        self.entry_shortcut = QShortcut(QKeySequence("E"), self)
        self.entry_shortcut.activated.connect(lambda: self.place_under_cursor("entry"))

    # ================================================================ layout
    def set_layout(self, name: str) -> None:
        """Arrange the views (a name of :data:`LAYOUTS`)."""
        rows = LAYOUTS[name]
        for pane in self.panes.values():
            self.view_grid.removeWidget(pane)
            pane.hide()
        for r, row in enumerate(rows):
            for c, view_name in enumerate(row):
                pane = self.panes[view_name]
                self.view_grid.addWidget(pane, r, c)
                pane.show()
        for r in range(3):
            self.view_grid.setRowStretch(r, 1 if r < len(rows) else 0)
        for c in range(3):
            self.view_grid.setColumnStretch(c, 1 if c < max(len(r) for r in rows) else 0)
        self.layout_name = name
        if hasattr(self, "layout_actions"):
            self.layout_actions[name].setChecked(True)
        self.render_all()

    def reset_views(self) -> None:
        """Slices through the volume centre, zoomed to fit; 3D camera reset."""
        volume = self.session.volume
        if volume is not None:
            self.session.set_slice_point(volume.center_lps)
            for name in SLICE_VIEW_NAMES:
                self.scene.views[name].fit_to_volume()
        self.scene.views["3d"].reset_camera()
        self.render_all()

    def render_all(self) -> None:
        for pane in self.panes.values():
            pane.request_render()

    # ================================================================ session
    def _on_session_change(self, field: str, value) -> None:
        if self._closing:
            return
        s = self.session
        if field == "volume":
            if value is None:
                self._clear_scene_volume()
                self.status_volume.setText("no volume")
            else:
                self.scene.set_volume(value)
                meta = value.metadata
                ni, nj, nk = value.size_ijk
                name = s.volume_name or meta.series_description or "volume"
                self.status_volume.setText(f"volume: <b>{name}</b> ({ni}x{nj}x{nk})")
            self.action_unload.setEnabled(value is not None)
            self.render_all()
        elif field == "slice_point_lps":
            if value is not None:
                self.scene.set_slice_point(lps_to_ras(value))
                self.render_all()
        elif field in ("target_lps", "entry_lps"):
            self._update_plan_actors()
            self.render_all()
        elif field in ("robot_link", "robot_phase"):
            if field == "robot_link":
                self._show_connecting()
            link = s.robot_link
            colour = {"connected": "#1b8a3a", "error": "#c0392b"}.get(link.state.value, "#6b6b6b")
            phase = s.robot_phase
            phase_colour = "#c0392b" if phase == "EMERGENCY" else "#1f4e79"
            self.status_robot.setText(
                f"robot: <span style='color:{colour}'>{link.state.value}</span>"
                f" | phase <b><span style='color:{phase_colour}'>{phase}</span></b>"
            )
        elif field == "scanner_link":
            self._show_connecting()
            self.show_scanner_frames(self.links.scanner.frames_received)
        elif field == "robot_position_lps":
            self._update_robot_actor()
            self.render_all()
        elif field == "insertion_depth_mm":
            self.robot_tab.set_depth(value)
            self._update_robot_actor()
            self.render_all()
        elif field == "tracking":
            self._update_tracking_actor(value)

    def _clear_scene_volume(self) -> None:
        for view in self.scene.views.values():
            view.clear_volume()

    def _update_plan_actors(self) -> None:
        s = self.session
        scene = self.scene
        for key, point, actor in (
            ("target", s.target_lps, scene.target),
            ("entry", s.entry_lps, scene.entry),
        ):
            if point is None:
                actor.set_visible(False)
            else:
                actor.update(lps_to_ras(point))
                actor.set_visible(self._object_wanted.get(key, True))
        plan = s.plan
        if plan is None or plan.is_degenerate:
            scene.trajectory.set_visible(False)
        else:
            scene.trajectory.update(plan.entry_ras, plan.target_ras)
            scene.trajectory.set_visible(self._object_wanted.get("path", True))
        self._update_needle_actor()

    def _guide_pose_lps(self) -> np.ndarray | None:
        """Needle-guide exit pose: the robot's reported tip pose moved back by the depth."""
        pose = self.session.robot_position_lps
        if pose is None:
            return None
        from navapp.guidance import guide_exit_pose

        return guide_exit_pose(pose, self.session.insertion_depth_mm)

    def _update_robot_actor(self) -> None:
        guide = self._guide_pose_lps()
        if guide is None:
            self.scene.robot.set_visible(False)
        else:
            self.scene.robot.update(
                matrix_lps_to_ras(guide), self.session.insertion_depth_mm or 0.0
            )
            self.scene.robot.set_visible(self._object_wanted.get("robot", True))
        self._update_needle_actor()

    def _update_needle_actor(self) -> None:
        """The simulated needle: from the robot's guide along its axis, as deep as the robot
        reports, bent by the Simulated tab's curvature, its bend turned by the rotation slider."""
        guide = self._guide_pose_lps()
        depth = self.session.insertion_depth_mm or 0.0
        if guide is None or depth <= 0.0:
            self.scene.needle.set_visible(False)
            return
        from navapp.guidance import needle_bend_direction

        bend = needle_bend_direction(guide, self._needle_rotation_deg)
        radius = 1.0 / self._needle_curvature if self._needle_curvature > 0 else None
        self.scene.needle.update(
            lps_to_ras(guide[:3, 3]),
            lps_to_ras(guide[:3, 2]),
            float(depth),
            radius,
            lps_to_ras(bend),
        )
        self.scene.needle.set_visible(self._object_wanted.get("needle", True))

    def _update_tracking_actor(self, results) -> None:
        """The latest tracking result: its tip as a magenta marker and, for live guidance
        updates, the tracked needle (both hidden when lost); the tracking panel's numbers."""
        latest = results[-1] if results else None
        tip = getattr(latest, "tip_lps", None)
        wanted = self._object_wanted.get("tracked", True)
        points = getattr(latest, "needle_points_ras", None)
        if points is None:
            self.tracked_needle.set_visible(False)
        else:
            self.tracked_needle.update_points(points)
            self.tracked_needle.set_visible(wanted)
        interval = getattr(latest, "tip_interval_mm", None)
        direction = getattr(latest, "direction_lps", None)
        if tip is None or interval is None or direction is None:
            self.tracked_interval.set_visible(False)
        else:
            reach = interval[0] * np.asarray(direction, dtype=np.float64)
            self.tracked_interval.update(lps_to_ras(tip - reach), lps_to_ras(tip + reach))
            self.tracked_interval.set_visible(wanted and self._object_wanted.get("needle", True))
        if tip is None:
            self.tracked_tip.set_visible(False)
        else:
            ras = lps_to_ras(tip)
            self.tracked_tip.update(ras)
            self.tracked_tip.set_visible(wanted and self._object_wanted.get("needle", True))
            status = getattr(getattr(latest, "status", None), "value", "")
            self.statusBar().showMessage(
                f"tracked tip ({status}): R {ras[0]:.1f} A {ras[1]:.1f} S {ras[2]:.1f} mm", 3000
            )
            if points is not None and self.navigation_tab.tracking.follow_tip.isChecked():
                self.session.set_slice_point(tip)
        self.navigation_tab.tracking.show_results(results, self.links.tracking)
        self.render_all()

    def tracking_changed(self) -> None:
        """Live tracking started or stopped: the panel's button and state."""
        self.navigation_tab.tracking.show_results(self.session.tracking, self.links.tracking)

    def start_tracking(self) -> bool:
        """Start live needle tracking on the scanner's frames (Navigation tab)."""
        return self.links.tracking.start()

    #: The scan plane along the needle runs this far past the planned path (or 60 mm) long.
    NEEDLE_PLANE_MARGIN_MM = 20.0

    def send_plane_along_needle(self) -> bool:
        """PLANE_0 through the robot's needle axis (its reported pose moved back by the depth)."""
        guide = self._guide_pose_lps()
        if guide is None:
            self.show_error("Scan plane", "The robot has not reported its position yet.")
            return False
        plan = self.session.plan
        length = (plan.length_mm if plan is not None else 40.0) + self.NEEDLE_PLANE_MARGIN_MM
        return self.links.scanner.send_plane_along_needle(guide, length)

    def show_tracking_panel(self) -> None:
        """The Navigation tab, scrolled to its live tracking panel."""
        self.tabs.setCurrentIndex(1)
        scroll = self.tabs.widget(1)
        panel = self.navigation_tab.tracking
        scroll.ensureWidgetVisible(panel, 0, 0)
        scroll.verticalScrollBar().setValue(scroll.verticalScrollBar().maximum())

    def show_live_frame(self, frame) -> None:
        """A real-time frame (scanner), drawn at its pose in the 3D view."""
        self.scene.frame.update(frame)
        self.scene.frame.set_visible(self._object_wanted.get("frame", True))
        self.panes["3d"].request_render()

    def set_insertion_depth(self, depth_mm: float | None) -> None:
        """The robot's reported insertion depth (mm), shown and drawn as the needle."""
        self.session.set_insertion_depth(depth_mm)

    # ================================================================ views
    def _view_clicked(self, name: str, x: float, y: float) -> None:
        if self.session.volume is None:
            return
        ras = self.scene.display_to_ras(name, x, y)
        mode = self.navigation_tab.placement_mode()
        if mode == "target":
            self.set_target_ras(ras)
        elif mode == "entry":
            self.set_entry_ras(ras)
        else:
            self.set_slice_point_ras(ras)

    def _view_hovered(self, name: str, x: float, y: float) -> None:
        self._hover = (name, x, y)
        if self.session.volume is None:
            self.status_cursor.setText("cursor: -")
            return
        ras = self.scene.display_to_ras(name, x, y)
        value = self.session.volume.value_at_lps(ras_to_lps(ras))
        text = "outside" if value is None else f"{value:.1f}"
        self.status_cursor.setText(
            f"cursor R {ras[0]:.1f} A {ras[1]:.1f} S {ras[2]:.1f} mm | value {text}"
        )

    def _view_left(self, name: str) -> None:
        if self._hover is not None and self._hover[0] == name:
            self._hover = None

    def _view_scrolled(self, name: str, steps: float) -> None:
        point = self.session.slice_point_lps
        volume = self.session.volume
        if point is None or volume is None:
            return
        # Wheel up moves towards S (axial), A (coronal), R (sagittal), one voxel per notch.
        axis = SLICE_RAS_INDEX[name]
        step_mm = float(np.min(volume.spacing))
        ras = lps_to_ras(point)
        ras[axis] += steps * step_mm
        self.set_slice_point_ras(ras)

    def place_under_cursor(self, which: str) -> bool:
        """Place the target or entry at the slice-view point under the mouse (T / E keys)."""
        if self._hover is None or self.session.volume is None:
            self.statusBar().showMessage("Move the mouse over a slice view first", 3000)
            return False
        name, x, y = self._hover
        ras = self.scene.display_to_ras(name, x, y)
        if which == "target":
            self.set_target_ras(ras)
        else:
            self.set_entry_ras(ras)
        return True

    def set_slice_point_ras(self, ras) -> None:
        self.session.set_slice_point(ras_to_lps(np.asarray(ras, float)))

    def set_slice_visible(self, name: str, visible: bool) -> None:
        """Show or hide a slice (its plane in 3D and its 2D view's image)."""
        self.scene.views["3d"].set_plane_visible(name, visible and self.session.volume is not None)
        self.scene.views[name].image_prop.SetVisibility(visible and self.session.volume is not None)
        self.render_all()

    def set_projections_visible(self, visible: bool) -> None:
        """Path and needles projected (dimmed) onto the slice views, or only their
        parts within each slice's slab."""
        self.scene.set_projections_visible(visible)
        self.render_all()

    def set_plane_opacity(self, opacity: float) -> None:
        """Opacity in [0.05, 1] of the slice planes in the 3D view."""
        self.scene.views["3d"].set_plane_opacity(opacity)
        self.render_all()

    def set_object_visible(self, key: str, visible: bool) -> None:
        """Visibility toggle of a 3D object of the Main tab's list."""
        self._object_wanted[key] = bool(visible)
        scene = self.scene
        if key == "slices_3d":
            for name in SLICE_VIEW_NAMES:
                checked = self.main_tab.slice_checks[name].isChecked()
                scene.views["3d"].set_plane_visible(
                    name, visible and checked and self.session.volume is not None
                )
        elif key in ("target", "entry", "path"):
            self._update_plan_actors()
        elif key == "robot":
            self._update_robot_actor()
            self.simulated_tab.show_robot.blockSignals(True)
            self.simulated_tab.show_robot.setChecked(visible)
            self.simulated_tab.show_robot.blockSignals(False)
        elif key == "needle":
            self._update_needle_actor()
        elif key == "frame":
            if self.links.scanner.frames_received or self.session.tracking:
                scene.frame.set_visible(visible)
        elif key == "tracked":
            self._update_tracking_actor(self.session.tracking)
        self.render_all()

    def set_needle_rotation(self, degrees: float) -> None:
        self._needle_rotation_deg = float(degrees)
        self._update_needle_actor()
        self.render_all()

    def set_needle_curvature(self, curvature_per_mm: float) -> None:
        self._needle_curvature = float(curvature_per_mm)
        self._update_needle_actor()
        self.render_all()

    def set_mr_opacity(self, opacity: float) -> None:
        """Opacity of the MR slices in the 3D view (the thesis' MR transparency slider)."""
        self.scene.views["3d"].image_property.SetOpacity(float(opacity))
        self.panes["3d"].request_render()

    # ================================================================ plan
    def set_target_ras(self, ras) -> None:
        self.session.set_target(ras_to_lps(np.asarray(ras, float)))

    def set_entry_ras(self, ras) -> None:
        self.session.set_entry(ras_to_lps(np.asarray(ras, float)))

    def show_point_in_slices(self, which: str) -> None:
        point = self.session.target_lps if which == "target" else self.session.entry_lps
        if point is not None:
            self.session.set_slice_point(point)

    def save_plan(self, path: str | os.PathLike | None = None) -> Path | None:
        plan = self.session.plan
        if plan is None:
            self.show_error("Save plan", "Place a target and an entry point first.")
            return None
        if path is None:
            path = self.ask_save_path(
                "Save plan", "plan.mrk.json", "Markups JSON (*.mrk.json *.json)"
            )
            if not path:
                return None
        written = save_plan(path, plan)
        self.statusBar().showMessage(f"Plan saved to {written}", 5000)
        self.session.add_log("app", "info", f"plan saved to {written}")
        return written

    def load_plan(self, path: str | os.PathLike | None = None) -> bool:
        read = self._read_file("Load plan", "Markups JSON (*.mrk.json *.json)", path, load_plan)
        if read is None:
            return False
        path, plan = read
        self.session.set_plan(plan)
        self.session.set_slice_point(plan.target_lps)
        self.statusBar().showMessage(f"Plan loaded from {path}", 5000)
        self.session.add_log("app", "info", f"plan loaded from {path}")
        return True

    # ================================================================ volume
    def open_volume_dialog(self) -> None:
        """The Main tab's Load button: a DICOM folder or a NRRD/NIfTI file."""
        box = QMessageBox(self)
        box.setWindowTitle("Load volume")
        box.setText("Load a DICOM series (folder) or a NRRD / NIfTI file?")
        dicom = box.addButton("DICOM folder...", QMessageBox.ButtonRole.AcceptRole)
        other = box.addButton("NRRD / NIfTI file...", QMessageBox.ButtonRole.AcceptRole)
        box.addButton(QMessageBox.StandardButton.Cancel)
        box.exec()
        if box.clickedButton() is dicom:
            self.open_dicom_folder()
        elif box.clickedButton() is other:
            self.open_volume_file()

    def open_dicom_folder(
        self, folder: str | os.PathLike | None = None, series_uid: str | None = None
    ) -> TaskThread | None:
        """Load a DICOM series from ``folder`` (asks with a dialog when None). The folder's
        series are listed first (off the GUI thread); with several, a chooser asks which
        (default: the largest MR series)."""
        if folder is None:
            folder = self.ask_directory("Open DICOM folder")
            if not folder:
                return None
        from navapp.imaging import list_dicom_series, load_dicom_folder

        folder = Path(folder)
        if series_uid is not None:
            return self.start_loading(
                lambda progress, cancelled: load_dicom_folder(
                    folder, series_uid=series_uid, progress=progress, cancel=cancelled
                ),
                str(folder),
                folder.name,
            )

        def listed(series) -> None:
            if not series:
                self.show_error("Open DICOM folder", f"{folder}: no DICOM image series found")
                return
            chosen = 0
            if len(series) > 1:
                labels = [
                    f"{s.description or '(no description)'} - {s.modality}, {s.number_of_frames} images"
                    f" {s.rows}x{s.columns} (series {s.series_number if s.series_number is not None else '?'})"
                    for s in series
                ]
                choice = self.choose_item("Choose a series", f"Series in {folder.name}:", labels, 0)
                if choice is None:
                    return
                chosen = choice
            self.open_dicom_folder(folder, series[chosen].uid)

        return self.start_loading(
            lambda progress, cancelled: list_dicom_series(
                folder, progress=progress, cancel=cancelled
            ),
            None,
            f"{folder.name} (listing series)",
            on_result=listed,
        )

    def open_volume_file(self, path: str | os.PathLike | None = None) -> TaskThread | None:
        """Load a NRRD (.nrrd/.nhdr), NIfTI (.nii/.nii.gz) or DICOM file."""
        if path is None:
            path = self.ask_open_path(
                "Open volume", "Volumes (*.nrrd *.nhdr *.nii *.nii.gz *.dcm);;All files (*)"
            )
            if not path:
                return None
        from navapp.imaging import load_volume

        path = Path(path)
        return self.start_loading(
            lambda progress, cancelled: load_volume(path, progress=progress, cancel=cancelled),
            str(path),
            path.name,
        )

    def load_demo_volume(self) -> TaskThread:
        """File > Open demo volume: the synthetic phantom (written once as a DICOM series in the
        cache folder, then loaded through the DICOM reader)."""
        from navapp.imaging import load_demo_volume

        return self.start_loading(
            lambda progress, cancelled: load_demo_volume(progress=progress, cancel=cancelled),
            None,
            "demo phantom",
        )

    def start_loading(self, load, recent: str | None, name: str, on_result=None) -> TaskThread:
        """Run ``load(progress, cancelled)`` on a worker thread with the progress bar and
        Cancel; its volume goes to the session (or its result to ``on_result``)."""
        if self._current_load is not None:
            self._current_load.cancel()
        task = TaskThread(load, name=f"load {name}")
        self._current_load = task
        self._tasks.add(task)
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setFormat(f"loading {name} %p%")
        self.progress.setVisible(True)
        self.cancel_button.setVisible(True)
        self.statusBar().showMessage(f"Loading {name}...")

        def done():
            self._tasks.discard(task)
            if self._current_load is task:
                self._current_load = None
                self.progress.setVisible(False)
                self.cancel_button.setVisible(False)
                self._show_connecting()

        def succeeded(volume):
            done()
            if self._closing or task.is_cancel_requested():
                return
            if on_result is not None:
                on_result(volume)
                return
            self.session.set_volume(volume, name)
            self.statusBar().showMessage(f"Loaded {name}", 5000)
            self.session.add_log("app", "info", f"volume loaded: {name}")
            for warning in getattr(volume.metadata, "warnings", ()):
                self.session.add_log("app", "info", f"loader: {warning}")
            if recent:
                self._add_recent(recent)

        def failed(exc):
            done()
            if not self._closing:
                message = (
                    str(exc) if isinstance(exc, NavappError) else f"{type(exc).__name__}: {exc}"
                )
                self.show_error("Loading failed", message)

        def cancelled():
            done()
            self.statusBar().showMessage(f"Loading {name} cancelled", 5000)

        task.progressed.connect(self._show_progress)
        task.succeeded.connect(succeeded)
        task.failed.connect(failed)
        task.was_cancelled.connect(cancelled)
        task.finished.connect(lambda: self._tasks.discard(task))
        task.start()
        return task

    def _show_progress(self, fraction: float, text: str) -> None:
        self.progress.setValue(int(max(0.0, min(1.0, fraction)) * 1000))
        if text:
            self.statusBar().showMessage(text)

    def cancel_loading(self) -> None:
        """The status bar's Cancel: stops a load, or a connection still being made."""
        if self._current_load is not None:
            self._current_load.cancel()
            return
        if self.session.robot_link.state is LinkState.CONNECTING:
            self.disconnect_robot()
        if self.session.scanner_link.state is LinkState.CONNECTING:
            self.disconnect_scanner()

    def _show_connecting(self) -> None:
        """While a link is being made (and nothing loads), a busy bar with Cancel."""
        if self._current_load is not None:
            return
        connecting = [
            name
            for name, status in (
                ("robot", self.session.robot_link),
                ("scanner", self.session.scanner_link),
            )
            if status.state is LinkState.CONNECTING
        ]
        self.progress.setVisible(bool(connecting))
        self.cancel_button.setVisible(bool(connecting))
        if connecting:
            self.progress.setRange(0, 0)  # busy indicator
            self.progress.setFormat(f"connecting {' and '.join(connecting)}")
        else:
            self.progress.setRange(0, 1000)

    def unload_volume(self) -> None:
        self.session.set_volume(None)
        self.session.add_log("app", "info", "volume unloaded")

    # ================================================================ recent files
    def recent_files(self) -> list[str]:
        try:
            data = json.loads(self.recent_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return []
        return (
            [str(p) for p in data if isinstance(p, str)][:RECENT_LIMIT]
            if isinstance(data, list)
            else []
        )

    def _add_recent(self, path: str) -> None:
        items = [path] + [p for p in self.recent_files() if p != path]
        try:
            self.recent_path.parent.mkdir(parents=True, exist_ok=True)
            self.recent_path.write_text(
                json.dumps(items[:RECENT_LIMIT], indent=1), encoding="utf-8"
            )
        except OSError as exc:
            log.warning("cannot write the recent files list %s: %s", self.recent_path, exc)
        self._refresh_recent_menu()

    def _refresh_recent_menu(self) -> None:
        self.recent_menu.clear()
        items = self.recent_files()
        for path in items:
            action = self.recent_menu.addAction(path)
            action.triggered.connect(lambda _=False, p=path: self.open_recent(p))
        self.recent_menu.setEnabled(bool(items))

    def open_recent(self, path: str) -> TaskThread | None:
        if Path(path).is_dir():
            return self.open_dicom_folder(path)
        return self.open_volume_file(path)

    # ================================================================ robot and scanner
    def connect_robot(self, host: str, port: int) -> None:
        self.links.robot.connect_to(host, port)

    def disconnect_robot(self) -> None:
        self.links.robot.disconnect()

    def connect_scanner(self, host: str, port: int) -> None:
        self.links.scanner.connect_to(host, port)

    def disconnect_scanner(self) -> None:
        self.links.scanner.disconnect()

    def show_scanner_frames(self, count: int) -> None:
        """Status bar: the scanner link state and the number of frames received."""
        state = self.session.scanner_link.state.value
        colour = {"connected": "#1b8a3a", "error": "#c0392b", "stale": "#b07800"}.get(
            state, "#6b6b6b"
        )
        text = "connected, no image for 2 s" if state == "stale" else state
        frames = f", {count} frames" if count else ""
        self.status_scanner.setText(f"scanner: <span style='color:{colour}'>{text}</span>{frames}")

    def request_phase(self, phase: str) -> None:
        """A workphase button. MOVE_TO_TARGET asks for confirmation first."""
        if phase == "MOVE_TO_TARGET":
            plan = self.session.plan
            detail = "" if plan is None else f"\n\nInsertion depth {plan.length_mm:.1f} mm."
            if not self.confirm(
                "Move to target",
                "The robot will move to the target it accepted." + detail + "\n\nMove now?",
            ):
                self.session.add_log("app", "info", "MOVE_TO_TARGET not confirmed: nothing sent")
                return
        self.links.robot.request_phase(phase)

    def emergency(self) -> None:
        """EMERGENCY: sent at once, ahead of anything queued."""
        self.links.robot.emergency()

    def send_plan_to_robot(self) -> None:
        """Navigation tab's "Send to controller": TARGETING, then TGT_ with the target transform."""
        plan = self.session.plan
        if plan is None or plan.is_degenerate:
            self.show_error(
                "Send to controller", "Place a target and a distinct entry point first."
            )
            return
        self.links.robot.send_target(plan.target_transform_lps(), for_plan=True)

    def send_manual_target(self, ras) -> None:
        """Robot tab: a manually typed target, oriented like the plan (or along the insertion axis)."""
        target_lps = ras_to_lps(np.asarray(ras, float))
        pose = manual_target_pose(target_lps, self.session.plan, self.session.calibration_lps)
        self.links.robot.send_target(
            pose, for_plan=False, on_verdict=self.robot_tab.show_manual_verdict
        )

    def send_calibration_ras(self, matrix_ras) -> None:
        m = np.asarray(matrix_ras, dtype=np.float64)
        if not is_rigid(m):
            self.show_error(
                "Calibration",
                "The calibration matrix is not a rigid transform (rotation columns must be unit"
                " length and orthogonal, last row 0 0 0 1).",
            )
            return
        self.links.robot.send_calibration(matrix_ras_to_lps(m))

    def load_calibration(self, path: str | os.PathLike | None = None) -> bool:
        """Read a 4x4 (RAS) into the calibration table (see :func:`read_matrix_file`)."""
        read = self._read_file(
            "Load calibration", "Matrix (*.txt *.csv);;All files (*)", path, read_matrix_file
        )
        if read is None:
            return False
        self.robot_tab.calibration.set_matrix(read[1])
        return True

    def toggle_virtual_robot(self) -> None:
        self.links.toggle_virtual_robot(
            self.simulated_tab.robot_port.value(), self.simulated_tab.auto_connect.isChecked()
        )

    def toggle_simulated_scanner(self) -> None:
        self.links.toggle_simulated_scanner(
            self.simulated_tab.scanner_port.value(), self.simulated_tab.auto_connect.isChecked()
        )

    def _read_file(self, title: str, filters: str, path, read) -> tuple | None:
        """``(path, read(path))`` for ``path`` or, without one, the file the user picks;
        None when the user cancels or ``read`` raises InputError (shown under ``title``)."""
        if path is None:
            path = self.ask_open_path(title, filters)
            if not path:
                return None
        try:
            return path, read(path)
        except InputError as exc:
            self.show_error(title, str(exc))
            return None

    # ================================================================ dialogs (tests replace these)
    def ask_open_path(self, title: str, filters: str) -> str:
        path, _ = QFileDialog.getOpenFileName(self, title, "", filters)
        return path

    def ask_save_path(self, title: str, default: str, filters: str) -> str:
        path, _ = QFileDialog.getSaveFileName(self, title, default, filters)
        return path

    def ask_directory(self, title: str) -> str:
        return QFileDialog.getExistingDirectory(self, title)

    def choose_item(self, title: str, label: str, items: list[str], default: int) -> int | None:
        item, ok = QInputDialog.getItem(self, title, label, items, default, False)
        return items.index(item) if ok else None

    def confirm(self, title: str, text: str) -> bool:
        answer = QMessageBox.question(
            self,
            title,
            text,
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
            QMessageBox.StandardButton.No,
        )
        return answer == QMessageBox.StandardButton.Yes

    def show_error(self, title: str, text: str) -> None:
        """A non-blocking message box (and the status bar), never a traceback."""
        self.last_error = text
        log.warning("%s: %s", title, text)
        self.statusBar().showMessage(f"{title}: {text}", 10000)
        if self._closing:
            return
        box = QMessageBox(
            QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok, self
        )
        box.setModal(False)
        box.finished.connect(
            lambda _=0, b=box: self._message_boxes.remove(b) if b in self._message_boxes else None
        )
        self._message_boxes.append(box)
        box.show()

    def show_shortcuts(self) -> None:
        rows = "".join(f"<tr><td><b>{k}</b></td><td>{t}</td></tr>" for k, t in SHORTCUTS)
        box = QMessageBox(
            QMessageBox.Icon.Information,
            "Keyboard shortcuts",
            "",
            QMessageBox.StandardButton.Ok,
            self,
        )
        box.setText(f"<table cellspacing=4>{rows}</table>")
        box.setModal(False)
        self._message_boxes.append(box)
        box.show()

    def show_about(self) -> None:
        from navapp import __version__

        box = QMessageBox(
            QMessageBox.Icon.Information, "About navapp", "", QMessageBox.StandardButton.Ok, self
        )
        box.setText(
            f"<b>navapp {__version__}</b><br>Navigation for MRI-guided robotic needle insertion:"
            " planning on pre-operative MR, OpenIGTLink links to the robot (BRP workphases) and"
            " the scanner, real-time needle tracking.<br>Coordinates: LPS inside, RAS on screen"
            " and on the wire."
        )
        box.setModal(False)
        self._message_boxes.append(box)
        box.show()

    # ================================================================ screenshots
    def grab_image(self) -> QImage:
        """The whole window as an image, VTK views included.

        On a real display (X11/Xvfb) the screen is grabbed; under the offscreen
        platform each view's rendered pixels are painted over ``grab()`` at its place.
        """
        for pane in self.panes.values():
            if pane.isVisible():
                pane.render_now()
        QApplication.processEvents()
        if not offscreen_platform() and self.windowHandle() is not None:
            pixmap = self.screen().grabWindow(self.winId())
            if not pixmap.isNull():
                return pixmap.toImage()
        image = self.grab().toImage()
        painter = QPainter(image)
        try:
            ratio = image.devicePixelRatio()
            for pane in self.panes.values():
                if not pane.isVisible():
                    continue
                top_left = pane.interactor.mapTo(self, QPoint(0, 0))
                view_image = pane.to_qimage()
                view_image.setDevicePixelRatio(ratio)
                painter.drawImage(top_left, view_image)
        finally:
            painter.end()
        return image

    def save_screenshot(self, path: str | os.PathLike | None = None) -> Path | None:
        if path is None:
            path = self.ask_save_path("Save screenshot", "navapp.png", "PNG (*.png)")
            if not path:
                return None
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        if not self.grab_image().save(str(out), "PNG"):
            self.show_error("Save screenshot", f"cannot write {out}")
            return None
        return out

    # ================================================================ shutdown
    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Stop workers, links, simulators and rendering; safe to call twice."""
        if self._closing:
            return
        self._closing = True
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            task.wait(int(timeout_s * 1000))
        self._tasks.clear()
        self.links.shutdown(timeout_s)
        for box in self._message_boxes:
            box.close()
        self._message_boxes.clear()
        for pane in self.panes.values():
            pane.close_view()
        self.scene.close()

    def closeEvent(self, event: QCloseEvent) -> None:
        self.shutdown()
        super().closeEvent(event)


def read_matrix_file(path) -> np.ndarray:
    """A 4x4 matrix (RAS, robot to scanner) from a text file: 16 numbers, row by row, or 12
    (the first three rows; the last row is then 0 0 0 1). Commas and semicolons count as
    spaces; lines starting with ``#`` are comments."""
    src = Path(path)
    try:
        text = src.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{src}: cannot read matrix file: {exc}") from exc
    lines = [line for line in text.splitlines() if not line.lstrip().startswith("#")]
    words = " ".join(lines).replace(",", " ").replace(";", " ").split()
    try:
        values = [float(v) for v in words]
    except ValueError as exc:
        raise InputError(f"{src}: not a list of numbers ({exc})") from exc
    if len(values) == 12:
        values = [*values, 0.0, 0.0, 0.0, 1.0]
    if len(values) != 16:
        raise InputError(f"{src}: a 4x4 matrix needs 16 numbers (or 12), got {len(values)}")
    matrix = np.array(values).reshape(4, 4)
    if not np.all(np.isfinite(matrix)):
        raise InputError(f"{src}: the matrix has non-finite values")
    return matrix
