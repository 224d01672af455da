"""The window's link controllers: robot and scanner off the GUI thread, and the simulators.

- :class:`RobotController` owns a :class:`navapp.robot.link.RobotLink`. Every
  request (connect, workphase, calibration, target) runs on one serial worker
  thread, because each waits for the acknowledgements the protocol promises; the
  outcome comes back to the GUI thread and into the session (phase, verdict,
  log). EMERGENCY does not queue behind anything: it is sent from its own short
  thread at once. Position updates arrive on the link's reader thread and are
  relayed to the GUI thread by a queued signal.
- :class:`ScannerController` owns a :class:`navapp.scanner.ScannerLink` (frames in,
  scan plane out), the same way.
- :class:`Simulators` runs the virtual robot and the simulated scanner in-process
  on loopback, so the app works with no hardware.
- :class:`TrackingController` runs live needle tracking
  (:class:`navapp.guidance.GuidanceLoop` on a :class:`navapp.ui.workers.TrackingWorker`
  thread) on the scanner's frames with the robot's pose and depth; updates go into
  the session. It reports the tracked tip (NPOS, NEEDLE_TIP) and never moves the robot.

Nothing here commands motion on its own: MOVE_TO_TARGET and MANUAL go out only
from :meth:`RobotController.request_phase`, which the user's button calls.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Any

import numpy as np
from PySide6.QtCore import QObject, Signal, Slot

from navapp.session import LinkState, LinkStatus
from navapp.ui.workers import SerialExecutor, TrackingWorker

if TYPE_CHECKING:  # pragma: no cover
    from navapp.ui.main_window import MainWindow

__all__ = [
    "LinkControllers",
    "RobotController",
    "ScannerController",
    "Simulators",
    "TrackingController",
]

log = logging.getLogger(__name__)


class _Relay(QObject):
    """Carries callbacks from link threads to the GUI thread (queued signal)."""

    call = Signal(object, object)

    def __init__(self) -> None:
        super().__init__()
        self.call.connect(self._run)

    @Slot(object, object)
    def _run(self, fn, value) -> None:
        try:
            fn(value)
        except Exception:
            log.exception("GUI update from a link thread failed")

    def post(self, fn, value=None) -> None:
        self.call.emit(fn, value)


_LINK_STATES = {
    "connected": LinkState.CONNECTED,
    "connecting": LinkState.CONNECTING,
    "stale": LinkState.STALE,
    "disconnected": LinkState.CONNECTING,  # the client reconnects by itself
}


class _LinkController:
    """What the robot and scanner controllers share: one link at a time, its status in the
    session, its requests on a serial worker, its threads stopped on shutdown.

    A subclass names its peer (``NAME``, ``THREAD_NAME``), reads and writes its session
    status (``_status``, ``_set_status``), opens its link (``_open``) and subscribes to
    it (``_listen``).
    """

    CONNECT_TIMEOUT_S = 5.0
    NAME = ""
    THREAD_NAME = ""

    def __init__(self, window: MainWindow, relay: _Relay) -> None:
        self.window = window
        self.session = window.session
        self.relay = relay
        self.link: Any = None
        self._executor: SerialExecutor | None = None
        self._removers: list = []
        self._side_threads: list[threading.Thread] = []

    def _status(self) -> LinkStatus:
        raise NotImplementedError

    def _set_status(self, status: LinkStatus) -> None:
        raise NotImplementedError

    def _open(self, host: str, port: int) -> Any:
        raise NotImplementedError

    def _listen(self, link, post) -> list:
        """Subscribe to ``link`` through ``post`` (queued); returns the remove callables."""
        raise NotImplementedError

    def _connected_job(self, link) -> None:
        """Runs on the worker after a successful connect (before the status says so)."""

    def _connected(self, link) -> None:
        """Runs on the GUI thread once the status says connected."""

    # ------------------------------------------------------------ connection
    @property
    def connected(self) -> bool:
        return self.link is not None and self._status().state is LinkState.CONNECTED

    def _jobs(self) -> SerialExecutor:
        if self._executor is None:
            self._executor = SerialExecutor(self.THREAD_NAME)
        return self._executor

    def _spawn(self, target, name: str) -> None:
        """Run ``target`` on a short daemon thread, joined on shutdown."""
        self._side_threads = [t for t in self._side_threads if t.is_alive()]
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._side_threads.append(thread)
        thread.start()

    def connect_to(self, host: str, port: int) -> None:
        """Connect (off the GUI thread); the link state shows in the session."""
        if self.link is not None:
            self.disconnect()
        host = host or "127.0.0.1"
        self._set_status(LinkStatus(LinkState.CONNECTING, host, int(port)))
        link = self._open(host, int(port))
        self.link = link
        self._removers = self._listen(link, self.relay.post)

        timeout = self.CONNECT_TIMEOUT_S

        def connect() -> bool:
            ok = link.connect(timeout=timeout)
            if link is not self.link:  # cancelled meanwhile: make sure it stays closed
                link.close()
                return False
            if ok:
                self._connected_job(link)
            return ok

        def done(ok, error) -> None:
            if link is not self.link:
                return
            if ok:
                self._set_status(LinkStatus(LinkState.CONNECTED, host, int(port)))
                self._connected(link)
            else:
                reason = str(error) if error else "no answer"
                self._drop_link()
                self._set_status(LinkStatus(LinkState.ERROR, host, int(port), reason))
                self.window.show_error(
                    f"{self.NAME.capitalize()} link",
                    f"Cannot connect to the {self.NAME} at {host}:{port}: {reason}",
                )

        self._jobs().submit(connect, done)

    def disconnect(self) -> None:
        if self.link is None:
            return
        self._drop_link()
        status = self._status()
        self._set_status(LinkStatus(LinkState.DISCONNECTED, status.host, status.port))

    def _drop_link(self) -> None:
        for remove in self._removers:
            remove()
        self._removers = []
        link, self.link = self.link, None
        if link is not None:
            # Closed from its own thread, so that a connect still waiting gives up at once.
            self._spawn(link.close, "link-close")

    def _on_state(self, value) -> None:
        link, state = value
        if link is not self.link:
            return
        current = self._status()
        if current.state is LinkState.CONNECTING and state.value != "connected":
            return  # the connect job decides
        message = "reconnecting" if state.value == "disconnected" else ""
        self._set_status(LinkStatus(_LINK_STATES[state.value], current.host, current.port, message))

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """True when no request is queued or running (for tests and the demo)."""
        import time

        deadline = time.monotonic() + timeout_s
        while self._executor is not None and self._executor.busy:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def shutdown(self, timeout_s: float = 10.0) -> None:
        link = self.link
        for remove in self._removers:
            remove()
        self._removers = []
        self.link = None
        for thread in self._side_threads:
            thread.join(timeout_s)
        self._side_threads = []
        if self._executor is not None:
            self._executor.shutdown(timeout_s)
            self._executor = None
        if link is not None:
            link.close()


class RobotController(_LinkController):
    """The robot link of the window (see the module docstring)."""

    NAME = "robot"
    THREAD_NAME = "robot-commands"

    def _status(self) -> LinkStatus:
        return self.session.robot_link

    def _set_status(self, status: LinkStatus) -> None:
        self.session.set_robot_link(status)

    def _open(self, host: str, port: int):
        from navapp.robot.link import RobotLink

        return RobotLink(host, port, timeout_s=2.0, poll_rate_hz=5.0)

    def _listen(self, link, post) -> list:
        return [
            link.add_phase_listener(lambda phase: post(self._on_phase, (link, phase))),
            link.add_position_listener(lambda pos: post(self._on_position, (link, pos))),
            link.add_log_listener(lambda entry: post(self._on_log, (link, entry))),
            link.add_state_listener(lambda state: post(self._on_state, (link, state))),
        ]

    def _connected(self, link) -> None:
        link.start_polling()  # position polls never move the robot

    # ------------------------------------------------------------ link events (GUI thread)
    def _on_phase(self, value) -> None:
        link, phase = value
        if link is self.link:
            self.session.set_robot_phase(phase.value)

    def _on_position(self, value) -> None:
        link, position = value
        if link is not self.link:
            return
        self.session.set_robot_position(position.pose_lps)
        self.window.set_insertion_depth(position.insertion_depth_mm)

    def _on_log(self, value) -> None:
        link, entry = value
        if link is self.link:
            self.session.add_log("robot", entry.kind, entry.text, entry.code, time_s=entry.time_s)

    # ------------------------------------------------------------ requests
    def _require_link(self, what: str) -> bool:
        if self.link is None or self.session.robot_link.state not in (
            LinkState.CONNECTED,
            LinkState.STALE,
        ):
            self.window.show_error(
                what, "The robot controller is not connected (Main tab, OpenIGTLink)."
            )
            return False
        return True

    def request_phase(self, phase: str) -> None:
        """A workphase button (the window has asked for MOVE_TO_TARGET's confirmation)."""
        if phase == "EMERGENCY":
            self.emergency()
            return
        if not self._require_link(phase):
            return
        link = self.link
        if phase == "MOVE_TO_TARGET":
            job = link.move_to_target
        elif phase == "MANUAL":
            job = link.manual
        else:

            def job():
                return link.request_phase(phase)

        self.session.add_log("app", "info", f"user requested {phase}")
        self._jobs().submit(job, lambda outcome, error: self._phase_done(phase, outcome, error))

    def _phase_done(self, phase: str, outcome, error) -> None:
        if error is not None:
            self.window.show_error(phase, f"{phase} failed: {error}")
            return
        if outcome.phase is not None:
            self.session.set_robot_phase(outcome.phase.value)
        if not outcome.accepted:
            self.window.statusBar().showMessage(outcome.describe(), 8000)

    def emergency(self) -> None:
        """EMERGENCY at once, on its own thread (never behind a queued request)."""
        self.session.add_log("app", "info", "EMERGENCY pressed")
        link = self.link
        if link is None:
            self.window.statusBar().showMessage("EMERGENCY: no robot connected", 8000)
            return

        def send() -> None:
            try:
                outcome = link.emergency()
            except Exception as exc:  # a broken link must not swallow the press silently
                self.relay.post(
                    lambda e: self.window.show_error("EMERGENCY", f"EMERGENCY failed: {e}"), exc
                )
                return
            self.relay.post(lambda o: self._phase_done("EMERGENCY", o, None), outcome)

        self._spawn(send, "robot-emergency")

    def send_target(self, pose_lps: np.ndarray, for_plan: bool = True, on_verdict=None) -> None:
        """PLANNING and TARGETING when not there yet (phases that move nothing), then TGT_.

        With ``for_plan`` the verdict belongs to the session's plan (Navigation tab,
        warnings); otherwise (a manual target) it goes to ``on_verdict`` only.
        """
        if not self._require_link("Send to controller"):
            return
        link = self.link
        pose = np.array(pose_lps, dtype=np.float64)
        plan = self.session.plan

        def job():
            if link.phase.value != "TARGETING":
                if link.phase.value != "PLANNING":
                    planning = link.planning()
                    if not planning.accepted:
                        return planning
                entered = link.targeting()
                if not entered.accepted:
                    return entered
            return link.send_target(pose)

        def done(outcome, error) -> None:
            if error is not None:
                self.window.show_error("Send to controller", str(error))
                return
            if outcome.command != "TGT":
                self.window.show_error(
                    "Send to controller",
                    f"The robot did not enter {outcome.command}: {outcome.describe()}."
                    + (" Calibrate it first (Robot Controller tab)." if outcome.code == 13 else ""),
                )
                return
            from navapp.planning import RobotVerdict

            if outcome.timed_out:
                self.window.show_error("Send to controller", outcome.describe())
                return
            verdict = RobotVerdict(
                reachable=outcome.accepted,
                reason="" if outcome.accepted else (outcome.message or f"code {outcome.code}"),
                reachable_pose_lps=outcome.pose_lps,
            )
            if on_verdict is not None:
                on_verdict(verdict)
            if for_plan and self.session.plan == plan:  # not if the plan changed meanwhile
                self.session.set_robot_verdict(verdict)

        self._jobs().submit(job, done)

    def send_calibration(self, matrix_lps: np.ndarray) -> None:
        """CALIBRATION (when not in it yet), then CLB_; accepted calibrations go to the session."""
        if not self._require_link("Calibration"):
            return
        link = self.link
        matrix = np.array(matrix_lps, dtype=np.float64)

        def job():
            if link.phase.value != "CALIBRATION":
                entered = link.calibration()
                if not entered.accepted:
                    return entered
            return link.send_calibration(matrix)

        def done(outcome, error) -> None:
            if error is not None:
                self.window.show_error("Calibration", str(error))
            elif outcome.command == "CLB" and outcome.accepted:
                self.session.set_calibration(matrix)
                self.window.statusBar().showMessage("Calibration accepted by the robot", 5000)
            else:
                self.window.show_error("Calibration", outcome.describe())

        self._jobs().submit(job, done)


class ScannerController(_LinkController):
    """The scanner link of the window: frames in (drawn at their pose in 3D), scan plane and
    START/STOP_SEQUENCE out, on a serial worker like the robot's."""

    NAME = "scanner"
    THREAD_NAME = "scanner-commands"

    def __init__(self, window: MainWindow, relay: _Relay) -> None:
        super().__init__(window, relay)
        self.frames_received = 0

    def _status(self) -> LinkStatus:
        return self.session.scanner_link

    def _set_status(self, status: LinkStatus) -> None:
        self.session.set_scanner_link(status)

    def _open(self, host: str, port: int):
        from navapp.scanner import ScannerLink

        return ScannerLink(host, port)

    def _listen(self, link, post) -> list:
        return [
            link.add_frame_listener(lambda frame: post(self._on_frame, (link, frame))),
            link.add_log_listener(lambda kind, text: post(self._on_log, (link, kind, text))),
            link.add_state_listener(lambda state: post(self._on_state, (link, state))),
        ]

    def _connected_job(self, link) -> None:
        link.start_up()

    def _require_link(self, what: str) -> bool:
        if not self.connected:
            self.window.show_error(what, "The scanner is not connected (Main tab, OpenIGTLink).")
            return False
        return True

    def start_sequence(self) -> None:
        if self._require_link("Start sequence"):
            link = self.link
            self._jobs().submit(link.start_sequence, self._command_done)

    def stop_sequence(self) -> None:
        if self._require_link("Stop sequence"):
            link = self.link
            self._jobs().submit(link.stop_sequence, self._command_done)

    def _command_done(self, outcome, error) -> None:
        if error is not None:
            self.window.show_error("Scanner", str(error))
        elif not outcome.accepted:
            self.window.show_error(
                "Scanner", f"{outcome.command}: {outcome.status} {outcome.message}"
            )

    def send_plane_along_path(self) -> bool:
        """PLANE_0 through the planned path: rows along entry -> target, centred on its middle."""
        if not self._require_link("Scan plane"):
            return False
        plan = self.session.plan
        if plan is None or plan.is_degenerate:
            self.window.show_error("Scan plane", "Place a target and an entry point first.")
            return False
        from navapp.guidance import scan_plane_along

        plane = scan_plane_along(plan.entry_lps, plan.direction_lps, plan.length_mm)
        return self._send_plane(plane)

    def send_plane_along_needle(self, guide_pose_lps, length_mm: float) -> bool:
        """PLANE_0 through the robot's needle axis (guide exit pose, LPS 4x4), rows along it."""
        if not self._require_link("Scan plane"):
            return False
        from navapp.guidance import scan_plane_along

        pose = np.asarray(guide_pose_lps, dtype=np.float64)
        plane = scan_plane_along(pose[:3, 3], pose[:3, 2], length_mm, across_lps=pose[:3, 0])
        return self._send_plane(plane)

    def _send_plane(self, plane) -> bool:
        sent = self.link.send_plane(plane, 0)
        if not sent:
            self.window.show_error("Scan plane", "PLANE_0 not sent: the scanner link is down")
        return sent

    # ------------------------------------------------------------ link events (GUI thread)
    def _on_frame(self, value) -> None:
        link, frame = value
        if link is not self.link:
            return
        self.frames_received += 1
        self.window.show_live_frame(frame)
        self.window.show_scanner_frames(self.frames_received)

    def _on_log(self, value) -> None:
        link, kind, text = value
        if link is self.link:
            self.session.add_log("scanner", kind, text)


class Simulators:
    """The virtual robot and the simulated scanner, in-process on loopback."""

    def __init__(self, window: MainWindow, relay: _Relay) -> None:
        self.window = window
        self.relay = relay
        self.robot: Any = None
        self.scanner: Any = None

    def _show(self) -> None:
        self.window.simulated_tab.show_simulators(
            self.robot.port if self.robot is not None else None,
            self.scanner.port if self.scanner is not None else None,
        )

    def _connect(self, box, port: int, connect_window) -> None:
        """Point a Main-tab link box at a simulator on loopback and connect the window to it."""
        box.port.setValue(port)
        box.host.setText("127.0.0.1")
        connect_window("127.0.0.1", port)

    def _stop(self, simulator, status: LinkStatus, disconnect_window, name: str) -> None:
        """Stop a simulator, disconnecting the window first when its link is to it."""
        if status.port == simulator.port and status.state is not LinkState.DISCONNECTED:
            disconnect_window()
        simulator.stop()
        self.window.session.add_log("app", "info", f"{name} stopped")
        self._show()

    def toggle_robot(self, port: int = 0, connect: bool = True) -> None:
        if self.robot is None:
            self.start_robot(port, connect)
        else:
            self.stop_robot()

    def start_robot(self, port: int = 0, connect: bool = True) -> int:
        """Start the virtual robot on 127.0.0.1 (port 0 = a free one); returns its port."""
        from navapp.robot.virtual_robot import VirtualRobot

        if self.robot is None:
            self.robot = VirtualRobot("127.0.0.1", int(port)).start()
            self.window.session.add_log(
                "app", "info", f"virtual robot listening on 127.0.0.1:{self.robot.port}"
            )
        self._show()
        if connect:
            self._connect(
                self.window.main_tab.robot_link, self.robot.port, self.window.connect_robot
            )
        return self.robot.port

    def stop_robot(self) -> None:
        robot, self.robot = self.robot, None
        if robot is not None:
            self._stop(
                robot, self.window.session.robot_link, self.window.disconnect_robot, "virtual robot"
            )

    def insert_needle(self) -> None:
        """Simulated insertion to the target (virtual robot, MOVE_TO_TARGET, aligned)."""
        if self.robot is None:
            self.window.show_error("Insert needle", "Start the virtual robot first.")
            return
        result = self.robot.insert_to_target()
        if result.started:
            self.window.session.add_log(
                "app", "info", f"virtual needle insertion started ({result.duration_s:.1f} s)"
            )
        else:
            self.window.show_error(
                "Insert needle", f"The virtual robot cannot insert: {result.reason}"
            )

    def toggle_scanner(self, port: int = 0, connect: bool = True) -> None:
        if self.scanner is None:
            self.start_scanner(port, connect)
        else:
            self.stop_scanner()

    def _needle(self):
        robot = self.robot
        return None if robot is None else robot.needle()

    def start_scanner(self, port: int = 0, connect: bool = True) -> int | None:
        """Start the simulated scanner on the loaded volume (it reslices at PLANE_0 and paints
        the virtual robot's needle); returns its port, None without a volume."""
        from navapp.scanner import SimulatedScanner

        if self.scanner is None:
            volume = self.window.session.volume
            if volume is None:
                self.window.show_error(
                    "Simulated scanner", "Load a volume first: the simulated scanner reslices it."
                )
                return None
            self.scanner = SimulatedScanner(
                "127.0.0.1", int(port), volume=volume, rate_hz=2.0, needle_source=self._needle
            ).start()
            self.window.session.add_log(
                "app", "info", f"simulated scanner listening on 127.0.0.1:{self.scanner.port}"
            )
        self._show()
        if connect:
            self._connect(
                self.window.main_tab.scanner_link, self.scanner.port, self.window.connect_scanner
            )
        return self.scanner.port

    def stop_scanner(self) -> None:
        scanner, self.scanner = self.scanner, None
        if scanner is not None:
            self._stop(
                scanner,
                self.window.session.scanner_link,
                self.window.disconnect_scanner,
                "simulated scanner",
            )

    def shutdown(self) -> None:
        """Stop both simulators (their threads are joined)."""
        if self.scanner is not None:
            scanner, self.scanner = self.scanner, None
            scanner.stop()
        if self.robot is not None:
            robot, self.robot = self.robot, None
            robot.stop()


class TrackingController:
    """Live tracking of the window (see the module docstring).

    ``counts`` holds how many frames ended tracked / predicted / lost since the start.
    Tracking stops by itself when the robot or the scanner link goes down.
    """

    STOP_TIMEOUT_S = 5.0

    def __init__(self, window: MainWindow, links: LinkControllers) -> None:
        self.window = window
        self.session = window.session
        self.links = links
        self.worker: TrackingWorker | None = None
        self.counts: dict[str, int] = {}
        self.last_report = ""
        #: The latest update with its frame (the session keeps updates without frames).
        self.last_update = None
        self.session.subscribe(self._on_link_change, ("robot_link", "scanner_link"))

    @property
    def running(self) -> bool:
        return self.worker is not None

    def toggle(self) -> None:
        if self.running:
            self.stop()
        else:
            self.start()

    def start(self) -> bool:
        """Start tracking the scanner's frames (both links must be connected)."""
        from navapp.guidance import GuidanceConfig, GuidanceLoop, simulated_scanner_tracker_config
        from navapp.tracking import TrackerConfig

        if self.worker is not None:
            return True
        robot, scanner = self.links.robot, self.links.scanner
        if not robot.connected or not scanner.connected:
            self.window.show_error(
                "Live tracking",
                "Tracking needs the robot (its needle pose and depth) and the scanner (its"
                " frames) connected (Main tab, OpenIGTLink).",
            )
            return False
        simulators = self.links.simulators
        simulated = (
            simulators.scanner is not None
            and self.session.scanner_link.port == simulators.scanner.port
        )
        panel = self.window.navigation_tab.tracking
        if simulators.robot is not None and self.session.robot_link.port == simulators.robot.port:
            panel.needle_diameter.setValue(simulators.robot.needle().diameter_mm)
        diameter = float(panel.needle_diameter.value())
        offset_s = float(panel.clock_offset.value())
        # The simulated scanner's void extends past the tip by a known amount (its painter).
        tracker_config = (
            simulated_scanner_tracker_config(diameter) if simulated else TrackerConfig()
        )
        loop = GuidanceLoop(
            robot.link,
            scanner.link,
            GuidanceConfig(needle_diameter_mm=diameter, scanner_clock_offset_s=offset_s),
            tracker_config,
            target_lps=self.session.target_lps,
        )
        self.counts = {"tracked": 0, "predicted": 0, "lost": 0}
        self.last_report = ""
        self.last_update = None
        self.session.clear_tracking()
        self.worker = TrackingWorker(loop, self._on_update, self._on_error)
        self.worker.start()
        self.session.add_log(
            "app",
            "info",
            f"live tracking started: needle {diameter:.2f} mm, scanner clock offset"
            f" {offset_s:+.2f} s"
            + (" (simulated scanner: void-to-tip offset calibrated)" if simulated else ""),
        )
        self.window.tracking_changed()
        return True

    def stop(self) -> None:
        worker, self.worker = self.worker, None
        if worker is None:
            return
        if not worker.stop(self.STOP_TIMEOUT_S):
            log.warning("the tracking thread did not stop within %g s", self.STOP_TIMEOUT_S)
        self.session.add_log(
            "app", "info", f"live tracking stopped after {worker.frames_done} frame(s)"
        )
        self.window.tracking_changed()

    def _on_update(self, update) -> None:
        if self.worker is None:
            return
        status = update.status.value
        self.counts[status] = self.counts.get(status, 0) + 1
        for report in update.reports:
            if report.to == "robot":
                self.last_report = report.message
        self.last_update = update
        self.session.add_tracking_result(update.without_frame())

    def _on_error(self, exc) -> None:
        self.window.statusBar().showMessage(f"tracking: {exc}", 5000)

    def _on_link_change(self, field: str, value) -> None:
        if self.worker is not None and value.state in (LinkState.DISCONNECTED, LinkState.ERROR):
            self.stop()

    def shutdown(self) -> None:
        self.stop()


class LinkControllers:
    """The robot and scanner controllers, the simulators and live tracking of one window."""

    def __init__(self, window: MainWindow) -> None:
        self.window = window
        self.relay = _Relay()
        self.robot = RobotController(window, self.relay)
        self.scanner = ScannerController(window, self.relay)
        self.simulators = Simulators(window, self.relay)
        self.tracking = TrackingController(window, self)

    def toggle_virtual_robot(self, port: int, connect: bool) -> None:
        self.simulators.toggle_robot(port, connect)

    def toggle_simulated_scanner(self, port: int, connect: bool) -> None:
        self.simulators.toggle_scanner(port, connect)

    def shutdown(self, timeout_s: float = 10.0) -> None:
        self.tracking.shutdown()
        self.robot.shutdown(timeout_s)
        self.scanner.shutdown(timeout_s)
        self.simulators.shutdown()
