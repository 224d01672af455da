"""Starting the desktop application, the demo, and the headless demo that writes PNGs.

- :func:`run_gui` opens the window (optionally running the demo in it).
- :class:`Demo` drives the window through the whole planning workflow: load the
  demo volume through the loader, start the virtual robot and the simulated
  scanner on loopback, connect, place a sample target and entry, bring the robot
  to TARGETING with a calibration and send the plan (the robot's verdict shows).
  The navigation never sends MOVE_TO_TARGET: moving stays the user's decision.
  With ``insertion`` (``navapp --demo`` with no display, or with ``--screenshot``:
  runs where nobody is there to click) the live guidance loop follows: a
  *simulated operator* standing in for the person at the robot (its own console
  connection to the virtual robot, not the navigation's link, labelled in the log)
  moves the robot to the target and inserts the needle with the virtual robot's
  library call ``insert_to_target()``, while the scanner images the plane of the
  needle and the window tracks it live (tracked needle in all views, NPOS to the
  robot).
- With no display (no ``DISPLAY``/``WAYLAND_DISPLAY``, or the ``offscreen`` Qt
  platform) the demo runs on Qt's offscreen platform with OSMesa render windows,
  writes each view and the whole window to PNG files, prints where they are and
  exits by itself (bounded by :data:`HEADLESS_DEADLINE_S`).
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np

from navapp.guidance import tip_uncertainty_text
from navapp.planning import demo_calibration_ras, demo_plan

__all__ = ["HEADLESS_DEADLINE_S", "Demo", "display_available", "run_gui"]

log = logging.getLogger(__name__)

#: The headless demo gives up waiting for the robot after this long and writes what it has.
HEADLESS_DEADLINE_S = 40.0

#: Qt warnings of the offscreen platform about window calls it ignores (noise for users).
_IGNORED_QT_MESSAGES = ("This plugin does not support",)


def display_available() -> bool:
    """True when Qt can open windows on a screen (X11 / Wayland, not the offscreen platform).

    ``DISPLAY=:N`` counts only when the local X server's socket exists, so a stale
    DISPLAY gives the headless path instead of Qt aborting.
    """
    if os.environ.get("QT_QPA_PLATFORM", "").startswith("offscreen"):
        return False
    if sys.platform.startswith("linux"):
        if os.environ.get("WAYLAND_DISPLAY"):
            return True
        display = os.environ.get("DISPLAY", "")
        if not display:
            return False
        if display.startswith(":"):  # a local X server has a socket (Qt aborts without one)
            number = display[1:].split(".")[0]
            return Path(f"/tmp/.X11-unix/X{number}").exists()
        return True
    return True


def default_output_dir() -> Path:
    base = os.environ.get("NAVAPP_CACHE_DIR")
    if not base:
        import platformdirs

        base = platformdirs.user_cache_dir("navapp")
    return Path(base) / "demo-output"


def _install_message_filter() -> None:
    from PySide6.QtCore import qInstallMessageHandler

    def handler(mode, context, message) -> None:
        if any(message.startswith(p) for p in _IGNORED_QT_MESSAGES):
            return
        sys.stderr.write(message + "\n")

    qInstallMessageHandler(handler)


def application():
    """The QApplication (created once, with the app's name)."""
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance()
    if app is None:
        _install_message_filter()
        app = QApplication([sys.argv[0] if sys.argv else "navapp"])
        app.setApplicationName("navapp")
        app.setOrganizationName("navapp")
    return app


def demo_plan_lps(volume) -> tuple[np.ndarray, np.ndarray]:
    """The demo's sample (target, entry) in LPS mm for ``volume`` (the demo phantom):
    :func:`navapp.planning.demo_plan` at the phantom's inclusion, inside the volume."""
    from navapp.imaging import PhantomSpec

    plan = demo_plan(PhantomSpec().inclusion_center, volume.bounds_lps)
    return plan.target_lps.copy(), plan.entry_lps.copy()


class Demo:
    """Runs the demo steps on a window, one after the other, on the GUI thread.

    Args:
        window: the :class:`navapp.ui.main_window.MainWindow`.
        on_finished: called once with a list of notes (what worked, what did not).
        scanner: also start the simulated scanner and connect to it.
        insertion: after the plan, simulate the operator's insertion and track it live
            (needs the scanner).
    """

    STEP_TIMEOUT_S = 15.0

    def __init__(self, window, on_finished=None, scanner: bool = True, insertion: bool = False):
        from PySide6.QtCore import QTimer

        self.window = window
        self.on_finished = on_finished
        self.use_scanner = scanner
        self.insertion = insertion and scanner
        self._operator_task = None
        self._arrival = None
        self._insertion_end: float | None = None
        self.notes: list[str] = []
        self.finished = False
        self._poll = QTimer(window)
        self._poll.setInterval(50)
        self._poll.timeout.connect(self._tick)
        self._waiting_for = None
        self._then = None
        self._deadline = 0.0

    # ------------------------------------------------------------ helpers
    def _wait(self, condition, then, what: str) -> None:
        import time

        self._waiting_for = (condition, what)
        self._then = then
        self._deadline = time.monotonic() + self.STEP_TIMEOUT_S
        self._poll.start()

    def _tick(self) -> None:
        import time

        if self._waiting_for is None:
            self._poll.stop()
            return
        condition, what = self._waiting_for
        ok = False
        try:
            ok = bool(condition())
        except Exception as exc:
            self.notes.append(f"{what}: {exc}")
            self._stop_waiting()
            self._finish()
            return
        if ok:
            then = self._then
            self._stop_waiting()
            then()
        elif time.monotonic() > self._deadline:
            self.notes.append(f"gave up waiting for {what} after {self.STEP_TIMEOUT_S:g} s")
            self._stop_waiting()
            self._finish()

    def _stop_waiting(self) -> None:
        self._poll.stop()
        self._waiting_for = None
        self._then = None

    # ------------------------------------------------------------ steps
    def start(self) -> None:
        w = self.window
        self.notes.append("loading the demo volume (synthetic phantom, through the DICOM reader)")
        try:
            w.load_demo_volume()
        except Exception as exc:
            self.notes.append(f"demo volume unavailable: {exc}")
            self._finish()
            return
        self._wait(
            lambda: w.session.volume is not None or w.last_error,
            self._volume_loaded,
            "the demo volume",
        )

    def _volume_loaded(self) -> None:
        w = self.window
        if w.session.volume is None:
            self.notes.append(f"loading failed: {w.last_error}")
            self._finish()
            return
        target, entry = demo_plan_lps(w.session.volume)
        w.session.set_target(target)
        w.session.set_entry(entry)
        w.session.set_slice_point(target)
        plan = w.session.plan
        self.notes.append(
            f"plan: target R {plan.target_ras[0]:.1f} A {plan.target_ras[1]:.1f} S {plan.target_ras[2]:.1f},"
            f" insertion depth {plan.length_mm:.1f} mm"
        )
        w.tabs.setCurrentIndex(1)
        try:
            port = w.links.simulators.start_robot(0, connect=True)
            self.notes.append(f"virtual robot on 127.0.0.1:{port}")
        except Exception as exc:
            self.notes.append(f"virtual robot unavailable: {exc}")
            self._finish()
            return
        if self.use_scanner:
            try:
                sport = w.links.simulators.start_scanner(0, connect=True)
                if sport:
                    self.notes.append(f"simulated scanner on 127.0.0.1:{sport}")
            except Exception as exc:
                self.notes.append(f"simulated scanner unavailable: {exc}")
        self._wait(self._robot_link_decided, self._robot_connected, "the robot connection")

    def _robot_link_decided(self) -> bool:
        state = self.window.session.robot_link.state.value
        return state in ("connected", "error")

    def _robot_connected(self) -> None:
        w = self.window
        if w.session.robot_link.state.value != "connected":
            self.notes.append(f"robot link: {w.session.robot_link.label}")
            self._finish()
            return
        w.request_phase("START_UP")
        self._wait(lambda: w.links.robot.wait_idle(0.0), self._started_up, "START_UP")

    def _started_up(self) -> None:
        w = self.window
        calibration_ras = demo_calibration_ras(w.session.plan)
        w.robot_tab.calibration.set_matrix(calibration_ras)
        w.send_calibration_ras(calibration_ras)
        self._wait(lambda: w.links.robot.wait_idle(0.0), self._calibrated, "the calibration")

    def _calibrated(self) -> None:
        w = self.window
        if w.session.calibration_lps is None:
            self.notes.append("the robot did not accept the calibration")
        w.send_plan_to_robot()
        self._wait(
            lambda: (
                w.links.robot.wait_idle(0.0)
                and (w.session.robot_verdict is not None or w.last_error)
            ),
            self._sent,
            "the robot's verdict",
        )

    def _sent(self) -> None:
        w = self.window
        verdict = w.session.robot_verdict
        if verdict is None:
            self.notes.append(f"no verdict: {w.last_error}")
        elif verdict.reachable:
            self.notes.append("robot verdict: target reachable")
        else:
            self.notes.append(f"robot verdict: refused ({verdict.reason})")
        self.notes.append(f"robot phase: {w.session.robot_phase}")
        scanner = w.links.scanner
        if not scanner.connected:
            self._finish()
            return
        # Real-time imaging in the plane of the path, shown at its pose in the 3D view.
        scanner.send_plane_along_path()
        scanner.start_sequence()
        self._wait(lambda: scanner.frames_received > 1, self._imaging, "a scanner frame")

    def _imaging(self) -> None:
        self.notes.append(
            f"scanner: streaming in the plane of the path ({self.window.links.scanner.frames_received} frame(s) so far)"
        )
        if not self.insertion or not (
            self.window.session.robot_verdict and self.window.session.robot_verdict.reachable
        ):
            self._finish()
            return
        self._operator_moves_to_target()

    # ------------------------------------------------------------ live guidance
    def _operator_log(self, text: str) -> None:
        self.notes.append(f"simulated operator: {text}")
        self.window.session.add_log("app", "info", f"SIMULATED OPERATOR (not navapp): {text}")

    def _operator_moves_to_target(self) -> None:
        """The person at the robot moves it to the target from the robot's own console.

        The virtual robot only inserts in MOVE_TO_TARGET (aligned) or MANUAL, and its
        library has no call that changes phase, so the operator uses a console
        connection of its own; the navigation's link never sends a motion command.
        """
        from navapp.robot.link import RobotLink
        from navapp.ui.workers import TaskThread

        robot = self.window.links.simulators.robot
        self._operator_log(
            f"MOVE_TO_TARGET from the robot's console (its own connection to 127.0.0.1:{robot.port})"
        )

        def move(progress, cancelled):
            console = RobotLink("127.0.0.1", robot.port, timeout_s=2.0)
            try:
                if not console.connect(5.0):
                    raise RuntimeError("the robot's console cannot connect")
                return console.move_to_target(wait_arrival=True, timeout=self.STEP_TIMEOUT_S)
            finally:
                console.close()

        task = TaskThread(move, "simulated-operator")
        task.succeeded.connect(lambda outcome: setattr(self, "_arrival", outcome))
        task.failed.connect(lambda exc: setattr(self, "_arrival", exc))
        self._operator_task = task
        task.start()
        self._wait(lambda: self._arrival is not None, self._arrived, "the robot's move")

    def _arrived(self) -> None:
        outcome = self._arrival
        if not getattr(outcome, "accepted", False):
            self.notes.append(f"the robot did not reach the target: {outcome}")
            self._finish()
            return
        self._operator_log("robot at the target pose")
        arrived_tip = outcome.pose_lps[:3, 3]
        w = self.window
        self._wait(
            lambda: (
                w.session.robot_position_lps is not None
                and float(np.linalg.norm(w.session.robot_position_lps[:3, 3] - arrived_tip)) < 0.5
            ),
            self._image_needle_plane,
            "the robot's position",
        )

    def _image_needle_plane(self) -> None:
        w = self.window
        w.navigation_tab.tracking.plane_button.click()  # PLANE_0 along the robot's needle
        self.notes.append("scanner: imaging the plane of the robot's needle axis")
        if not w.start_tracking():
            self.notes.append("live tracking could not start")
            self._finish()
            return
        w.show_tracking_panel()
        robot = w.links.simulators.robot
        started = robot.insert_to_target()
        self._operator_log(
            f"VirtualRobot.insert_to_target() (library call, in-process): {started.reason}"
            + (f", {started.duration_s:.1f} s" if started.started else "")
        )
        if not started.started:
            self._finish()
            return
        self._wait(self._inserted, self._tracked, "the end of the insertion")

    def _inserted(self) -> bool:
        import time

        robot = self.window.links.simulators.robot
        if robot.snapshot().inserting:
            return False
        if self._insertion_end is None:
            self._insertion_end = time.time()
        # two frames acquired after the needle stopped have been tracked
        after = [
            u
            for u in self.window.session.tracking
            if (getattr(u, "frame_time_s", None) or 0.0) > self._insertion_end
        ]
        return len(after) >= 2

    def _tracked(self) -> None:
        w = self.window
        counts = w.links.tracking.counts
        self.notes.append(
            "live tracking: "
            + ", ".join(f"{counts.get(k, 0)} {k}" for k in ("tracked", "predicted", "lost"))
        )
        latest = w.session.tracking[-1] if w.session.tracking else None
        if latest is not None and latest.tip_lps is not None:
            true_tip = w.links.simulators.robot.needle().tip_lps
            ras = latest.tip_ras
            self.notes.append(
                f"tracked tip R {ras[0]:.1f} A {ras[1]:.1f} S {ras[2]:.1f} ({latest.status.value}),"
                f" {latest.distance_to_target_mm:.1f} mm from the target,"
                f" {float(np.linalg.norm(latest.tip_lps - true_tip)):.2f} mm from the virtual"
                f" needle's tip; {latest.time_ms:.1f} ms per frame"
            )
            text, _ = tip_uncertainty_text(latest)
            self.notes.append(f"tip uncertainty: {text}")
        if w.links.tracking.last_report:
            self.notes.append(f"robot's answer to the last NPOS: {w.links.tracking.last_report}")
        self._finish()

    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        if self._operator_task is not None:
            self._operator_task.wait(int((self.STEP_TIMEOUT_S + 5.0) * 1000))
        self.window.render_all()
        if self.on_finished is not None:
            self.on_finished(self.notes)


def write_pngs(window, out_dir: Path) -> list[Path]:
    """Each visible view and the whole window as PNG files in ``out_dir``."""
    from navapp.scene import write_png

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, pane in window.panes.items():
        if pane.isVisible():
            written.append(write_png(out_dir / f"view_{name}.png", pane.to_array()))
    whole = out_dir / "window.png"
    window.grab_image().save(str(whole), "PNG")
    written.append(whole)
    return written


def run_gui(
    demo: bool = False,
    out_dir: Path | None = None,
    volume_path: str | None = None,
    screenshot: Path | None = None,
    size: tuple[int, int] | None = None,
) -> int:
    """Open the window (and run the demo in it); headless, render the demo to PNGs and exit.

    With ``screenshot`` the window is saved to that PNG once the demo (or the volume
    load) has finished, and the app exits.
    """
    headless = not display_available()
    if headless:
        if not demo and screenshot is None:
            print(
                "navapp: no display found (DISPLAY is not set). Run it on a desktop, under "
                "xvfb-run, or use `navapp --demo` to render the demo to PNG files.",
                file=sys.stderr,
            )
            return 2
        what = "the demo" if demo else "the window"
        print(
            f"navapp: no display found: running {what} offscreen (Qt offscreen platform, "
            "OSMesa) and writing PNG files instead.",
            file=sys.stderr,
        )
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
        from navapp.scene import RenderingUnavailable, require_osmesa

        try:
            require_osmesa()
        except RenderingUnavailable as exc:
            print(f"navapp: {exc}", file=sys.stderr)
            return 1
    app = application()
    from PySide6.QtCore import QTimer

    from navapp.ui.main_window import MainWindow

    window = MainWindow()
    if size is not None:
        window.resize(*size)
    window.show()
    exit_code = [0]

    def take_screenshot_and_quit() -> None:
        window.statusBar().clearMessage()
        window.render_all()
        app.processEvents()
        written = window.save_screenshot(screenshot)
        print(f"navapp: window screenshot written to {written}")
        window.close()
        app.quit()

    if demo:

        def finished(notes) -> None:
            for note in notes:
                print(f"demo: {note}")
            if headless:
                target = out_dir or default_output_dir()
                paths = write_pngs(window, target)
                print("demo: views and window written to:")
                for path in paths:
                    print(f"  {path}")
            if screenshot is not None:
                QTimer.singleShot(200, take_screenshot_and_quit)
            elif headless:
                window.close()
                app.quit()

        # The scripted operator (move + insert) runs only when nobody is there to click:
        # in an interactive window the user moves the robot (Robot Controller tab, with
        # confirmation) and inserts (Simulated tab) themselves.
        runner = Demo(window, finished, insertion=headless or screenshot is not None)
        window.demo = runner
        QTimer.singleShot(0, runner.start)
        if headless:

            def deadline() -> None:
                if not runner.finished:
                    runner.notes.append(f"stopped after {HEADLESS_DEADLINE_S:g} s")
                    exit_code[0] = 1
                    runner._stop_waiting()
                    runner._finish()

            QTimer.singleShot(int(HEADLESS_DEADLINE_S * 1000), deadline)
    elif volume_path:
        path = Path(volume_path)
        QTimer.singleShot(
            0,
            lambda: (
                window.open_dicom_folder(path) if path.is_dir() else window.open_volume_file(path)
            ),
        )
    if screenshot is not None and not demo:
        if volume_path:
            # Once the volume is in (or the load failed), with a bound in case it hangs.
            def loaded_or_failed() -> bool:
                return window.session.volume is not None or window.last_error is not None

            def poll(remaining: int = 600) -> None:
                if loaded_or_failed() or remaining <= 0:
                    if window.last_error:
                        print(f"navapp: {window.last_error}", file=sys.stderr)
                        exit_code[0] = 2
                    QTimer.singleShot(300, take_screenshot_and_quit)
                else:
                    QTimer.singleShot(50, lambda: poll(remaining - 1))

            QTimer.singleShot(100, poll)
        else:
            QTimer.singleShot(1500, take_screenshot_and_quit)
    app.exec()
    window.shutdown()
    return exit_code[0]
