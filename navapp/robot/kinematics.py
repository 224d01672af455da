"""Kinematics of an MRI needle-guide robot: five joints, workspace, speeds, reachability.

The model is the layout of the MRI-compatible prostate and neuro needle guides:
a base that slides in two axes over a plane, a guide that tilts about two axes,
and an insertion axis that drives the needle along the guide.

Robot frame (mm): the base slides in the plane ``z = 0``; with both angles at
zero the needle points along +z (the insertion axis). Joints:

- ``x_mm``, ``y_mm``: position of the guide's pivot in the base plane;
- ``pitch_deg``: rotation of the guide about the robot's x axis (positive turns
  the needle towards -y), ``yaw_deg``: rotation about the robot's y axis
  (positive turns it towards +x). The guide's rotation is ``R_y(yaw) @ R_x(pitch)``,
  so the needle direction is ``(sin yaw cos pitch, -sin pitch, cos yaw cos pitch)``;
- ``depth_mm``: insertion depth, the needle length out of the guide's exit. The
  exit lies ``guide_length_mm`` from the pivot along the needle, so the tip is
  ``pivot + (guide_length_mm + depth_mm) * direction``.

A pose is a 4x4 rigid transform whose translation is a point (the needle tip)
and whose z column is the needle direction, as the BRP ``TGT_`` target and
``CURRENT_POSITION`` transforms are. The rotation about the needle's own axis
("roll") is not a joint: the reachable pose keeps the roll of the asked pose.
Everything here is pure: arrays in, frozen dataclasses out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from navapp.errors import InputError
from navapp.geometry import is_rigid, make_rigid, normalize, orthonormal_frame

__all__ = [
    "JOINT_NAMES",
    "JointPath",
    "JointSegment",
    "JointState",
    "NeedleGuideKinematics",
    "Reachability",
    "SpeedLimits",
    "WorkspaceLimits",
    "guide_rotation",
    "needle_direction",
    "plan_insertion",
    "plan_move",
]

JOINT_NAMES = ("x_mm", "y_mm", "pitch_deg", "yaw_deg", "depth_mm")


@dataclass(frozen=True)
class JointState:
    """The robot's five joint values (mm and degrees)."""

    x_mm: float = 0.0
    y_mm: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    depth_mm: float = 0.0

    def as_array(self) -> np.ndarray:
        """(5,) float64 in the order of :data:`JOINT_NAMES`."""
        return np.array(
            [self.x_mm, self.y_mm, self.pitch_deg, self.yaw_deg, self.depth_mm], dtype=np.float64
        )

    @classmethod
    def from_array(cls, values) -> JointState:
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.shape != (5,) or not np.all(np.isfinite(v)):
            raise InputError(f"joint values must be 5 finite numbers, got {values!r}")
        return cls(*(float(a) for a in v))

    def with_depth(self, depth_mm: float) -> JointState:
        return replace(self, depth_mm=float(depth_mm))

    def alignment_distance(self, other: JointState) -> tuple[float, float]:
        """(base distance mm, largest angle difference deg) between the two guide alignments."""
        base = math.hypot(self.x_mm - other.x_mm, self.y_mm - other.y_mm)
        angle = max(abs(self.pitch_deg - other.pitch_deg), abs(self.yaw_deg - other.yaw_deg))
        return base, angle


@dataclass(frozen=True)
class WorkspaceLimits:
    """Joint ranges (inclusive). Defaults describe a small needle guide for a closed bore."""

    x_mm: tuple[float, float] = (-50.0, 50.0)
    y_mm: tuple[float, float] = (-50.0, 50.0)
    pitch_deg: tuple[float, float] = (-30.0, 30.0)
    yaw_deg: tuple[float, float] = (-30.0, 30.0)
    depth_mm: tuple[float, float] = (0.0, 150.0)

    def __post_init__(self) -> None:
        for name in JOINT_NAMES:
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise InputError(f"workspace limit {name} must be (low, high), got {(lo, hi)}")
            object.__setattr__(self, name, (lo, hi))

    def violations(self, joints: JointState, tol: float = 1e-9) -> tuple[str, ...]:
        """One sentence per joint outside its range (empty when inside)."""
        out = []
        for name in JOINT_NAMES:
            lo, hi = getattr(self, name)
            v = getattr(joints, name)
            if v < lo - tol or v > hi + tol:
                out.append(f"{name} {v:.1f} outside [{lo:g}, {hi:g}]")
        return tuple(out)

    def clamp(self, joints: JointState) -> JointState:
        """The nearest joint values inside the ranges."""
        return JointState(
            *(float(np.clip(getattr(joints, n), *getattr(self, n))) for n in JOINT_NAMES)
        )


@dataclass(frozen=True)
class SpeedLimits:
    """Maximum joint speeds: base mm/s (per axis), angles deg/s, insertion mm/s."""

    base_mm_s: float = 8.0
    angle_deg_s: float = 10.0
    insertion_mm_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("base_mm_s", "angle_deg_s", "insertion_mm_s"):
            v = float(getattr(self, name))
            if not (v > 0 and math.isfinite(v)):
                raise InputError(f"speed limit {name} must be positive, got {v}")
            object.__setattr__(self, name, v)

    def as_array(self) -> np.ndarray:
        """(5,) per-joint speed limits in the order of :data:`JOINT_NAMES`."""
        return np.array(
            [
                self.base_mm_s,
                self.base_mm_s,
                self.angle_deg_s,
                self.angle_deg_s,
                self.insertion_mm_s,
            ]
        )


def guide_rotation(pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """3x3 rotation of the guide, ``R_y(yaw) @ R_x(pitch)``; its z column is the needle direction."""
    p, y = math.radians(pitch_deg), math.radians(yaw_deg)
    cp, sp, cy, sy = math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return ry @ rx


def needle_direction(pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """(3,) unit needle direction in the robot frame for the two guide angles."""
    return guide_rotation(pitch_deg, yaw_deg)[:, 2]


@dataclass(frozen=True)
class Reachability:
    """The answer to "can the robot reach this pose?" (robot frame).

    Attributes:
        reachable: True when the exact joint solution lies inside the workspace.
        joints: the solution clamped to the workspace (equal to the exact one when reachable).
        exact_joints: the unclamped solution, or None when the direction has no solution.
        pose: 4x4 tip pose the robot reaches with ``joints`` (roll of the asked pose).
        position_error_mm: distance between the asked tip and the reachable tip.
        violations: why not, one sentence per limit (empty when reachable).
    """

    reachable: bool
    joints: JointState
    exact_joints: JointState | None
    pose: np.ndarray = field(repr=False)
    position_error_mm: float
    violations: tuple[str, ...]

    @property
    def reason(self) -> str:
        return "; ".join(self.violations)


class NeedleGuideKinematics:
    """Forward and inverse kinematics, reachability and speeds of the needle guide.

    Args:
        limits: joint ranges.
        speeds: maximum joint speeds.
        guide_length_mm: pivot to guide exit along the needle (mm, >= 0).
    """

    def __init__(
        self,
        limits: WorkspaceLimits | None = None,
        speeds: SpeedLimits | None = None,
        guide_length_mm: float = 20.0,
    ) -> None:
        self.limits = limits or WorkspaceLimits()
        self.speeds = speeds or SpeedLimits()
        if not (guide_length_mm >= 0 and math.isfinite(guide_length_mm)):
            raise InputError(f"guide length must be >= 0 mm, got {guide_length_mm}")
        self.guide_length_mm = float(guide_length_mm)

    # ------------------------------------------------------------ forward
    def pivot(self, joints: JointState) -> np.ndarray:
        """(3,) guide pivot in the robot frame (on the base plane z = 0)."""
        return np.array([joints.x_mm, joints.y_mm, 0.0])

    def guide_exit(self, joints: JointState) -> np.ndarray:
        """(3,) where the needle leaves the guide (tip position at depth 0)."""
        d = needle_direction(joints.pitch_deg, joints.yaw_deg)
        return self.pivot(joints) + self.guide_length_mm * d

    def forward(self, joints: JointState, roll_reference=None) -> np.ndarray:
        """4x4 needle tip pose in the robot frame.

        Args:
            joints: joint values.
            roll_reference: optional 4x4 (or 3x3) pose whose x axis, projected
                orthogonal to the needle, sets the pose's x axis; default the guide's
                own x axis.
        """
        rotation = guide_rotation(joints.pitch_deg, joints.yaw_deg)
        d = rotation[:, 2]
        if roll_reference is not None:
            ref = np.asarray(roll_reference, dtype=np.float64)[:3, 0]
            rotation = orthonormal_frame(d, hint=ref)
        tip = self.pivot(joints) + (self.guide_length_mm + joints.depth_mm) * d
        return make_rigid(rotation, tip)

    # ------------------------------------------------------------ inverse
    def inverse(self, pose) -> Reachability:
        """Joints that put the needle tip at the pose's translation along its z axis.

        The direction fixes both angles; the line through the target along the
        direction meets the base plane at the pivot; the distance along the line
        fixes the depth. Raises :class:`InputError` for a matrix that is not a
        rigid 4x4.
        """
        m = np.asarray(pose, dtype=np.float64)
        if m.shape != (4, 4) or not is_rigid(m, tol=1e-4):
            raise InputError("target pose must be a rigid 4x4 transform")
        target = m[:3, 3]
        d = normalize(m[:3, 2], "needle direction")
        if d[2] <= 1e-6:
            pose_out = self.forward(JointState(), roll_reference=m)
            return Reachability(
                reachable=False,
                joints=JointState(),
                exact_joints=None,
                pose=pose_out,
                position_error_mm=float(np.linalg.norm(pose_out[:3, 3] - target)),
                violations=("needle direction does not point along the insertion axis (+z)",),
            )
        pitch = -math.degrees(math.asin(float(np.clip(d[1], -1.0, 1.0))))
        yaw = math.degrees(math.atan2(float(d[0]), float(d[2])))
        along = float(target[2] / d[2])  # pivot (z = 0) to target along the needle
        pivot = target - along * d
        exact = JointState(
            x_mm=float(pivot[0]),
            y_mm=float(pivot[1]),
            pitch_deg=pitch,
            yaw_deg=yaw,
            depth_mm=along - self.guide_length_mm,
        )
        violations = self.limits.violations(exact)
        joints = self.limits.clamp(exact) if violations else exact
        pose_out = self.forward(joints, roll_reference=m)
        return Reachability(
            reachable=not violations,
            joints=joints,
            exact_joints=exact,
            pose=pose_out,
            position_error_mm=float(np.linalg.norm(pose_out[:3, 3] - target)),
            violations=violations,
        )

    def is_reachable(self, pose) -> bool:
        return self.inverse(pose).reachable

    # --------------------------------------------------------------- feedback
    def target_still_reachable(
        self,
        tip,
        direction,
        target,
        depth_mm: float,
        tolerance_mm: float = 2.0,
    ) -> tuple[bool, float, str]:
        """Whether a straight needle continuing from a tracked tip still meets the target.

        Args:
            tip: (3,) tracked needle tip, robot frame.
            direction: (3,) tracked needle direction at the tip.
            target: (3,) target point, robot frame.
            depth_mm: current insertion depth (the remaining travel is the rest of the axis).
            tolerance_mm: largest acceptable miss distance.

        Returns:
            (still reachable, miss distance mm, one-line reason).
        """
        t = np.asarray(target, dtype=np.float64).reshape(3)
        p = np.asarray(tip, dtype=np.float64).reshape(3)
        d = normalize(direction, "needle direction")
        ahead = float((t - p) @ d)
        miss = float(np.linalg.norm((t - p) - ahead * d))
        remaining = self.limits.depth_mm[1] - float(depth_mm)
        if np.linalg.norm(t - p) <= tolerance_mm:
            return True, float(np.linalg.norm(t - p)), "tip at the target"
        if ahead < 0:
            return False, float(np.linalg.norm(t - p)), f"target {-ahead:.1f} mm behind the tip"
        if miss > tolerance_mm:
            return False, miss, f"needle line misses the target by {miss:.1f} mm"
        if ahead > remaining + tolerance_mm:
            return False, miss, f"target {ahead:.1f} mm ahead, only {remaining:.1f} mm of travel"
        return True, miss, f"target {ahead:.1f} mm ahead, miss {miss:.1f} mm"

    # ----------------------------------------------------------- placement
    def calibration_for_entry(self, entry, direction, standoff_mm: float = 5.0) -> np.ndarray:
        """A robot-to-patient transform (4x4) that puts the home guide in front of an entry point.

        With the returned calibration, joints all zero align the needle with
        ``direction`` and put the guide exit ``standoff_mm`` before ``entry`` (both
        in patient coordinates). Useful for demos and tests; a real robot is
        registered with a fiducial frame instead.
        """
        d = normalize(direction, "direction")
        rotation = orthonormal_frame(d)
        exit_point = np.asarray(entry, dtype=np.float64).reshape(3) - float(standoff_mm) * d
        origin = exit_point - self.guide_length_mm * d
        return make_rigid(rotation, origin)


# ------------------------------------------------------------------- motion
@dataclass(frozen=True)
class JointSegment:
    """Straight-line motion in joint space from ``start`` to ``goal`` in ``duration_s``.

    All joints start and stop together (the slowest joint sets the duration).
    """

    start: JointState
    goal: JointState
    duration_s: float

    def at(self, t_s: float) -> JointState:
        """Joints ``t_s`` seconds into the segment (clamped to its ends)."""
        if self.duration_s <= 0 or t_s >= self.duration_s:
            return self.goal
        if t_s <= 0:
            return self.start
        f = t_s / self.duration_s
        a, b = self.start.as_array(), self.goal.as_array()
        return JointState.from_array(a + f * (b - a))


@dataclass(frozen=True)
class JointPath:
    """Segments run one after the other."""

    segments: tuple[JointSegment, ...]

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    @property
    def goal(self) -> JointState:
        return self.segments[-1].goal

    def at(self, t_s: float) -> JointState:
        """Joints ``t_s`` seconds after the start (the goal once finished)."""
        for seg in self.segments:
            if t_s < seg.duration_s:
                return seg.at(t_s)
            t_s -= seg.duration_s
        return self.goal

    def finished(self, t_s: float) -> bool:
        return t_s >= self.duration_s


def _segment(start: JointState, goal: JointState, speeds: np.ndarray) -> JointSegment:
    delta = np.abs(goal.as_array() - start.as_array())
    duration = float(np.max(delta / speeds)) if np.any(delta > 0) else 0.0
    return JointSegment(start, goal, duration)


def plan_move(start: JointState, goal: JointState, speeds: SpeedLimits) -> JointPath:
    """Path from ``start`` to ``goal`` at the speed limits.

    When the guide must move (base or angles) with the needle out of the guide,
    the needle is first retracted to depth 0, so the guide never moves with a
    needle in tissue; the goal depth is then reached along the new alignment.
    """
    v = speeds.as_array()
    base, angle = start.alignment_distance(goal)
    segments = []
    current = start
    if start.depth_mm > 0 and (base > 1e-9 or angle > 1e-9):
        retracted = start.with_depth(0.0)
        segments.append(_segment(current, retracted, v))
        current = retracted
    aligned = replace(goal, depth_mm=current.depth_mm)
    segments.append(_segment(current, aligned, v))
    if abs(aligned.depth_mm - goal.depth_mm) > 0:
        segments.append(_segment(aligned, goal, v))
    return JointPath(
        tuple(s for s in segments if s.duration_s > 0) or (JointSegment(start, goal, 0.0),)
    )


def plan_insertion(start: JointState, depth_mm: float, speed_mm_s: float) -> JointPath:
    """Insertion (or retraction) along the current alignment to ``depth_mm`` at ``speed_mm_s``."""
    if not (speed_mm_s > 0 and math.isfinite(speed_mm_s)):
        raise InputError(f"insertion speed must be positive, got {speed_mm_s}")
    goal = start.with_depth(depth_mm)
    duration = abs(goal.depth_mm - start.depth_mm) / float(speed_mm_s)
    return JointPath((JointSegment(start, goal, duration),))
