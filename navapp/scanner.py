"""The scanner bridge: :class:`ScannerLink` (navigation side) and :class:`SimulatedScanner`.

The protocol is the scanner part of ``shared/specs/brp-robot-protocol.md``:

- STRING messages whose text is ``START_UP``, ``START_SEQUENCE`` or
  ``STOP_SEQUENCE`` control the real-time scan; the navigation names them
  ``CMD_<id>``, the bridge acts on the text whatever the device name and answers
  STRING ``ACK_<id>`` with the same text.
- TRANSFORM ``PLANE_0`` (also ``PLANE_1``, ``PLANE_2``) sets the next scan plane;
  the bridge applies at most one every 100 ms (the latest one received wins).
- The bridge sends IMAGE messages (position = image centre, RAS on the wire) and a
  STRING ``IMAGE_TIMESTAMP`` (seconds since the epoch, the image's acquisition
  time) after each image.

Scan-plane transforms: the rotation columns are the plane's row direction, column
direction and normal, the translation its centre. Those are physical directions,
so on the wire they are the RAS directions (``RAS = flip @ LPS``); navapp's codec
converts TRANSFORMs by conjugation (``flip @ M @ flip``), which would also negate
the first two columns, so :func:`plane_transform_for_wire` /
:func:`plane_matrix_from_wire` undo that right-hand flip. A peer such as 3D Slicer
thus receives the true RAS row and column directions.

:class:`SimulatedScanner` streams frames at a chosen rate from a recorded
sequence (navapp-sequence/1, frames played in InstanceNumber order) or from a
volume resliced at the current scan plane by trilinear interpolation (numpy, no
VTK), with the needle painted in as a dark signal void when a needle source is
given (e.g. :meth:`navapp.robot.virtual_robot.VirtualRobot.needle`).
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from navapp.geometry import LPS_RAS_FLIP, PlaneGeometry, make_rigid, normalize
from navapp.igtl.connection import IgtlClient, IgtlServer, ListenerList, NotConnectedError
from navapp.igtl.link import ClientLink
from navapp.igtl.messages import ImageMessage, StringMessage, TransformMessage
from navapp.imaging.volume import Volume
from navapp.sequence import Frame

__all__ = [
    "DEFAULT_PORT",
    "IMAGE_DEVICE",
    "IMAGE_TIMESTAMP",
    "PLANE_DEVICES",
    "NeedleSegment",
    "PlaneScheduler",
    "ScannerCommandOutcome",
    "ScannerLink",
    "SimulatedScanner",
    "paint_needle",
    "plane_from_matrix",
    "plane_matrix",
    "plane_matrix_from_wire",
    "plane_transform_for_wire",
    "reslice",
    "rician",
]

log = logging.getLogger(__name__)

DEFAULT_PORT = 18940
IMAGE_DEVICE = "IMAGE"
IMAGE_TIMESTAMP = "IMAGE_TIMESTAMP"
PLANE_DEVICES = ("PLANE_0", "PLANE_1", "PLANE_2")
START_UP = "START_UP"
START_SEQUENCE = "START_SEQUENCE"
STOP_SEQUENCE = "STOP_SEQUENCE"
SCAN_COMMANDS = (START_UP, START_SEQUENCE, STOP_SEQUENCE)
#: The bridge applies at most one plane change per this interval (s).
PLANE_INTERVAL_S = 0.1


# ------------------------------------------------------------------ planes
def plane_matrix(plane: PlaneGeometry) -> np.ndarray:
    """4x4 LPS: columns row direction, column direction, normal; translation the centre."""
    return make_rigid(plane.rotation, plane.centre)


def plane_from_matrix(
    matrix_lps, rows: int, columns: int, pixel_spacing: tuple[float, float]
) -> PlaneGeometry:
    """The plane of a :func:`plane_matrix` with a given pixel grid (rows x columns, spacing mm)."""
    m = np.asarray(matrix_lps, dtype=np.float64)
    return PlaneGeometry.from_centre(
        m[:3, 3],
        normalize(m[:3, 0], "plane row direction"),
        normalize(m[:3, 1], "plane column direction"),
        pixel_spacing,
        rows,
        columns,
    )


def plane_transform_for_wire(matrix_lps) -> np.ndarray:
    """What to put in a TransformMessage so the wire carries the plane's true RAS directions."""
    return np.asarray(matrix_lps, dtype=np.float64) @ LPS_RAS_FLIP


def plane_matrix_from_wire(message_matrix_lps) -> np.ndarray:
    """Inverse of :func:`plane_transform_for_wire` on a received TransformMessage's matrix."""
    return np.asarray(message_matrix_lps, dtype=np.float64) @ LPS_RAS_FLIP


class PlaneScheduler:
    """At most one plane change per ``interval_s``: the latest offered plane wins.

    Pure bookkeeping driven by the caller's clock (seconds).
    """

    def __init__(self, interval_s: float = PLANE_INTERVAL_S) -> None:
        self.interval_s = float(interval_s)
        self._pending = None
        self._last_applied: float | None = None

    def offer(self, plane, now: float):
        """Offer a plane at ``now``; returns it when it may be applied at once, else None (pending)."""
        self._pending = plane
        return self.due(now)

    def due(self, now: float):
        """The pending plane when its turn has come (and forget it), else None."""
        if self._pending is None:
            return None
        if self._last_applied is not None and now - self._last_applied < self.interval_s:
            return None
        plane, self._pending = self._pending, None
        self._last_applied = now
        return plane

    def next_due_in(self, now: float) -> float | None:
        """Seconds until a pending plane may be applied (None when nothing is pending)."""
        if self._pending is None:
            return None
        if self._last_applied is None:
            return 0.0
        return max(0.0, self._last_applied + self.interval_s - now)


# ------------------------------------------------------------- reslicing
def reslice(volume: Volume, plane: PlaneGeometry, outside: float = 0.0) -> np.ndarray:
    """Trilinear sample of ``volume`` on the pixel centres of ``plane``.

    Returns a (rows, columns) float32 image; samples outside the volume are ``outside``.
    The voxel coordinates of the pixel grid are an affine function of (column, row),
    so they are built by broadcasting (no per-pixel matrix products).
    """
    rows, cols = plane.shape
    to_ijk = volume.lps_to_ijk
    lin = to_ijk[:3, :3]
    sr, sc = plane.pixel_spacing
    start = lin @ plane.origin + to_ijk[:3, 3]  # (i, j, k) of pixel (0, 0)
    step_c = lin @ (plane.row_direction * sc)  # per column
    step_r = lin @ (plane.column_direction * sr)  # per row
    c = np.arange(cols, dtype=np.float32)[np.newaxis, :]
    r = np.arange(rows, dtype=np.float32)[:, np.newaxis]
    vox = volume.voxels
    nk, nj, ni = vox.shape
    sizes = (ni, nj, nk)
    inside = np.ones((rows, cols), dtype=bool)
    lo_idx, frac = [], []
    for axis in range(3):
        x = np.float32(start[axis]) + c * np.float32(step_c[axis]) + r * np.float32(step_r[axis])
        n = sizes[axis]
        inside &= (x >= -0.5) & (x <= n - 0.5)
        x = np.clip(x, 0.0, n - 1.0)
        x0 = np.minimum(np.floor(x), max(n - 2, 0)).astype(np.intp)
        lo_idx.append(x0)
        frac.append((x - x0).astype(np.float32))
    i0, j0, k0 = lo_idx
    fi, fj, fk = frac
    # Neighbour offsets in the flattened (k, j, i) array; a 1-voxel axis has none.
    di = 1 if ni > 1 else 0
    dj = ni if nj > 1 else 0
    dk = ni * nj if nk > 1 else 0
    flat = vox.ravel()
    base = (k0 * nj + j0) * ni + i0

    def at(offset: int) -> np.ndarray:
        return flat.take(base + offset) if offset else flat.take(base)

    c00 = at(0) * (1 - fi) + at(di) * fi
    c01 = at(dj) * (1 - fi) + at(dj + di) * fi
    c10 = at(dk) * (1 - fi) + at(dk + di) * fi
    c11 = at(dk + dj) * (1 - fi) + at(dk + dj + di) * fi
    c0 = c00 * (1 - fj) + c01 * fj
    c1 = c10 * (1 - fj) + c11 * fj
    out = c0 * (1 - fk) + c1 * fk
    return np.where(inside, out, np.float32(outside)).astype(np.float32, copy=False)


def rician(pixels: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Magnitude of the image plus complex Gaussian noise (sigma per channel): Rician noise."""
    re = pixels + rng.normal(0.0, sigma, pixels.shape)
    im = rng.normal(0.0, sigma, pixels.shape)
    return np.hypot(re, im).astype(np.float32)


@dataclass(frozen=True)
class NeedleSegment:
    """A straight needle from ``base_lps`` (where it leaves the guide) to ``tip_lps``, mm."""

    base_lps: np.ndarray
    tip_lps: np.ndarray
    diameter_mm: float = 1.2

    @classmethod
    def from_needle_state(cls, state) -> NeedleSegment:
        """From any object with ``guide_exit_lps``, ``tip_lps`` and ``diameter_mm``
        (e.g. :class:`navapp.robot.virtual_robot.NeedleState`)."""
        return cls(
            np.asarray(state.guide_exit_lps, dtype=np.float64),
            np.asarray(state.tip_lps, dtype=np.float64),
            float(getattr(state, "diameter_mm", 1.2)),
        )


def paint_needle(
    pixels: np.ndarray,
    plane: PlaneGeometry,
    needle: NeedleSegment,
    *,
    void_radius_mm: float | None = None,
    edge_mm: float = 0.5,
    floor: float = 0.05,
) -> np.ndarray:
    """The image with the needle's signal void painted in (a new float32 array).

    A pixel whose centre lies within ``void_radius_mm`` (default twice the needle
    diameter, at least 1.5 mm: the susceptibility artefact is wider than the
    needle) of the needle segment in 3D keeps ``floor`` of its value, with a
    linear edge of ``edge_mm``. An in-plane needle thus shows as a dark line
    ending at its tip; a needle crossing the plane as a dark dot.
    """
    out = np.array(pixels, dtype=np.float32, copy=True)
    a = np.asarray(needle.base_lps, dtype=np.float64)
    b = np.asarray(needle.tip_lps, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    if length < 1e-6:
        return out
    radius = void_radius_mm if void_radius_mm is not None else max(2.0 * needle.diameter_mm, 1.5)
    reach = radius + edge_mm
    # Only pixels near the segment's footprint in the plane can be touched: bound them.
    (cols_rows, w) = plane.patient_to_pixel(np.vstack([a, b]))
    if np.all(w > reach) or np.all(w < -reach):
        return out
    rows, cols = plane.shape
    sr, sc = plane.pixel_spacing
    pad_c, pad_r = reach / sc + 1, reach / sr + 1
    c_lo = int(max(0, math.floor(cols_rows[:, 0].min() - pad_c)))
    c_hi = int(min(cols - 1, math.ceil(cols_rows[:, 0].max() + pad_c)))
    r_lo = int(max(0, math.floor(cols_rows[:, 1].min() - pad_r)))
    r_hi = int(min(rows - 1, math.ceil(cols_rows[:, 1].max() + pad_r)))
    if c_lo > c_hi or r_lo > r_hi:
        return out
    c, r = np.meshgrid(
        np.arange(c_lo, c_hi + 1, dtype=np.float64), np.arange(r_lo, r_hi + 1, dtype=np.float64)
    )
    p = plane.pixel_to_patient(np.column_stack([c.ravel(), r.ravel()]))
    d = b - a
    t = np.clip(((p - a) @ d) / (length * length), 0.0, 1.0)
    dist = np.linalg.norm(p - (a + t[:, None] * d), axis=1)
    keep = np.clip((dist - radius) / max(edge_mm, 1e-6), 0.0, 1.0)
    factor = (floor + (1.0 - floor) * keep).reshape(c.shape).astype(np.float32)
    out[r_lo : r_hi + 1, c_lo : c_hi + 1] *= factor
    return out


# ------------------------------------------------------------ the bridge
@dataclass(frozen=True)
class _AppliedPlane:
    time_s: float
    plane: PlaneGeometry
    device: str


class SimulatedScanner:
    """A simulated real-time scanner bridge on an OpenIGTLink server.

    Exactly one source: ``sequence`` (frames played in order, their own geometry)
    or ``volume`` (resliced at the current scan plane, needle painted in).

    Args:
        host, port: where to listen (port 0 = ephemeral; the CLI uses 18940).
        sequence: frames in playback order (e.g. ``TrackingSequence.frames()``);
            read once and kept.
        volume: a :class:`navapp.imaging.volume.Volume`.
        rate_hz: frames per second while streaming.
        needle_source: ``() -> NeedleSegment | object with guide_exit_lps/tip_lps | None``,
            asked for every volume frame.
        initial_plane: the first scan plane (default: axial through the volume centre).
        image_size: (rows, columns) of resliced frames.
        pixel_spacing: (row, column) spacing of resliced frames, mm.
        loop: replay the sequence from the start when it ends (else stop streaming).
        streaming: start streaming at once (default: wait for START_SEQUENCE).
        plane_interval_s: the minimum time between two applied plane changes.
        clock: monotonic seconds.
        device_name: IMAGE device name of the frames.
        noise_sigma: volume mode: Rician noise (sigma of each Gaussian channel, in image
            units) added to every resliced frame, as magnitude MR images have; 0 = none.
        seed: seed of the noise.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        sequence: Iterable[Frame] | None = None,
        volume: Volume | None = None,
        rate_hz: float = 5.0,
        needle_source: Callable[[], object] | None = None,
        initial_plane: PlaneGeometry | None = None,
        image_size: tuple[int, int] = (256, 256),
        pixel_spacing: tuple[float, float] = (1.0, 1.0),
        loop: bool = True,
        streaming: bool = False,
        plane_interval_s: float = PLANE_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
        device_name: str = IMAGE_DEVICE,
        noise_sigma: float = 0.0,
        seed: int = 0,
    ) -> None:
        if (sequence is None) == (volume is None):
            raise ValueError("give exactly one of sequence or volume")
        if not rate_hz > 0:
            raise ValueError(f"frame rate must be positive, got {rate_hz}")
        self._frames: list[Frame] | None = list(sequence) if sequence is not None else None
        if self._frames is not None and not self._frames:
            raise ValueError("the sequence has no frames")
        self._volume = volume
        self.rate_hz = float(rate_hz)
        self._needle_source = needle_source
        self._rows, self._cols = (int(v) for v in image_size)
        self._spacing = (float(pixel_spacing[0]), float(pixel_spacing[1]))
        if volume is not None and initial_plane is None:
            initial_plane = PlaneGeometry.from_centre(
                volume.center_lps, [1, 0, 0], [0, 1, 0], self._spacing, self._rows, self._cols
            )
        self._plane = initial_plane
        self._loop = loop
        self._clock = clock
        self._device = device_name
        if not noise_sigma >= 0:
            raise ValueError(f"noise sigma must be >= 0, got {noise_sigma}")
        self._noise_sigma = float(noise_sigma)
        self._rng = np.random.default_rng(seed)
        self._server = IgtlServer(host=host, port=port, stale_after_s=None, name="scanner")
        self._lock = threading.Condition()
        self._streaming = bool(streaming)
        self._scheduler = PlaneScheduler(plane_interval_s)
        self._applied: collections.deque[_AppliedPlane] = collections.deque(maxlen=1000)
        self._commands: collections.deque[tuple[str, str]] = collections.deque(maxlen=1000)
        self._next_index = 0
        self._instance = itertools.count(1)
        self.frames_sent = 0
        self._last_report = clock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._server.add_listener(self._on_message)

    # ---------------------------------------------------------------- life
    def start(self) -> SimulatedScanner:
        if self._running:
            return self
        self._server.start()  # raises OSError when the port is taken: nothing started
        self._running = True
        self._thread = threading.Thread(target=self._run, name="simulated-scanner", daemon=True)
        self._thread.start()
        log.info(
            "simulated scanner on %s:%d (%s, %.3g frames/s)",
            self._server.host,
            self.port,
            "sequence" if self._frames is not None else "volume",
            self.rate_hz,
        )
        return self

    def stop(self) -> None:
        if not self._running:
            return
        with self._lock:
            self._running = False
            self._lock.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._server.stop()
        log.info("simulated scanner stopped after %d frames", self.frames_sent)

    def __enter__(self) -> SimulatedScanner:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def server(self) -> IgtlServer:
        return self._server

    # ------------------------------------------------------------ observe
    @property
    def streaming(self) -> bool:
        with self._lock:
            return self._streaming

    @property
    def plane(self) -> PlaneGeometry | None:
        """The scan plane in use (volume mode), LPS."""
        with self._lock:
            return self._plane

    def applied_planes(self) -> list[tuple[float, PlaneGeometry, str]]:
        """(scanner clock time, plane, device) of every plane change applied, oldest first."""
        with self._lock:
            return [(a.time_s, a.plane, a.device) for a in self._applied]

    def commands(self) -> list[tuple[str, str]]:
        """(device name, text) of every scan command received."""
        with self._lock:
            return list(self._commands)

    def frame_now(self) -> Frame:
        """Make the frame that would be sent now (volume: reslice + needle; sequence: the next)."""
        with self._lock:
            return self._make_frame_locked(advance=False)

    # ----------------------------------------------------------- messages
    def _on_message(self, message, peer: str) -> None:
        self._server.clear(message.device_name)  # handled here, not through the queues
        if isinstance(message, StringMessage):
            text = message.text.strip().strip("\x00")
            if text not in SCAN_COMMANDS:
                log.info("scanner: ignoring STRING %s %r", message.device_name, text[:40])
                return
            name = message.device_name
            qid = name[4:] if name.startswith("CMD_") else name
            with self._lock:
                self._commands.append((name, text))
                if text == START_SEQUENCE:
                    self._streaming = True
                elif text in (STOP_SEQUENCE, START_UP):
                    self._streaming = False
                self._lock.notify_all()
            log.info("scanner: %s (%s)", text, name)
            self._send(
                StringMessage(("ACK_" + qid)[:20], message.text, timestamp=time.time()), peer
            )
        elif isinstance(message, TransformMessage) and message.device_name in PLANE_DEVICES:
            m = plane_matrix_from_wire(message.matrix_lps)
            try:
                plane = plane_from_matrix(m, self._rows, self._cols, self._spacing)
            except ValueError as exc:
                log.warning("scanner: bad %s matrix: %s", message.device_name, exc)
                return
            with self._lock:
                applied = self._scheduler.offer((plane, message.device_name), self._clock())
                if applied is not None:
                    self._apply_locked(*applied)
                self._lock.notify_all()
        else:
            log.info("scanner: ignoring %s %s", type(message).__name__, message.device_name)

    def _apply_locked(self, plane: PlaneGeometry, device: str) -> None:
        self._applied.append(_AppliedPlane(self._clock(), plane, device))
        if self._volume is not None:
            self._plane = plane
        log.info("scanner: %s applied, centre %s", device, np.round(plane.centre, 1).tolist())

    # ---------------------------------------------------------- streaming
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_frame = self._clock()
        while True:
            with self._lock:
                if not self._running:
                    return
                now = self._clock()
                due = self._scheduler.due(now)
                if due is not None:
                    self._apply_locked(*due)
                frame = None
                if self._streaming and now >= next_frame:
                    frame = self._make_frame_locked(advance=True)
                    next_frame = max(next_frame + period, now - period)
                waits = [self._scheduler.next_due_in(now)]
                waits.append(max(0.0, next_frame - now) if self._streaming else 1.0)
                wait = min(w for w in waits if w is not None)
            if frame is not None:
                self._send_frame(frame)
                continue
            with self._lock:
                if self._running:
                    self._lock.wait(timeout=max(wait, 0.001))
            if not self.streaming:
                next_frame = self._clock()

    def _make_frame_locked(self, *, advance: bool) -> Frame:
        t = time.time()
        if self._frames is not None:
            src = self._frames[self._next_index]
            if advance:
                self._next_index += 1
                if self._next_index >= len(self._frames):
                    self._next_index = 0
                    if not self._loop:
                        self._streaming = False
            return Frame(src.pixels, src.geometry, src.instance, t, src.source)
        plane = self._plane
        pixels = reslice(self._volume, plane)
        if self._needle_source is not None:
            needle = self._needle_source()
            if needle is not None:
                if not isinstance(needle, NeedleSegment):
                    needle = NeedleSegment.from_needle_state(needle)
                pixels = paint_needle(pixels, plane, needle)
        if self._noise_sigma > 0:
            pixels = rician(pixels, self._noise_sigma, self._rng)
        instance = next(self._instance) if advance else 0
        return Frame(pixels, plane, instance, t, "simulated scanner")

    def _send_frame(self, frame: Frame) -> None:
        px = frame.pixels
        if np.all(np.isfinite(px)) and px.min() >= 0 and px.max() <= 65535:
            px = np.rint(px).astype(np.uint16)
        stamp = float(frame.time_s or time.time())
        image = ImageMessage(self._device, px, frame.geometry, timestamp=stamp)
        if self._server.send(image) > 0:
            self._server.send(StringMessage(IMAGE_TIMESTAMP, f"{stamp:.6f}", timestamp=stamp))
        self.frames_sent += 1
        now = self._clock()
        if now - self._last_report >= 10.0:
            log.info("scanner: %d frames sent so far", self.frames_sent)
            self._last_report = now

    def _send(self, message, peer) -> None:
        try:
            self._server.send(message, to=peer)
        except NotConnectedError:
            log.info("scanner: %s could not be sent, %s is gone", message.device_name, peer)


# ---------------------------------------------------------- navigation side
@dataclass(frozen=True)
class ScannerCommandOutcome:
    """What became of a scan command: acknowledged or timed out.

    Attributes:
        command: ``START_UP``, ``START_SEQUENCE`` or ``STOP_SEQUENCE``.
        query_id: the ``<id>`` of ``CMD_<id>``.
        accepted: True when ``ACK_<id>`` came back with the same text.
        status: ``"accepted"``, ``"timed out"``, ``"not connected"`` or ``"mismatch"``.
        message: one line for a person.
        elapsed_s: seconds from sending to the answer (or the timeout).
    """

    command: str
    query_id: str
    accepted: bool
    status: str
    message: str = ""
    elapsed_s: float = 0.0


class ScannerLink(ClientLink):
    """Navigation-side link to a scanner bridge (an OpenIGTLink server, default port 18940).

    Received IMAGE messages become :class:`navapp.sequence.Frame` objects (pixels
    float32, geometry LPS, ``instance`` counting from 1, ``time_s`` the image's
    timestamp in epoch seconds), queued (:meth:`wait_frame`, at most
    ``max_frames``, oldest dropped) and handed to frame listeners on the reader thread.

    Args:
        host, port: the bridge.
        timeout_s: default wait for acknowledgements.
        query_ids: callable returning a fresh query id (default: time-based, unique).
        client: an :class:`IgtlClient` to use instead of making one.
        max_frames: queued frames kept for :meth:`wait_frame`.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        timeout_s: float = 2.0,
        query_ids: Callable[[], str] | None = None,
        client: IgtlClient | None = None,
        max_frames: int = 64,
        stale_after_s: float | None = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from navapp.robot.protocol import QueryIdFactory

        self.timeout_s = float(timeout_s)
        self._ids = query_ids or QueryIdFactory()
        self._clock = clock
        self._client = client or IgtlClient(
            host, port, stale_after_s=stale_after_s, name=f"scanner {host}:{port}"
        )
        self._frames: collections.deque[Frame] = collections.deque(maxlen=int(max_frames))
        self._cond = threading.Condition()
        self._count = 0
        self._timestamps: collections.deque[float] = collections.deque(maxlen=256)
        self._frame_listeners = ListenerList()
        self._timestamp_listeners = ListenerList()
        self._log_listeners = ListenerList()
        self._client.add_listener(self._on_message)
        self.last_frame: Frame | None = None

    @property
    def frames_received(self) -> int:
        with self._cond:
            return self._count

    @property
    def image_timestamps(self) -> list[float]:
        """The most recent IMAGE_TIMESTAMP values (epoch seconds), oldest first."""
        with self._cond:
            return list(self._timestamps)

    # ------------------------------------------------------------ listeners
    def add_frame_listener(self, callback: Callable[[Frame], None]) -> Callable[[], None]:
        return self._frame_listeners.add(callback)

    def add_timestamp_listener(self, callback: Callable[[float], None]) -> Callable[[], None]:
        return self._timestamp_listeners.add(callback)

    def add_log_listener(self, callback: Callable[[str, str], None]) -> Callable[[], None]:
        """``callback(kind, text)`` with kind ``sent``/``ack``/``timeout``/``info``."""
        return self._log_listeners.add(callback)

    # ------------------------------------------------------------- commands
    def start_up(self, timeout: float | None = None) -> ScannerCommandOutcome:
        return self._command(START_UP, timeout)

    def start_sequence(self, timeout: float | None = None) -> ScannerCommandOutcome:
        return self._command(START_SEQUENCE, timeout)

    def stop_sequence(self, timeout: float | None = None) -> ScannerCommandOutcome:
        return self._command(STOP_SEQUENCE, timeout)

    def send_plane(self, plane: PlaneGeometry | np.ndarray, index: int = 0) -> bool:
        """Send TRANSFORM ``PLANE_<index>`` (the protocol has no acknowledgement for it).

        ``plane`` is a :class:`PlaneGeometry` or a 4x4 :func:`plane_matrix` (LPS).
        Returns False when the link is down.
        """
        if index not in (0, 1, 2):
            raise ValueError(f"plane index must be 0, 1 or 2, got {index}")
        m = plane_matrix(plane) if isinstance(plane, PlaneGeometry) else np.asarray(plane, float)
        if m.shape != (4, 4):
            raise ValueError(f"a plane matrix must be 4x4, got {m.shape}")
        msg = TransformMessage(
            PLANE_DEVICES[index], plane_transform_for_wire(m), timestamp=time.time()
        )
        try:
            self._client.send(msg)
        except (NotConnectedError, OSError) as exc:
            self._log("info", f"{msg.device_name} not sent: {exc}")
            return False
        self._log("sent", f"TRANSFORM {msg.device_name} centre {np.round(m[:3, 3], 1).tolist()}")
        return True

    def wait_frame(self, timeout: float | None = None) -> Frame | None:
        """The oldest queued frame (removed), waiting up to ``timeout`` s; None on timeout."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._frames, timeout):
                return None
            return self._frames.popleft()

    def clear_frames(self) -> int:
        with self._cond:
            n = len(self._frames)
            self._frames.clear()
            return n

    # ------------------------------------------------------------ internals
    def _command(self, text: str, timeout: float | None) -> ScannerCommandOutcome:
        wait = self.timeout_s if timeout is None else timeout
        qid = self._ids()
        ack = "ACK_" + qid
        t0 = self._clock()
        try:
            self._client.send(StringMessage("CMD_" + qid, text, timestamp=time.time()))
        except (NotConnectedError, OSError) as exc:
            out = ScannerCommandOutcome(text, qid, False, "not connected", str(exc))
            self._log("timeout", f"{text}: not connected")
            return out
        self._log("sent", f"STRING CMD_{qid} {text!r}")
        msg = self._wait(ack, wait)
        elapsed = self._clock() - t0
        if msg is None:
            out = ScannerCommandOutcome(
                text, qid, False, "timed out", f"no {ack} within {wait:g} s", elapsed
            )
            self._log("timeout", f"{text} timed out")
        elif not isinstance(msg, StringMessage) or msg.text.strip() != text:
            out = ScannerCommandOutcome(
                text,
                qid,
                False,
                "mismatch",
                f"{ack} answered {getattr(msg, 'text', msg)!r}",
                elapsed,
            )
            self._log("info", out.message)
        else:
            out = ScannerCommandOutcome(text, qid, True, "accepted", "", elapsed)
            self._log("ack", f"{text} acknowledged")
        log.info("scanner: %s %s (%.1f ms)", text, out.status, elapsed * 1e3)
        return out

    def _on_message(self, message, peer: str) -> None:
        if isinstance(message, ImageMessage):
            self._client.clear(message.device_name)
            if message.pixels.ndim != 2:
                log.info("scanner link: ignoring a %d-slice IMAGE", message.num_slices)
                return
            with self._cond:
                self._count += 1
                instance = self._count
            frame = Frame(
                message.pixels.astype(np.float32),
                message.geometry,
                instance,
                message.timestamp or time.time(),
                message.device_name,
            )
            with self._cond:
                self._frames.append(frame)
                self.last_frame = frame
                listeners = list(self._frame_listeners)
                self._cond.notify_all()
            for cb in listeners:
                _call(cb, frame)
        elif isinstance(message, StringMessage) and message.device_name == IMAGE_TIMESTAMP:
            self._client.clear(IMAGE_TIMESTAMP)
            try:
                stamp = float(message.text.strip())
            except ValueError:
                log.info("scanner link: IMAGE_TIMESTAMP %r is not a number", message.text[:40])
                return
            with self._cond:
                self._timestamps.append(stamp)
                listeners = list(self._timestamp_listeners)
            for cb in listeners:
                _call(cb, stamp)

    def _log(self, kind: str, text: str) -> None:
        with self._cond:
            listeners = list(self._log_listeners)
        for cb in listeners:
            _call(cb, kind, text)


def _call(cb, *args) -> None:
    try:
        cb(*args)
    except Exception:
        log.exception("scanner listener failed")
