"""Needle path planning: target, entry, trajectory, target transform, Markups JSON.

Pure numpy (floor 2). All positions are LPS millimetres, as everywhere in the
engine; RAS appears only in the ``*_ras`` helpers and, optionally, in Markups
files written by 3D Slicer in RAS (read and converted on load).

- :class:`Plan` is a frozen pair (target, entry). The needle goes from the entry
  point to the target: :attr:`Plan.length_mm` is the required insertion depth and
  :attr:`Plan.direction_lps` the unit vector entry -> target.
- :meth:`Plan.target_transform_lps` is the 4x4 pose sent to the robot (``TGT_``):
  translation = target, z axis = insertion direction, x/y deterministic
  (:func:`navapp.geometry.orthonormal_frame`).
- :meth:`Plan.angles` gives the path's angles relative to the robot's insertion
  axis (from the robot-to-patient calibration).
- :func:`check_plan` lists the warnings a planner expects.
- :func:`save_plan` / :func:`load_plan` read and write 3D Slicer Markups JSON
  (``.mrk.json``, schema v1.0.3), one Fiducial node with control points labelled
  "Target" and "Entry".
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navapp.errors import InputError
from navapp.geometry import (
    lps_to_ras,
    make_rigid,
    matrix_lps_to_ras,
    orthonormal_frame,
    ras_to_lps,
)

__all__ = [
    "DEFAULT_MIN_PATH_MM",
    "DEFAULT_ROBOT_AXES_LPS",
    "DEMO_BASE_BELOW_ENTRY_MM",
    "MARKUPS_SCHEMA",
    "PathAngles",
    "Plan",
    "PlanWarning",
    "RobotVerdict",
    "check_plan",
    "demo_calibration_ras",
    "demo_plan",
    "load_plan",
    "manual_target_pose",
    "plan_from_markups",
    "plan_to_markups",
    "point_inside_volume",
    "save_plan",
]

#: The Markups schema navapp writes (3D Slicer 5.x reads it).
MARKUPS_SCHEMA = (
    "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
    "Markups/Resources/Schema/markups-schema-v1.0.3.json#"
)

#: A path shorter than this (mm) is almost certainly two clicks on the same spot.
DEFAULT_MIN_PATH_MM = 5.0

#: Robot axes in patient LPS before any calibration: columns x, y, z with the robot
#: frame aligned with RAS (x Right, y Anterior) and insertion along z = Superior, the
#: transperineal approach of the prostate robots (the scanner bore axis).
DEFAULT_ROBOT_AXES_LPS = np.diag([-1.0, -1.0, 1.0])

TARGET_LABEL = "Target"
ENTRY_LABEL = "Entry"


def _as_point(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be 3 finite numbers (mm), got {value!r}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class PathAngles:
    """Angles of the planned path relative to the robot's insertion axis, degrees.

    Attributes:
        total_deg: angle between the path direction and the insertion axis, [0, 180].
        horizontal_deg: rotation of the path about the robot's y axis, measured in the
            robot's x-z plane (positive towards +x), (-180, 180].
        vertical_deg: rotation of the path about the robot's x axis, measured in the
            robot's y-z plane (positive towards +y), (-180, 180].
    """

    total_deg: float
    horizontal_deg: float
    vertical_deg: float


@dataclass(frozen=True)
class Plan:
    """A planned needle path: from ``entry_lps`` to ``target_lps`` (LPS mm, shape (3,))."""

    target_lps: np.ndarray
    entry_lps: np.ndarray
    _vector: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "target_lps", _as_point(self.target_lps, "target"))
        object.__setattr__(self, "entry_lps", _as_point(self.entry_lps, "entry"))
        vector = self.target_lps - self.entry_lps
        vector.setflags(write=False)
        object.__setattr__(self, "_vector", vector)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Plan):
            return NotImplemented
        return bool(
            np.array_equal(self.target_lps, other.target_lps)
            and np.array_equal(self.entry_lps, other.entry_lps)
        )

    def __hash__(self) -> int:
        return hash((tuple(self.target_lps.tolist()), tuple(self.entry_lps.tolist())))

    @classmethod
    def from_ras(cls, target_ras, entry_ras) -> Plan:
        """Build from RAS points (what a user reads in the views)."""
        return cls(
            ras_to_lps(_as_point(target_ras, "target")), ras_to_lps(_as_point(entry_ras, "entry"))
        )

    # ------------------------------------------------------------ properties
    @property
    def target_ras(self) -> np.ndarray:
        """(3,) target in RAS mm."""
        return lps_to_ras(self.target_lps)

    @property
    def entry_ras(self) -> np.ndarray:
        """(3,) entry point in RAS mm."""
        return lps_to_ras(self.entry_lps)

    @property
    def length_mm(self) -> float:
        """Required insertion depth: distance from entry to target, mm."""
        return float(np.linalg.norm(self._vector))

    @property
    def is_degenerate(self) -> bool:
        """True when entry and target coincide (no direction defined)."""
        return self.length_mm < 1e-9

    @property
    def direction_lps(self) -> np.ndarray:
        """(3,) unit vector from entry to target (LPS); raises InputError when degenerate."""
        if self.is_degenerate:
            raise InputError("entry and target coincide: the path has no direction")
        return self._vector / self.length_mm

    def point_at_depth(self, depth_mm: float) -> np.ndarray:
        """(3,) LPS point at ``depth_mm`` along the path from the entry point."""
        return self.entry_lps + float(depth_mm) * self.direction_lps

    def target_transform_lps(self) -> np.ndarray:
        """4x4 target pose in LPS: translation = target, z axis = entry -> target.

        The x and y axes are the deterministic frame of
        :func:`navapp.geometry.orthonormal_frame` (x from the coordinate axis least
        aligned with z), so the same plan always gives the same matrix.
        """
        return make_rigid(orthonormal_frame(self.direction_lps), self.target_lps)

    def target_transform_ras(self) -> np.ndarray:
        """The same pose in RAS (what the ``TGT_`` TRANSFORM carries on the wire)."""
        return matrix_lps_to_ras(self.target_transform_lps())

    def angles(self, robot_axes_lps=None) -> PathAngles:
        """Angles of the path relative to the robot's insertion axis.

        Args:
            robot_axes_lps: 3x3 (or a 4x4 robot-to-patient calibration, LPS) whose
                columns are the robot's x, y and insertion (z) axes in patient LPS.
                Default :data:`DEFAULT_ROBOT_AXES_LPS`.
        """
        axes = (
            DEFAULT_ROBOT_AXES_LPS if robot_axes_lps is None else np.asarray(robot_axes_lps, float)
        )
        if axes.shape == (4, 4):
            axes = axes[:3, :3]
        if axes.shape != (3, 3) or not np.all(np.isfinite(axes)):
            raise InputError(f"robot axes must be a 3x3 or 4x4 matrix, got shape {axes.shape}")
        d = self.direction_lps
        x = float(d @ axes[:, 0])
        y = float(d @ axes[:, 1])
        z = float(d @ axes[:, 2]) / max(float(np.linalg.norm(axes[:, 2])), 1e-12)
        return PathAngles(
            total_deg=math.degrees(math.acos(max(-1.0, min(1.0, z)))),
            horizontal_deg=math.degrees(math.atan2(x, z)),
            vertical_deg=math.degrees(math.atan2(y, z)),
        )


def manual_target_pose(target_lps, plan: Plan | None = None, robot_axes_lps=None) -> np.ndarray:
    """4x4 LPS pose for a manually typed target: translation = ``target_lps`` (3,) mm.

    Oriented like the plan's target transform (:meth:`Plan.target_transform_lps`) when
    ``plan`` has a direction; otherwise its z axis is the robot's insertion axis, the
    third column of ``robot_axes_lps`` (3x3, or a 4x4 robot-to-patient calibration in
    LPS; default :data:`DEFAULT_ROBOT_AXES_LPS`), with the deterministic x and y of
    :func:`navapp.geometry.orthonormal_frame`.
    """
    target = _as_point(target_lps, "manual target")
    if plan is not None and not plan.is_degenerate:
        rotation = plan.target_transform_lps()[:3, :3]
    else:
        axes = DEFAULT_ROBOT_AXES_LPS if robot_axes_lps is None else np.asarray(robot_axes_lps)
        if axes.shape not in ((3, 3), (4, 4)):
            raise InputError(f"robot axes must be a 3x3 or 4x4 matrix, got shape {axes.shape}")
        rotation = orthonormal_frame(axes[:3, 2])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = target
    return pose


# ------------------------------------------------------------------ demo
#: Distance (mm) from the demo robot's base plane up to the entry point along S: the
#: guide (20 mm long) then ends about 5 mm before the skin.
DEMO_BASE_BELOW_ENTRY_MM = 25.0


def demo_plan(inclusion_centre_lps, bounds_lps) -> Plan:
    """The demo's sample plan (LPS mm) for the demo phantom.

    The target lies in the peripheral zone of the phantom's prostate-like inclusion
    centred at ``inclusion_centre_lps`` (3,): 10 mm to the patient's right, 6 mm
    posterior, 4 mm superior of its centre; the entry 45 mm inferior and 6 mm further
    right (a transperineal path, a few degrees off the robot's insertion axis). Both are
    clipped into the axis-aligned box of ``bounds_lps`` (N, 3) LPS points, e.g. a
    volume's ``bounds_lps`` corners.
    """
    centre = _as_point(inclusion_centre_lps, "inclusion centre")
    bounds = np.asarray(bounds_lps, dtype=np.float64)
    if bounds.ndim != 2 or bounds.shape[1] != 3 or len(bounds) == 0:
        raise InputError(f"volume bounds must be (N, 3) LPS points, got shape {bounds.shape}")
    target = centre + np.array([-10.0, 6.0, 4.0])  # LPS: -x = right, +y = posterior
    entry = target + np.array([-6.0, 0.0, -45.0])  # -z = inferior
    low, high = bounds.min(axis=0), bounds.max(axis=0)
    return Plan(target_lps=np.clip(target, low, high), entry_lps=np.clip(entry, low, high))


def demo_calibration_ras(
    plan: Plan | None, base_below_entry_mm: float = DEMO_BASE_BELOW_ENTRY_MM
) -> np.ndarray:
    """The robot-to-scanner registration the demo sends (RAS 4x4).

    What a Z-frame registration would report for a robot mounted at the perineum:
    robot axes aligned with R, A, S (insertion along S), its origin below the target
    with its base plane ``base_below_entry_mm`` inferior to the entry point, so the
    sample target lies inside its workspace. The identity without a plan.
    """
    m = np.eye(4)
    if plan is not None:
        origin = plan.target_ras.copy()
        origin[2] = plan.entry_ras[2] - float(base_below_entry_mm)
        m[:3, 3] = origin
    return m


# ------------------------------------------------------------------ warnings
@dataclass(frozen=True)
class RobotVerdict:
    """The robot's answer to a target (``TGT_``): reachable or refused, and why.

    Attributes:
        reachable: True when the robot answered STATUS ``TARGET`` code 1.
        reason: the refusal reason (status message or code), empty when reachable.
        reachable_pose_lps: 4x4 LPS pose the robot can reach (``REACHABLE_TARGET``), or None.
    """

    reachable: bool
    reason: str = ""
    reachable_pose_lps: np.ndarray | None = None


@dataclass(frozen=True)
class PlanWarning:
    """Something a planner should look at before sending the plan.

    Attributes:
        code: ``"too_close"``, ``"outside_volume"`` or ``"unreachable"``.
        message: a sentence for the user.
    """

    code: str
    message: str


def point_inside_volume(point_lps, ijk_to_lps, shape_ijk, margin_voxels: float = 0.0) -> bool:
    """True when an LPS point lies inside a voxel grid.

    Args:
        point_lps: (3,) LPS mm.
        ijk_to_lps: 4x4 affine from voxel index (i, j, k) to LPS mm.
        shape_ijk: number of voxels along i, j, k.
        margin_voxels: voxels of tolerance outside the outermost voxel centres
            (0.5 = the grid's outer faces).
    """
    ijk = np.linalg.solve(
        np.asarray(ijk_to_lps, float), np.append(_as_point(point_lps, "point"), 1.0)
    )
    n = np.asarray(shape_ijk, dtype=np.float64).reshape(-1)
    if n.shape != (3,):
        raise InputError(f"volume shape must have 3 values (i, j, k), got {shape_ijk!r}")
    return bool(np.all(ijk[:3] >= -margin_voxels) and np.all(ijk[:3] <= n - 1 + margin_voxels))


def check_plan(
    plan: Plan,
    *,
    ijk_to_lps=None,
    shape_ijk: Sequence[int] | None = None,
    verdict: RobotVerdict | None = None,
    min_path_mm: float = DEFAULT_MIN_PATH_MM,
    samples: int = 32,
) -> tuple[PlanWarning, ...]:
    """Warnings for a plan, in a fixed order (too close, outside the volume, unreachable).

    Args:
        plan: the plan.
        ijk_to_lps, shape_ijk: the loaded volume's grid (both or neither); the path
            is sampled at ``samples`` points from entry to target and must stay inside
            the grid's outer faces.
        verdict: the robot's last answer for this plan, if any.
        min_path_mm: shorter paths are reported as "too close".
    """
    warnings: list[PlanWarning] = []
    if plan.length_mm < min_path_mm:
        warnings.append(
            PlanWarning(
                "too_close",
                f"entry and target are {plan.length_mm:.1f} mm apart "
                f"(less than {min_path_mm:g} mm): the path direction is unreliable",
            )
        )
    if (ijk_to_lps is None) != (shape_ijk is None):
        raise InputError("check_plan needs both ijk_to_lps and shape_ijk, or neither")
    if ijk_to_lps is not None:
        t = np.linspace(0.0, 1.0, max(2, int(samples)))
        points = plan.entry_lps[None, :] + t[:, None] * (plan.target_lps - plan.entry_lps)[None, :]
        outside = [p for p in points if not point_inside_volume(p, ijk_to_lps, shape_ijk, 0.5)]
        if outside:
            which = []
            if not point_inside_volume(plan.target_lps, ijk_to_lps, shape_ijk, 0.5):
                which.append("the target")
            if not point_inside_volume(plan.entry_lps, ijk_to_lps, shape_ijk, 0.5):
                which.append("the entry point")
            what = " and ".join(which) if which else "part of the path"
            warnings.append(PlanWarning("outside_volume", f"{what} lies outside the loaded volume"))
    if verdict is not None and not verdict.reachable:
        reason = f": {verdict.reason}" if verdict.reason else ""
        warnings.append(PlanWarning("unreachable", f"the robot cannot reach the target{reason}"))
    return tuple(warnings)


# ------------------------------------------------------------ Markups JSON
_LPS_IDENTITY_ORIENTATION = [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0]


def _control_point(index: int, label: str, position_lps: np.ndarray) -> dict:
    return {
        "id": str(index),
        "label": label,
        "description": "",
        "associatedNodeID": "",
        "position": [float(v) for v in position_lps],
        "orientation": list(_LPS_IDENTITY_ORIENTATION),
        "selected": True,
        "locked": False,
        "visibility": True,
        "positionStatus": "defined",
    }


def plan_to_markups(plan: Plan) -> dict:
    """The plan as a 3D Slicer Markups document (a dict ready for ``json.dump``), LPS."""
    return {
        "@schema": MARKUPS_SCHEMA,
        "markups": [
            {
                "type": "Fiducial",
                "name": "Plan",
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "locked": False,
                "fixedNumberOfControlPoints": False,
                "labelFormat": "%N-%d",
                "lastUsedControlPointNumber": 2,
                "controlPoints": [
                    _control_point(1, TARGET_LABEL, plan.target_lps),
                    _control_point(2, ENTRY_LABEL, plan.entry_lps),
                ],
                "measurements": [],
                "display": {
                    "visibility": True,
                    "opacity": 1.0,
                    "color": [1.0, 0.5, 0.0],
                    "selectedColor": [1.0, 0.5, 0.0],
                    "propertiesLabelVisibility": False,
                    "pointLabelsVisibility": True,
                    "textScale": 3.0,
                    "glyphType": "Sphere3D",
                    "glyphScale": 3.0,
                },
            }
        ],
    }


def _field(mapping, key: str, where: str, source: str):
    if not isinstance(mapping, dict):
        raise InputError(f"{source}: {where} must be a JSON object")
    if key not in mapping:
        raise InputError(
            f"{source}: missing field {where}.{key}" if where else f"{source}: missing field {key}"
        )
    return mapping[key]


def plan_from_markups(document, source: str = "markups") -> Plan:
    """Read a plan from a Markups document (dict).

    The first markup node holding control points labelled "Target" and "Entry"
    (case-insensitive) is used. ``coordinateSystem`` may be "LPS" or "RAS" (Slicer
    writes either; RAS points are converted). Raises :class:`InputError` naming the
    field when the document is malformed.
    """
    if not isinstance(document, dict):
        raise InputError(f"{source}: a Markups file must hold a JSON object")
    schema = _field(document, "@schema", "", source)
    if not isinstance(schema, str) or "markups-schema" not in schema:
        raise InputError(f"{source}: field @schema is not a 3D Slicer Markups schema: {schema!r}")
    markups = _field(document, "markups", "", source)
    if not isinstance(markups, list) or not markups:
        raise InputError(f"{source}: field markups must be a non-empty list")
    for n, node in enumerate(markups):
        where = f"markups[{n}]"
        points = _field(node, "controlPoints", where, source)
        if not isinstance(points, list):
            raise InputError(f"{source}: field {where}.controlPoints must be a list")
        system = node.get("coordinateSystem", "LPS")
        if system not in ("LPS", "RAS"):
            raise InputError(
                f"{source}: field {where}.coordinateSystem must be LPS or RAS, got {system!r}"
            )
        found: dict[str, np.ndarray] = {}
        for m, point in enumerate(points):
            pwhere = f"{where}.controlPoints[{m}]"
            label = _field(point, "label", pwhere, source)
            if not isinstance(label, str):
                raise InputError(f"{source}: field {pwhere}.label must be a string")
            key = label.strip().lower()
            if key not in (TARGET_LABEL.lower(), ENTRY_LABEL.lower()):
                continue
            status = point.get("positionStatus", "defined")
            if status != "defined":
                raise InputError(
                    f"{source}: field {pwhere}.positionStatus is {status!r}: the {label} point is not placed"
                )
            position = _field(point, "position", pwhere, source)
            try:
                value = _as_point(position, f"{pwhere}.position")
            except (InputError, TypeError, ValueError) as exc:
                raise InputError(
                    f"{source}: field {pwhere}.position must be 3 finite numbers, got {position!r}"
                ) from exc
            if key in found:
                raise InputError(f"{source}: {where} has two control points labelled {label!r}")
            found[key] = ras_to_lps(value) if system == "RAS" else value
        if found:
            missing = [name for name in (TARGET_LABEL, ENTRY_LABEL) if name.lower() not in found]
            if missing:
                raise InputError(
                    f"{source}: {where}.controlPoints has no point labelled {missing[0]!r}"
                )
            return Plan(found[TARGET_LABEL.lower()], found[ENTRY_LABEL.lower()])
    raise InputError(
        f"{source}: no markups node has control points labelled {TARGET_LABEL!r} and {ENTRY_LABEL!r}"
    )


def save_plan(path, plan: Plan) -> Path:
    """Write the plan as Markups JSON (``.mrk.json``); returns the path written."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(plan_to_markups(plan), indent=4) + "\n", encoding="utf-8")
    tmp.replace(out)
    return out


def load_plan(path) -> Plan:
    """Read a plan from a Markups JSON file; InputError names the file and the field."""
    src = Path(path)
    try:
        text = src.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{src}: cannot read plan file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{src}: not a text (JSON) file") from exc
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{src}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
    return plan_from_markups(document, str(src))
