"""Kinematic prior: the robot's 3D needle projected into a frame's plane (thesis section 3.1).

The robot knows an entry point, an insertion direction, optionally a radius of
curvature with a bend direction, and the insertion depth (arc length). This module
builds that 3D needle in LPS mm, projects it into a :class:`PlaneGeometry`, and
summarises the projection as

- a :class:`~navapp.tracking.curve.Reference` (projected entry and direction, plane mm),
- the in-plane curvature of the projection (exact for a needle lying in the plane; a
  least-squares fit for oblique planes, where a 3D circle projects to an ellipse),
- the mapping from the robot's 3D depth to in-plane arc length (foreshortening) and
  the needle's distance off the plane, used to put the tip back into 3D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navapp.geometry import PlaneGeometry, normalize
from navapp.sequence import Kinematics
from navapp.tracking.curve import ArcShape, Reference

__all__ = [
    "PlanePrior",
    "expected_model",
    "needle_points_lps",
    "needle_tangents_lps",
    "project_kinematics",
]

#: A needle whose projected direction is shorter than this (cosine of its angle to the
#: plane) is considered to be crossing the plane, not lying in it.
MIN_IN_PLANE_FRACTION = 0.3


def needle_points_lps(kinematics: Kinematics, depths) -> np.ndarray:
    """Points (N, 3) LPS mm of the robot's needle at arc lengths ``depths`` (N,) mm."""
    s = np.asarray(depths, dtype=np.float64).reshape(-1)
    e = np.asarray(kinematics.entry_point, dtype=np.float64)
    d = normalize(kinematics.direction)
    if kinematics.curvature is None:
        return e + s[:, None] * d
    radius = float(kinematics.curvature.radius_mm)
    bend = normalize(kinematics.curvature.bend_direction)
    along = radius * np.sin(s / radius)
    across = radius * (1.0 - np.cos(s / radius))
    return e + along[:, None] * d + across[:, None] * bend


def needle_tangents_lps(kinematics: Kinematics, depths) -> np.ndarray:
    """Unit tangents (N, 3) LPS of the robot's needle at arc lengths ``depths`` (N,) mm."""
    s = np.asarray(depths, dtype=np.float64).reshape(-1)
    d = normalize(kinematics.direction)
    if kinematics.curvature is None:
        return np.repeat(d[None, :], len(s), axis=0)
    radius = float(kinematics.curvature.radius_mm)
    bend = normalize(kinematics.curvature.bend_direction)
    return np.cos(s / radius)[:, None] * d + np.sin(s / radius)[:, None] * bend


@dataclass(frozen=True)
class PlanePrior:
    """The robot's needle as seen in one plane.

    Attributes:
        geometry: the frame's plane.
        reference: projected entry point and unit projected direction (plane mm).
        kappa: signed in-plane curvature of the projection (1/mm) in the reference's
            convention (0 for a straight needle).
        curved: True when the kinematics describe a curved needle.
        in_plane_fraction: |projected direction| / |direction| at the entry (1 = in plane).
        depth_table: (M,) robot depths (mm) at which ``arc_table`` and ``offplane_table``
            are sampled.
        arc_table: (M,) in-plane arc length (mm) of the projection up to each depth.
        offplane_table: (M,) signed distance of the robot's needle from the plane (mm).
    """

    geometry: PlaneGeometry
    reference: Reference
    kappa: float
    curved: bool
    in_plane_fraction: float
    depth_table: np.ndarray
    arc_table: np.ndarray
    offplane_table: np.ndarray

    @property
    def visible_in_plane(self) -> bool:
        """False when the robot's needle crosses the plane rather than lying in it."""
        return self.in_plane_fraction >= MIN_IN_PLANE_FRACTION

    @property
    def shape(self) -> ArcShape:
        """The kinematic shape in this plane (``e = phi = 0`` by construction)."""
        return ArcShape(0.0, 0.0, self.kappa)

    def arc_length(self, depth_mm: float) -> float:
        """In-plane arc length (mm) of the projected needle at robot depth ``depth_mm``."""
        return float(_interp(depth_mm, self.depth_table, self.arc_table))

    def offplane(self, depth_mm: float) -> float:
        """Signed distance (mm) of the robot's needle from the plane at depth ``depth_mm``."""
        return float(_interp(depth_mm, self.depth_table, self.offplane_table))

    def max_offplane(self, depth_mm: float) -> float:
        """Largest distance (mm) from the plane of the robot's needle between its entry and
        robot depth ``depth_mm``: the table's samples up to that depth and the depth itself."""
        inside = self.offplane_table[: int(self.depth_table.searchsorted(depth_mm, "right"))]
        here = abs(self.offplane(depth_mm))
        return max(here, float(np.abs(inside).max())) if len(inside) else here

    def depth_for_arc(self, arc_mm: float) -> float:
        """Robot depth (mm) whose projection has in-plane arc length ``arc_mm``."""
        return float(_interp(arc_mm, self.arc_table, self.depth_table))

    def tip_uv(self, depth_mm: float) -> np.ndarray:
        """(2,) plane mm: the kinematic tip according to the in-plane summary."""
        return self.shape.points_plane(self.reference, [self.arc_length(depth_mm)])[0]


def _interp(x: float, xs: np.ndarray, ys: np.ndarray) -> float:
    """Linear interpolation with linear extrapolation beyond both ends."""
    if x <= xs[0]:
        slope = (ys[1] - ys[0]) / (xs[1] - xs[0])
        return ys[0] + (x - xs[0]) * slope
    if x >= xs[-1]:
        slope = (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
        return ys[-1] + (x - xs[-1]) * slope
    return float(np.interp(x, xs, ys))


def project_kinematics(
    kinematics: Kinematics,
    geometry: PlaneGeometry,
    max_depth_mm: float | None = None,
    samples: int = 65,
) -> PlanePrior:
    """Project the robot's needle (arc lengths 0 .. ``max_depth_mm``) into ``geometry``'s plane.

    ``max_depth_mm`` defaults to the deepest frame of the kinematics (at least 10 mm);
    it sets the arc over which an oblique projection's curvature is fitted.
    """
    if max_depth_mm is None:
        depths = [f.insertion_depth_mm for f in kinematics.frames]
        max_depth_mm = max(depths) if depths else 0.0
    max_depth_mm = max(float(max_depth_mm), 10.0)
    s = np.linspace(0.0, max_depth_mm, samples)
    pts = needle_points_lps(kinematics, s)
    uv, w = geometry.patient_to_plane(pts)
    dir_uv, _ = geometry.direction_to_plane(normalize(kinematics.direction))
    frac = float(np.linalg.norm(dir_uv[0]))
    if frac < 1e-6:
        tangent = np.array([1.0, 0.0])
    else:
        tangent = dir_uv[0] / frac
    reference = Reference(uv[0].copy(), tangent)
    seg = np.hypot(*np.diff(uv, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    kappa = 0.0
    if kinematics.curvature is not None:
        kappa = _fit_curvature(reference.to_local(uv))
    return PlanePrior(geometry, reference, kappa, kinematics.curvature is not None, frac, s, arc, w)


def _fit_curvature(local: np.ndarray) -> float:
    """Algebraic least-squares curvature of points (N, 2) on a curve through (0, 0) tangent to x.

    A circle through the origin tangent to the x axis satisfies
    ``kappa (x^2 + y^2) / 2 - y = 0``; the least-squares ``kappa`` is closed-form.
    """
    r2h = 0.5 * np.sum(local * local, axis=1)
    den = float(np.sum(r2h * r2h))
    if den < 1e-12:
        return 0.0
    return float(np.sum(r2h * local[:, 1]) / den)


def expected_model(prior: PlanePrior, depth_mm: float):
    """The kinematic needle in the plane's pixels as the thesis' NeedleModel and the tip pixel.

    Returns ``(NeedleModel, tip_pixel (2,))``: a line ``(rho, theta_deg)`` for a straight
    needle, an arc ``(a, b, r)`` for a curved one.
    """
    kind = "arc" if prior.curved else "line"
    model = prior.shape.to_model(prior.reference, prior.geometry, kind)
    tip_px = prior.geometry.plane_to_pixel(prior.tip_uv(depth_mm))[0]
    return model, tip_px
