"""``navapp sim-robot`` and ``navapp sim-scanner``: the simulators as stand-alone servers.

Both run until Ctrl-C (or SIGTERM) and log what they do (INFO level by default).
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Callable

from navapp.errors import InputError

__all__ = ["register", "run_sim_robot", "run_sim_scanner"]

log = logging.getLogger("navapp.commands.links")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim-robot",
        help="run the virtual needle-guide robot (BRP protocol over OpenIGTLink)",
        description=(
            "Serve the robot side of the BRP workphase protocol: workphases, calibration "
            "(CLB_), targets (TGT_ -> REACHABLE_TARGET), needle feedback (NPOS_), position "
            "polls, CURRENT_POSITION streamed while moving. Runs until Ctrl-C."
        ),
    )
    p.add_argument("--port", type=int, default=18936, help="TCP port (18936)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    p.add_argument(
        "--stream-rate",
        type=float,
        default=20.0,
        metavar="HZ",
        help="CURRENT_POSITION rate while moving (20)",
    )
    p.add_argument(
        "--speed-scale",
        type=float,
        default=1.0,
        metavar="S",
        help="multiply the joint speed limits (8 mm/s, 10 deg/s, 5 mm/s) by S (1)",
    )
    p.add_argument(
        "--auto-insert",
        type=float,
        default=None,
        metavar="MM_PER_S",
        help=(
            "after each MOVE_TO_TARGET arrival, simulate the needle being inserted to the "
            "target depth at this speed (default: off; the needle moves only on request)"
        ),
    )
    p.set_defaults(func=run_sim_robot)

    s = subparsers.add_parser(
        "sim-scanner",
        help="run the simulated real-time MR scanner bridge (OpenIGTLink)",
        description=(
            "Stream 2D frames after START_SEQUENCE: a recorded navapp-sequence/1 folder "
            "played in order, or a volume resliced at the current PLANE_0 (at most one plane "
            "change per 100 ms), with the virtual robot's needle painted in when --robot is "
            "given. Runs until Ctrl-C."
        ),
    )
    s.add_argument("--port", type=int, default=18940, help="TCP port (18940)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--sequence", metavar="SEQ", help="navapp-sequence/1 folder to play")
    src.add_argument(
        "--volume",
        metavar="VOLUME",
        help="DICOM folder or file, .nrrd/.nhdr or .nii/.nii.gz to reslice ('demo': the phantom)",
    )
    s.add_argument("--rate", type=float, default=5.0, metavar="HZ", help="frames per second (5)")
    s.add_argument(
        "--robot",
        metavar="HOST:PORT",
        help="poll this robot's CURRENT_POSITION / INSERTION_DEPTH and paint its needle",
    )
    s.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(256, 256),
        metavar=("ROWS", "COLUMNS"),
        help="resliced frame size (256 256)",
    )
    s.add_argument("--spacing", type=float, default=1.0, metavar="MM", help="pixel spacing (1.0)")
    s.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="volume mode: Rician noise sigma added to each frame (0: none)",
    )
    s.add_argument("--no-loop", action="store_true", help="play a sequence once, then stop")
    s.add_argument("--start", action="store_true", help="stream at once, without START_SEQUENCE")
    s.set_defaults(func=run_sim_scanner)


# ------------------------------------------------------------------ helpers
def _verbose_logging() -> None:
    """The simulators log what they do: INFO for navapp unless the user asked for more."""
    logger = logging.getLogger("navapp")
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    if not logging.getLogger().handlers:
        logging.basicConfig(format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _port(value: int, what: str) -> int:
    if not 0 <= int(value) <= 65535:
        raise InputError(f"--port {value}: a TCP port is 0..65535 ({what})")
    return int(value)


def _wait_for_interrupt(stop: threading.Event | None) -> None:
    """Block until Ctrl-C, SIGTERM or ``stop`` is set.

    In the main thread both signals only set an event: a KeyboardInterrupt raised at
    an arbitrary point of the wait (inside a lock's acquire) is not needed to stop.
    """
    event = stop or threading.Event()
    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.getsignal(sig)
            signal.signal(sig, lambda *_: event.set())
    try:
        while not event.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        for sig, handler in previous.items():
            if handler is not None:  # None: not installed from Python, nothing to restore
                signal.signal(sig, handler)


def _start(server_start: Callable[[], object], host: str, port: int, what: str) -> None:
    try:
        server_start()
    except OSError as exc:
        raise InputError(f"{what}: cannot listen on {host}:{port}: {exc.strerror or exc}") from exc


# --------------------------------------------------------------- sim-robot
def run_sim_robot(args, stop: threading.Event | None = None) -> int:
    """``navapp sim-robot``: serve until Ctrl-C (or until ``stop`` is set, for tests)."""
    from navapp.robot.kinematics import NeedleGuideKinematics, SpeedLimits
    from navapp.robot.virtual_robot import VirtualRobot

    _verbose_logging()
    port = _port(args.port, "sim-robot")
    if not args.speed_scale > 0:
        raise InputError(f"--speed-scale {args.speed_scale}: must be positive")
    if not args.stream_rate > 0:
        raise InputError(f"--stream-rate {args.stream_rate}: must be positive")
    if args.auto_insert is not None and not args.auto_insert > 0:
        raise InputError(f"--auto-insert {args.auto_insert}: must be positive (mm/s)")
    base = SpeedLimits()
    speeds = SpeedLimits(
        base.base_mm_s * args.speed_scale,
        base.angle_deg_s * args.speed_scale,
        base.insertion_mm_s * args.speed_scale,
    )
    robot = VirtualRobot(
        args.host,
        port,
        kinematics=NeedleGuideKinematics(speeds=speeds),
        stream_rate_hz=args.stream_rate,
        auto_insert_mm_s=args.auto_insert,
    )
    _start(robot.start, args.host, port, "sim-robot")
    last = {"phase": None}

    def on_change(snap) -> None:
        if snap.phase is not last["phase"]:
            last["phase"] = snap.phase
            log.info("phase %s, joints %s", snap.phase.value, snap.joints)

    robot.add_listener(on_change)
    try:
        print(
            f"navapp sim-robot: virtual robot on {args.host}:{robot.port} (Ctrl-C to stop)",
            file=sys.stderr,
            flush=True,
        )
        _wait_for_interrupt(stop)
    except KeyboardInterrupt:
        pass
    finally:
        robot.stop()
    print("navapp sim-robot: stopped", file=sys.stderr, flush=True)
    return 0


# ------------------------------------------------------------- sim-scanner
def _parse_host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise InputError(f"--robot {text!r}: expected HOST:PORT, e.g. 127.0.0.1:18936")
    return host, _port(int(port), "--robot")


def _needle_from_link(link) -> Callable[[], object]:
    from navapp.scanner import NeedleSegment

    def source():
        pos = link.position
        if pos is None or not pos.insertion_depth_mm:
            return None
        tip = pos.tip_lps
        base = tip - float(pos.insertion_depth_mm) * pos.direction_lps
        return NeedleSegment(base.copy(), tip.copy())

    return source


def run_sim_scanner(args, stop: threading.Event | None = None) -> int:
    """``navapp sim-scanner``: stream until Ctrl-C (or until ``stop`` is set, for tests)."""
    from navapp.scanner import SimulatedScanner

    _verbose_logging()
    port = _port(args.port, "sim-scanner")
    if not args.rate > 0:
        raise InputError(f"--rate {args.rate}: must be positive")
    if min(args.size) <= 0 or not args.spacing > 0:
        raise InputError("--size and --spacing must be positive")
    if not args.noise >= 0:
        raise InputError(f"--noise {args.noise}: must be >= 0")
    robot_link = None
    needle_source = None
    if args.robot:
        from navapp.robot.link import RobotLink

        rhost, rport = _parse_host_port(args.robot)
        robot_link = RobotLink(rhost, rport)
        needle_source = _needle_from_link(robot_link)
    if args.sequence:
        from navapp.sequence import TrackingSequence

        seq = TrackingSequence.open(args.sequence)
        log.info("playing %s: %d frames", args.sequence, len(seq))
        scanner = SimulatedScanner(
            args.host,
            port,
            sequence=seq.frames(),
            rate_hz=args.rate,
            loop=not args.no_loop,
            streaming=args.start,
        )
    else:
        if args.volume == "demo":
            from navapp.imaging.phantom import load_demo_volume

            volume = load_demo_volume()
        else:
            from navapp.imaging.loader import load_volume

            volume = load_volume(args.volume)
        log.info("reslicing %s: %s voxels", args.volume, "x".join(map(str, volume.shape)))
        scanner = SimulatedScanner(
            args.host,
            port,
            volume=volume,
            rate_hz=args.rate,
            needle_source=needle_source,
            image_size=tuple(args.size),
            pixel_spacing=(args.spacing, args.spacing),
            streaming=args.start,
            noise_sigma=args.noise,
        )
    _start(scanner.start, args.host, port, "sim-scanner")
    try:
        if robot_link is not None:
            robot_link.connect(timeout=1.0)  # keeps trying in the background
            robot_link.start_polling(10.0)
        print(
            f"navapp sim-scanner: scanner bridge on {args.host}:{scanner.port} (Ctrl-C to stop)",
            file=sys.stderr,
            flush=True,
        )
        _wait_for_interrupt(stop)
    except KeyboardInterrupt:
        pass
    finally:
        if robot_link is not None:
            robot_link.close()
        scanner.stop()
    print(f"navapp sim-scanner: stopped after {scanner.frames_sent} frames", file=sys.stderr)
    return 0
