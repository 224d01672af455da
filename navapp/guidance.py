"""Live guidance: the needle tracker run on the scanner's real-time frames during insertion.

Two layers, no Qt, no threads of their own:

- :class:`LiveTracker` (pure bookkeeping): fed the robot's positions
  (``CURRENT_POSITION`` = needle tip pose, z axis = insertion direction, and the
  ``INSERTION_DEPTH`` the robot sends before it) and the scanner's frames, it builds
  the :class:`navapp.sequence.Kinematics` of the current insertion (entry point =
  where the needle leaves the guide, ``tip - depth * direction``; direction = the
  guide's insertion axis; both LPS), steps a :class:`navapp.tracking.NeedleTracker`
  on each frame and returns a frozen :class:`GuidanceUpdate`. A new guide pose
  (the guide moved: a new insertion) restarts the tracker.
- :class:`GuidanceLoop`: a :class:`LiveTracker` wired to a
  :class:`navapp.robot.link.RobotLink` and a :class:`navapp.scanner.ScannerLink`.
  It listens to the robot's positions and keeps the latest scanner frame
  (:meth:`GuidanceLoop.next_frame`, the older ones are skipped: tracking the
  newest image matters more than tracking every image); :meth:`GuidanceLoop.process`
  tracks one frame and reports the tracked tip and direction, rate-limited and only
  for frames whose status is ``tracked``:

  * to the robot as TRANSFORM ``NPOS_<id>`` (:meth:`RobotLink.send_needle_pose`;
    the robot answers whether the target is still reachable);
  * to the scanner bridge as TRANSFORM ``NEEDLE_TIP`` (translation = tip, z axis =
    direction; RAS on the wire). The protocol (``brp-robot-protocol.md``) has no
    scanner message for the tip, so this is an extension: the simulated scanner
    logs and ignores TRANSFORMs it does not know (only ``PLANE_<n>`` set the scan
    plane), a real bridge may use it to follow the tip with the scan plane.

  The caller owns the thread that calls ``next_frame``/``process`` (the app's
  tracking worker, a test's loop). Nothing here asks the robot to move: NPOS is
  feedback, the robot answers it with a STATUS and never moves on it.

Coordinates are LPS mm throughout; the wire's RAS is the codec's business.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navapp.geometry import PlaneGeometry, lps_to_ras, make_rigid, normalize, orthonormal_frame
from navapp.igtl.connection import NotConnectedError
from navapp.igtl.messages import TransformMessage
from navapp.sequence import Curvature, Frame, KinematicFrame, Kinematics
from navapp.tracking import NeedleTracker, TrackerConfig, TrackResult, TrackStatus
from navapp.tracking.result import Z_95

__all__ = [
    "NEEDLE_TIP_DEVICE",
    "OVERLAY_NEEDLE",
    "OVERLAY_TIP",
    "OVERLAY_UNCERTAINTY",
    "UNCERTAIN_TIP_MM",
    "GuidanceConfig",
    "GuidanceLoop",
    "GuidanceUpdate",
    "GuidePose",
    "LiveTracker",
    "ReportOutcome",
    "guide_exit_pose",
    "needle_bend_direction",
    "needle_pose_matrix",
    "scan_plane_along",
    "simulated_scanner_tracker_config",
    "tip_uncertainty_text",
    "tracking_overlay",
]

log = logging.getLogger(__name__)

#: TRANSFORM device the tracked tip goes to on the scanner link (an extension, see above).
NEEDLE_TIP_DEVICE = "NEEDLE_TIP"


@dataclass(frozen=True)
class GuidanceConfig:
    """Tuning of live guidance.

    Attributes:
        needle_diameter_mm: outer diameter of the needle (the tracker's band width).
        curvature: the robot's estimate of a curved needle, None for a straight one.
        pose_tolerance_mm: the guide exit moving farther than this starts a new insertion.
        pose_tolerance_deg: the insertion axis turning more than this starts a new insertion.
        min_depth_mm: frames taken while less needle than this is out of the guide are
            not tracked (there is nothing to see yet).
        report_interval_s: at most one NPOS (and one NEEDLE_TIP) per this interval.
        report_timeout_s: wait for the robot's acknowledgement of an NPOS.
        report_to_robot, report_to_scanner: switch each report on or off.
        depth_history: robot depth samples kept to find the depth at a frame's time.
        scanner_clock_offset_s: seconds added to a frame's time (the scanner's clock) to
            put it on navapp's clock, which stamps the robot's positions; positive when
            the scanner's clock is behind. The robot's depth for a frame is looked up
            at the corrected time.
    """

    needle_diameter_mm: float = 1.2
    curvature: Curvature | None = None
    pose_tolerance_mm: float = 1.0
    pose_tolerance_deg: float = 1.0
    min_depth_mm: float = 2.0
    report_interval_s: float = 0.5
    report_timeout_s: float = 1.0
    report_to_robot: bool = True
    report_to_scanner: bool = True
    depth_history: int = 512
    scanner_clock_offset_s: float = 0.0

    def __post_init__(self) -> None:
        if not (self.needle_diameter_mm > 0.0 and math.isfinite(self.needle_diameter_mm)):
            raise ValueError(
                f"needle diameter must be a positive number of mm, got {self.needle_diameter_mm}"
            )
        if not math.isfinite(self.scanner_clock_offset_s):
            raise ValueError(
                f"scanner clock offset must be finite, got {self.scanner_clock_offset_s}"
            )

    def robot_time(self, frame_time_s: float | None) -> float | None:
        """A frame's time (scanner clock, epoch s) on navapp's clock; None stays None."""
        return None if frame_time_s is None else float(frame_time_s) + self.scanner_clock_offset_s


@dataclass(frozen=True)
class GuidePose:
    """Where the needle leaves the guide and the guide's insertion axis (LPS mm, unit)."""

    entry_lps: np.ndarray
    direction_lps: np.ndarray

    def differs_from(self, other: GuidePose, tolerance_mm: float, tolerance_deg: float) -> bool:
        """True when the guide moved or turned beyond the tolerances (a new insertion)."""
        moved = float(np.linalg.norm(self.entry_lps - other.entry_lps)) > tolerance_mm
        cos = float(np.clip(self.direction_lps @ other.direction_lps, -1.0, 1.0))
        return moved or math.degrees(math.acos(cos)) > tolerance_deg


@dataclass(frozen=True)
class ReportOutcome:
    """What became of one report of the tracked tip.

    Attributes:
        to: ``"robot"`` (NPOS) or ``"scanner"`` (NEEDLE_TIP).
        sent: the message went out.
        accepted: robot only: it acknowledged and said the target is still reachable.
        message: one line for a person (the robot's answer, or why nothing was sent).
    """

    to: str
    sent: bool
    accepted: bool | None = None
    message: str = ""


@dataclass(frozen=True, eq=False)
class GuidanceUpdate:
    """One tracked frame, for the session and the views.

    Attributes:
        result: the tracker's :class:`TrackResult` for the frame.
        frame_instance: the frame's instance (as the scanner link numbered it).
        frame_time_s: the frame's acquisition time (epoch seconds) or None.
        insertion: counts insertions (tracker restarts) since the tracker was made, from 1.
        guide: the guide pose the kinematics were built from.
        depth_mm: the robot's insertion depth at the frame's time.
        needle_points_lps: (N, 2..) tracked needle from where it leaves the guide to the
            tracked tip (N, 3) LPS mm; None when lost.
        target_lps: (3,) the planned target when known.
        reports: the reports this frame triggered (empty when none was due).
        skipped_frames: frames that arrived while this one waited and were not tracked.
        frame: the tracked frame itself (for drawing the overlay; :meth:`without_frame`
            drops it before an update is kept for long).
    """

    result: TrackResult
    frame_instance: int
    frame_time_s: float | None
    insertion: int
    guide: GuidePose
    depth_mm: float
    needle_points_lps: np.ndarray | None
    target_lps: np.ndarray | None = None
    reports: tuple[ReportOutcome, ...] = ()
    skipped_frames: int = 0
    frame: Frame | None = field(default=None, repr=False)

    @property
    def status(self) -> TrackStatus:
        return self.result.status

    @property
    def tip_lps(self) -> np.ndarray | None:
        return self.result.tip_lps

    @property
    def direction_lps(self) -> np.ndarray | None:
        return self.result.direction_lps

    @property
    def tip_ras(self) -> np.ndarray | None:
        tip = self.result.tip_lps
        return None if tip is None else lps_to_ras(tip)

    @property
    def needle_points_ras(self) -> np.ndarray | None:
        pts = self.needle_points_lps
        return None if pts is None else lps_to_ras(pts)

    @property
    def time_ms(self) -> float:
        return self.result.time_ms

    @property
    def tip_source(self):
        """Which evidence placed the tip (:class:`~navapp.tracking.TipSource`)."""
        return self.result.tip_source

    @property
    def tip_interval_mm(self) -> tuple[float, float] | None:
        """Half widths (mm) of the tip's 95 % interval (along, across the needle), or
        None when lost."""
        r = self.result
        if r.tip_sigma_along_mm is None or r.tip_sigma_lateral_mm is None:
            return None
        return Z_95 * r.tip_sigma_along_mm, Z_95 * r.tip_sigma_lateral_mm

    @property
    def distance_to_target_mm(self) -> float | None:
        """Tracked tip to the planned target, mm (None without either)."""
        tip = self.result.tip_lps
        if tip is None or self.target_lps is None:
            return None
        return float(np.linalg.norm(tip - self.target_lps))

    def with_reports(self, reports: tuple[ReportOutcome, ...]) -> GuidanceUpdate:
        return _replace(self, reports=reports)

    def without_frame(self) -> GuidanceUpdate:
        return self if self.frame is None else _replace(self, frame=None)


def _replace(update: GuidanceUpdate, **changes) -> GuidanceUpdate:
    return dataclasses.replace(update, **changes)


def simulated_scanner_tracker_config(
    needle_diameter_mm: float = 1.2, base: TrackerConfig | None = None
) -> TrackerConfig:
    """Tracker tuning for frames of :class:`navapp.scanner.SimulatedScanner` (volume mode).

    Its :func:`navapp.scanner.paint_needle` draws the signal void ``max(2 d, 1.5)`` mm
    around the needle segment (``d`` its diameter), so the void ends that far past the
    real tip: a known artefact calibration, given to the tracker as
    ``void_tip_offset_mm`` (without it the tracked tip sits about 2.6 mm ahead of
    the true tip). A real scanner's offset comes from a phantom calibration instead.
    """
    offset = max(2.0 * float(needle_diameter_mm), 1.5)
    return dataclasses.replace(base or TrackerConfig(), void_tip_offset_mm=offset)


#: Overlay colours (RGB): tracked needle, tracked tip, kinematic (robot) tip.
OVERLAY_NEEDLE = (255, 140, 12)
OVERLAY_TIP = (255, 115, 255)
OVERLAY_UNCERTAINTY = (40, 210, 255)  # the tip's 95 % interval: cyan


def tracking_overlay(frame: Frame, update: GuidanceUpdate | None) -> np.ndarray:
    """The frame as an (rows, columns, 3) uint8 RGB image with the tracked needle drawn on it.

    Grey levels are the 1st to 99.5th percentile of the frame; the tracked needle
    (its points projected into the frame's plane) is an orange line, the tracked
    tip a magenta ring, and the tip's 95 % interval (the tracker's reported
    uncertainty along and across the needle, :class:`~navapp.tracking.TrackResult`)
    a cyan ellipse: long along the needle while only the robot's depth places the
    tip. Nothing is drawn for a lost frame or without an update.
    """
    import cv2

    px = np.asarray(frame.pixels, dtype=np.float32)
    lo, hi = np.percentile(px, [1.0, 99.5])
    grey = np.clip((px - lo) / max(float(hi - lo), 1e-6) * 255.0, 0, 255).astype(np.uint8)
    rgb = np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))
    if update is None or update.needle_points_lps is None or update.tip_lps is None:
        return rgb
    shift = 4  # fixed-point bits: sub-pixel positions
    scale = float(1 << shift)
    pts, _ = frame.geometry.patient_to_pixel(update.needle_points_lps)
    poly = np.round(pts * scale).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(rgb, [poly], False, OVERLAY_NEEDLE, 1, cv2.LINE_AA, shift)
    tip, _ = frame.geometry.patient_to_pixel(update.tip_lps[None, :])
    centre = tuple(int(v) for v in np.round(tip[0] * scale))
    cv2.circle(rgb, centre, int(3 * scale), OVERLAY_TIP, 1, cv2.LINE_AA, shift)
    ellipse = _uncertainty_ellipse_px(frame.geometry, update)
    if ellipse is not None:
        (along_px, across_px), angle_deg = ellipse
        axes = (round(along_px * scale), round(across_px * scale))
        cv2.ellipse(
            rgb, centre, axes, angle_deg, 0.0, 360.0, OVERLAY_UNCERTAINTY, 1, cv2.LINE_AA, shift
        )
    return rgb


#: A tip whose 95 % interval along the needle is wider than this (mm) gets a warning.
UNCERTAIN_TIP_MM = 2.0

_SOURCE_WORDS = {
    "kinematics": "the robot's depth alone",
    "image": "the needle's end in the image",
    "fused": "the image and the robot's depth",
}


def tip_uncertainty_text(update: GuidanceUpdate | None) -> tuple[str, bool]:
    """One line for a person about how far to trust the tracked tip, and whether to
    warn (the 95 % interval along the needle is wider than :data:`UNCERTAIN_TIP_MM`).
    ``("-", False)`` without an update, ``("lost", False)`` without a tip."""
    if update is None:
        return "-", False
    interval = update.tip_interval_mm
    if update.tip_lps is None or interval is None:
        return "lost", False
    along, across = interval
    source = str(getattr(update.tip_source, "value", update.tip_source))
    text = (
        f"\u00b1{along:.1f} mm along, \u00b1{across:.1f} mm across (95 %);"
        f" placed by {_SOURCE_WORDS.get(source, source)}"
    )
    warn = along > UNCERTAIN_TIP_MM
    if warn:
        text += " - not confirmed by the image"
    return text, warn


def _uncertainty_ellipse_px(geometry, update: GuidanceUpdate):
    """((along, across) semi-axes in pixels, angle of the along axis in degrees from the
    columns toward the rows) of the tip's 95 % interval in the frame, or None when the
    result carries no uncertainty. The along axis is the needle's direction projected
    into the plane (shorter when the needle leaves the plane); at least one pixel each."""
    interval = update.tip_interval_mm
    if interval is None or update.direction_lps is None:
        return None
    sr, sc = (float(v) for v in geometry.pixel_spacing)
    d = np.asarray(update.direction_lps, dtype=np.float64)
    du = float(d @ geometry.row_direction) / sc  # columns per mm along the needle
    dv = float(d @ geometry.column_direction) / sr
    in_plane_px = math.hypot(du, dv)
    if not math.isfinite(in_plane_px) or in_plane_px < 1e-9:
        return None
    along = max(interval[0] * in_plane_px, 1.0)
    across = max(interval[1] / (0.5 * (sr + sc)), 1.0)
    return (along, across), math.degrees(math.atan2(dv, du))


def needle_pose_matrix(tip_lps, direction_lps) -> np.ndarray:
    """4x4 LPS pose: translation = tip, z axis = needle direction (as NPOS and CURRENT_POSITION)."""
    return make_rigid(orthonormal_frame(direction_lps), np.asarray(tip_lps, dtype=np.float64))


def guide_exit_pose(tip_pose_lps, insertion_depth_mm: float | None) -> np.ndarray:
    """Needle-guide exit pose (4x4 LPS): the robot's reported tip pose moved back along its
    z (insertion) axis by the insertion depth (mm; None counts as 0).

    The rotation is kept as given; the z column is used as it is (a unit axis from a
    rigid pose). Returns a new array.
    """
    pose = np.asarray(tip_pose_lps, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"robot pose must be a 4x4 matrix, got shape {pose.shape}")
    guide = np.array(pose)
    guide[:3, 3] -= (insertion_depth_mm or 0.0) * pose[:3, 2]
    return guide


def needle_bend_direction(guide_pose_lps, rotation_deg: float) -> np.ndarray:
    """(3,) LPS direction a curved needle bends towards: the guide pose's x axis turned by
    ``rotation_deg`` (degrees) about its z (insertion) axis, towards its y axis."""
    pose = np.asarray(guide_pose_lps, dtype=np.float64)
    if pose.shape not in ((3, 3), (4, 4)):
        raise ValueError(f"guide pose must be a 3x3 or 4x4 matrix, got shape {pose.shape}")
    angle = math.radians(float(rotation_deg))
    return math.cos(angle) * pose[:3, 0] + math.sin(angle) * pose[:3, 1]


def scan_plane_along(
    entry_lps,
    direction_lps,
    length_mm: float,
    *,
    size: tuple[int, int] = (160, 160),
    pixel_spacing: tuple[float, float] = (1.0, 1.0),
    across_lps=None,
) -> PlaneGeometry:
    """A scan plane containing the needle axis: rows along the needle, centred on its middle.

    ``across_lps`` (default a deterministic perpendicular) is the plane's column direction;
    it is made orthogonal to the needle direction.
    """
    d = normalize(direction_lps, "needle direction")
    if across_lps is None:
        across = orthonormal_frame(d)[:, 0]
    else:
        a = np.asarray(across_lps, dtype=np.float64)
        across = normalize(a - (a @ d) * d, "plane column direction")
    centre = np.asarray(entry_lps, dtype=np.float64) + 0.5 * float(length_mm) * d
    return PlaneGeometry.from_centre(centre, d, across, pixel_spacing, size[0], size[1])


class _DepthHistory:
    """Robot depth over time (epoch s): linear interpolation inside, the nearest end outside."""

    def __init__(self, maxlen: int) -> None:
        self._times: collections.deque[float] = collections.deque(maxlen=maxlen)
        self._depths: collections.deque[float] = collections.deque(maxlen=maxlen)

    def clear(self) -> None:
        self._times.clear()
        self._depths.clear()

    def add(self, time_s: float, depth_mm: float) -> None:
        if self._times and time_s < self._times[-1]:
            time_s = self._times[-1]
        self._times.append(float(time_s))
        self._depths.append(float(depth_mm))

    def at(self, time_s: float | None) -> float | None:
        if not self._times:
            return None
        if time_s is None or time_s >= self._times[-1]:
            return self._depths[-1]
        if time_s <= self._times[0]:
            return self._depths[0]
        times = list(self._times)
        i = bisect.bisect_right(times, time_s)
        t0, t1 = times[i - 1], times[i]
        d0, d1 = self._depths[i - 1], self._depths[i]
        if t1 - t0 < 1e-9:
            return d1
        return d0 + (d1 - d0) * (time_s - t0) / (t1 - t0)


class LiveTracker:
    """The tracker of the current insertion, fed robot positions and scanner frames.

    :meth:`update_robot` may be called from any thread (a link's reader thread);
    :meth:`step` from one thread at a time (the tracking worker).

    Args:
        config: :class:`GuidanceConfig`.
        tracker_config: the :class:`NeedleTracker`'s tuning.
        target_lps: the planned target (3,) LPS, for the distance tip-to-target.
        wall_clock: epoch seconds, stamps robot positions (frames carry epoch times).
    """

    def __init__(
        self,
        config: GuidanceConfig | None = None,
        tracker_config: TrackerConfig | None = None,
        *,
        target_lps=None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.config = config or GuidanceConfig()
        self.tracker_config = tracker_config or TrackerConfig()
        self._wall = wall_clock
        self._lock = threading.Lock()
        self._guide: GuidePose | None = None
        self._depths = _DepthHistory(self.config.depth_history)
        self._depth_reported = False
        self._tracker: NeedleTracker | None = None
        self._tracker_guide: GuidePose | None = None
        self.insertions = 0
        self.target_lps = None if target_lps is None else np.asarray(target_lps, float).copy()

    # ------------------------------------------------------------ robot
    def update_robot(self, pose_lps, insertion_depth_mm: float | None, time_s=None) -> None:
        """A robot position: ``pose_lps`` 4x4 tip pose (LPS), the depth it reported (mm).

        Without a reported depth (a robot that does not send INSERTION_DEPTH) the guide
        exit is where the tip was when the axis was last set, and the depth is the tip's
        advance along the axis from there.
        """
        pose = np.asarray(pose_lps, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            log.info("guidance: ignoring a robot pose of shape %s", pose.shape)
            return
        tip = pose[:3, 3].copy()
        try:
            direction = normalize(pose[:3, 2], "robot insertion axis")
        except ValueError:
            log.info("guidance: ignoring a robot pose with no insertion axis")
            return
        stamp = self._wall() if time_s is None else float(time_s)
        with self._lock:
            if insertion_depth_mm is not None and math.isfinite(float(insertion_depth_mm)):
                depth = max(0.0, float(insertion_depth_mm))
                guide = GuidePose(tip - depth * direction, direction)
            else:
                guide = self._guide_from_tip_locked(tip, direction)
                depth = max(0.0, float((tip - guide.entry_lps) @ guide.direction_lps))
            if self._guide is None or guide.differs_from(
                self._guide, self.config.pose_tolerance_mm, self.config.pose_tolerance_deg
            ):
                self._guide = guide
                self._depths.clear()
            self._depths.add(stamp, depth)

    def _guide_from_tip_locked(self, tip: np.ndarray, direction: np.ndarray) -> GuidePose:
        guide = self._guide
        if guide is not None:
            rel = tip - guide.entry_lps
            along = float(rel @ guide.direction_lps)
            lateral = float(np.linalg.norm(rel - along * guide.direction_lps))
            turned = GuidePose(guide.entry_lps, direction).differs_from(
                guide, math.inf, self.config.pose_tolerance_deg
            )
            if not turned and lateral <= self.config.pose_tolerance_mm and along >= -1.0:
                return guide
        return GuidePose(tip, direction)

    @property
    def guide(self) -> GuidePose | None:
        with self._lock:
            return self._guide

    def depth_at(self, time_s: float | None = None) -> float | None:
        """The robot's depth (mm) at epoch ``time_s`` (latest when None); None before any position."""
        with self._lock:
            return self._depths.at(time_s)

    def reset(self) -> None:
        """Forget the current insertion's tracker (the next frame starts a new one)."""
        self._tracker = None
        self._tracker_guide = None

    # ------------------------------------------------------------ frames
    def step(self, frame: Frame, skipped_frames: int = 0) -> GuidanceUpdate | None:
        """Track ``frame``; None when no robot position is known or too little needle is out."""
        with self._lock:
            guide = self._guide
            depth = self._depths.at(self.config.robot_time(frame.time_s))
        if guide is None or depth is None or depth < self.config.min_depth_mm:
            return None
        kinematics = Kinematics(
            guide.entry_lps,
            guide.direction_lps,
            self.config.needle_diameter_mm,
            self.config.curvature,
            (KinematicFrame(int(frame.instance), float(depth), frame.time_s),),
        )
        if self._tracker is None or self._tracker_guide is not guide:
            self._tracker = NeedleTracker(kinematics, self.tracker_config)
            self._tracker_guide = guide
            self.insertions += 1
            log.info(
                "guidance: insertion %d from %s along %s",
                self.insertions,
                np.round(guide.entry_lps, 1).tolist(),
                np.round(guide.direction_lps, 3).tolist(),
            )
        else:
            # NeedleTracker reads the depth of each frame from its kinematics: hand it the
            # kinematics of this frame (same entry and axis, this frame's depth).
            self._tracker.kinematics = kinematics
        result = self._tracker.step(frame)
        return GuidanceUpdate(
            result=result,
            frame_instance=int(frame.instance),
            frame_time_s=frame.time_s,
            insertion=self.insertions,
            guide=guide,
            depth_mm=float(depth),
            needle_points_lps=_needle_points(result, guide, frame.geometry),
            target_lps=self.target_lps,
            skipped_frames=int(skipped_frames),
            frame=frame,
        )


def _needle_points(result: TrackResult, guide: GuidePose, geometry: PlaneGeometry):
    """The tracked needle from the guide exit (projected onto the model) to the tip, LPS."""
    tip, direction = result.tip_lps, result.direction_lps
    if tip is None or direction is None:
        return None
    model = result.model
    if model is not None and model.kind == "arc":
        a, b, r = model.params
        tip_px = np.asarray(result.tip_pixel, dtype=np.float64)
        entry_px, _ = geometry.patient_to_pixel(guide.entry_lps[None, :])
        centre = np.array([a, b])
        t0 = math.atan2(*(entry_px[0] - centre)[::-1])
        t1 = math.atan2(*(tip_px - centre)[::-1])
        dt = (t1 - t0 + math.pi) % (2 * math.pi) - math.pi
        angles = t0 + np.linspace(0.0, 1.0, 24) * dt
        px = centre + r * np.column_stack([np.cos(angles), np.sin(angles)])
        pts = geometry.pixel_to_patient(px)
        pts[-1] = tip
        return pts
    along = float((tip - guide.entry_lps) @ direction)
    start = tip - max(along, 0.0) * direction
    return np.vstack([start, tip])


@dataclass
class _FrameSlot:
    """The newest frame, waiting to be tracked (older ones are counted and dropped)."""

    cond: threading.Condition = field(default_factory=threading.Condition)
    frame: Frame | None = None
    skipped: int = 0
    closed: bool = False


class GuidanceLoop:
    """A :class:`LiveTracker` wired to the robot and scanner links (see the module docstring).

    Args:
        robot_link: a connected :class:`navapp.robot.link.RobotLink` (positions in,
            NPOS out), or None.
        scanner_link: a :class:`navapp.scanner.ScannerLink` (frames in, NEEDLE_TIP out),
            or None (then feed :meth:`offer_frame` yourself).
        config, tracker_config, target_lps: see :class:`LiveTracker`.
        clock: monotonic seconds, for the report rate.
    """

    def __init__(
        self,
        robot_link=None,
        scanner_link=None,
        config: GuidanceConfig | None = None,
        tracker_config: TrackerConfig | None = None,
        *,
        target_lps=None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.tracker = LiveTracker(config, tracker_config, target_lps=target_lps)
        self.config = self.tracker.config
        self.robot_link = robot_link
        self.scanner_link = scanner_link
        self._clock = clock
        self._slot = _FrameSlot()
        self._removers: list[Callable[[], None]] = []
        self._last_report: float | None = None
        self.frames_tracked = 0
        self.reports_sent = 0

    # ------------------------------------------------------------ wiring
    def attach(self) -> GuidanceLoop:
        """Start listening to the links (robot positions, scanner frames). Returns self."""
        self._slot.closed = False
        if self.robot_link is not None:
            self._removers.append(self.robot_link.add_position_listener(self._on_position))
            position = self.robot_link.position
            if position is not None:
                self._on_position(position)
        if self.scanner_link is not None:
            self._removers.append(self.scanner_link.add_frame_listener(self.offer_frame))
        return self

    def detach(self) -> None:
        """Stop listening; a :meth:`next_frame` waiting returns None at once."""
        for remove in self._removers:
            remove()
        self._removers.clear()
        with self._slot.cond:
            self._slot.closed = True
            self._slot.frame = None
            self._slot.cond.notify_all()

    def __enter__(self) -> GuidanceLoop:
        return self.attach()

    def __exit__(self, *exc) -> None:
        self.detach()

    def _on_position(self, position) -> None:
        self.tracker.update_robot(position.pose_lps, position.insertion_depth_mm)

    # ------------------------------------------------------------ frames
    def offer_frame(self, frame: Frame) -> None:
        """A new frame (any thread): it replaces one still waiting, which counts as skipped."""
        with self._slot.cond:
            if self._slot.closed:
                return
            if self._slot.frame is not None:
                self._slot.skipped += 1
            self._slot.frame = frame
            self._slot.cond.notify_all()

    def next_frame(self, timeout: float | None = None) -> tuple[Frame, int] | None:
        """The newest frame and how many were skipped before it; None on timeout or detach."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._slot.cond:
            while self._slot.frame is None and not self._slot.closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._slot.cond.wait(remaining)
            if self._slot.frame is None:
                return None
            frame, skipped = self._slot.frame, self._slot.skipped
            self._slot.frame, self._slot.skipped = None, 0
            return frame, skipped

    def process(self, frame: Frame, skipped_frames: int = 0) -> GuidanceUpdate | None:
        """Track ``frame`` and send the reports that are due (see the module docstring)."""
        update = self.tracker.step(frame, skipped_frames)
        if update is None:
            return None
        self.frames_tracked += 1
        if update.status is TrackStatus.TRACKED:
            now = self._clock()
            due = self._last_report is None or now - self._last_report >= (
                self.config.report_interval_s
            )
            if due:
                self._last_report = now
                reports = self._report(update)
                if reports:
                    update = update.with_reports(reports)
        return update

    def _report(self, update: GuidanceUpdate) -> tuple[ReportOutcome, ...]:
        pose = needle_pose_matrix(update.tip_lps, update.direction_lps)
        out = []
        if self.config.report_to_robot and self.robot_link is not None:
            outcome = self.robot_link.send_needle_pose(pose, timeout=self.config.report_timeout_s)
            sent = outcome.status != "not connected"
            out.append(ReportOutcome("robot", sent, outcome.accepted, outcome.describe()))
            self.reports_sent += int(sent)
        if self.config.report_to_scanner and self.scanner_link is not None:
            out.append(self._report_to_scanner(pose))
        return tuple(out)

    def _report_to_scanner(self, pose: np.ndarray) -> ReportOutcome:
        message = TransformMessage(NEEDLE_TIP_DEVICE, pose, timestamp=time.time())
        try:
            self.scanner_link.client.send(message)
        except (NotConnectedError, OSError) as exc:
            return ReportOutcome("scanner", False, None, f"{NEEDLE_TIP_DEVICE} not sent: {exc}")
        return ReportOutcome("scanner", True, None, f"TRANSFORM {NEEDLE_TIP_DEVICE}")
