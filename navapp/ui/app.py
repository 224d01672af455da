"""Starting the desktop application, the demo, and the headless demo that writes PNGs.

- :func:`run_gui` opens the window (optionally running the demo in it).
- :class:`Demo` drives the window through the whole planning workflow: load the
  demo volume through the loader, start the virtual robot and the simulated
  scanner on loopback, connect, place a sample target and entry, bring the robot
  to TARGETING with a calibration and send the plan (the robot's verdict shows).
  It never sends MOVE_TO_TARGET: moving stays the user's decision.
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

__all__ = ["HEADLESS_DEADLINE_S", "Demo", "display_available", "run_gui"]

log = logging.getLogger(__name__)

#: The headless demo gives up waiting for the robot after this long and writes what it has.
HEADLESS_DEADLINE_S = 40.0

#: Distance (mm) from the demo robot's base plane up to the entry point along S: the
#: guide (20 mm long) then ends about 5 mm before the skin.
DEMO_BASE_BELOW_ENTRY_MM = 25.0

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
    """The demo's sample (target, entry) in LPS mm.

    The target lies in the peripheral zone of the demo phantom's prostate-like
    inclusion (10 mm to the patient's right, 6 mm posterior, 4 mm superior of its
    centre); the entry 45 mm inferior and 6 mm further right (a transperineal
    path, a few degrees off the robot's insertion axis). Both are kept inside the
    volume.
    """
    from navapp.imaging import PhantomSpec

    centre = np.asarray(PhantomSpec().inclusion_center, dtype=np.float64)
    target = centre + np.array([-10.0, 6.0, 4.0])  # LPS: -x = right, +y = posterior
    entry = target + np.array([-6.0, 0.0, -45.0])  # -z = inferior
    bounds = np.asarray(volume.bounds_lps)
    low, high = bounds.min(axis=0), bounds.max(axis=0)
    return np.clip(target, low, high), np.clip(entry, low, high)


def demo_calibration_ras(plan) -> np.ndarray:
    """The robot-to-scanner registration the demo sends (RAS 4x4).

    What a Z-frame registration would report for a robot mounted at the perineum:
    robot axes aligned with R, A, S (insertion along S), its origin below the target
    with its base plane :data:`DEMO_BASE_BELOW_ENTRY_MM` inferior to the entry point,
    so the sample target lies inside its workspace.
    """
    m = np.eye(4)
    if plan is not None:
        origin = plan.target_ras.copy()
        origin[2] = plan.entry_ras[2] - DEMO_BASE_BELOW_ENTRY_MM
        m[:3, 3] = origin
    return m


class Demo:
    """Runs the demo steps on a window, one after the other, on the GUI thread.

    Args:
        window: the :class:`navapp.ui.main_window.MainWindow`.
        on_finished: called once with a list of notes (what worked, what did not).
        scanner: also start the simulated scanner and connect to it.
    """

    STEP_TIMEOUT_S = 15.0

    def __init__(self, window, on_finished=None, scanner: bool = True) -> None:
        from PySide6.QtCore import QTimer

        self.window = window
        self.on_finished = on_finished
        self.use_scanner = scanner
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
        self._finish()

    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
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

        runner = Demo(window, finished)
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
