"""The needle's shape in one image plane: a circular arc tangent-parametrised at the entry.

navapp's tracker describes the needle in a frame's plane (millimetres, plane
coordinates ``(u, v)`` of :class:`navapp.geometry.PlaneGeometry`) relative to a
*reference*: the robot's entry point projected into the plane, ``P_k`` (2,), and the
projected insertion direction there, ``t_k`` (2,) unit. Its left normal is
``n_k = (-t_k[1], t_k[0])``.

Shape parameters (:class:`ArcShape`):

- ``e`` (mm): lateral offset of the real entry from ``P_k`` along ``n_k``;
- ``phi`` (rad): rotation of the real insertion direction from ``t_k``;
- ``kappa`` (1/mm): signed in-plane curvature (0 = straight; > 0 bends toward the
  normal ``n`` of the rotated direction).

The needle starts at ``P0 = P_k + e n_k`` with direction ``t = R(phi) t_k`` and is the
arc ``P(s) = P0 + t sin(kappa s)/kappa + n (1 - cos(kappa s))/kappa`` of arc length
``s`` >= 0. For a straight needle (``kappa = 0``) ``(e, phi)`` is the thesis' line
``(rho, theta)`` written in the reference's frame.

Why not the thesis' ``(a, b, r)`` for curved needles: for a needle radius of
hundreds of millimetres and a visible length of tens, the circle's centre and radius
move by tens of millimetres along a ridge of almost equal fit (the data see the arc's
offset, slope and bend, i.e. its low-order Taylor terms, not where a far-away centre
is), while the tip hardly moves. ``(e, phi, kappa)`` *are* those Taylor terms at the
entry (lateral offset ~ e + phi s + kappa s^2 / 2), so they are well determined
separately, a Kalman filter over them stays well conditioned, and ``kappa = 0`` is an
ordinary value instead of ``r = infinity``. ``tests/test_tracking_hough.py`` measures
both on the same noisy arcs. :meth:`ArcShape.to_model` still reports the thesis'
``(rho, theta)`` or ``(a, b, r)`` in pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navapp.geometry import PlaneGeometry
from navapp.tracking.result import NeedleModel

__all__ = ["ArcShape", "Reference", "line_normal_form"]


@dataclass(frozen=True)
class Reference:
    """The robot's entry point and insertion direction projected into a frame's plane.

    ``point`` (2,) plane mm; ``tangent`` (2,) unit, plane mm.
    """

    point: np.ndarray
    tangent: np.ndarray

    def __post_init__(self) -> None:
        # (px, py, tx, ty) as floats, for the scalar formulas (pose_plane, to_model)
        # that would otherwise index the arrays on every call
        floats = (
            float(self.point[0]),
            float(self.point[1]),
            float(self.tangent[0]),
            float(self.tangent[1]),
        )
        object.__setattr__(self, "_floats", floats)

    @property
    def normal(self) -> np.ndarray:
        """(2,) left normal of :attr:`tangent`."""
        return np.array([-self.tangent[1], self.tangent[0]])

    def to_local(self, uv: np.ndarray) -> np.ndarray:
        """Plane mm (N, 2) to reference coordinates (N, 2): along ``tangent``, along ``normal``."""
        d = np.asarray(uv, dtype=np.float64) - self.point
        tx, ty = float(self.tangent[0]), float(self.tangent[1])
        out = np.empty(d.shape)
        out[..., 0] = d[..., 0] * tx + d[..., 1] * ty
        out[..., 1] = d[..., 1] * tx - d[..., 0] * ty
        return out

    def to_plane(self, local: np.ndarray) -> np.ndarray:
        """Reference coordinates (N, 2) back to plane mm (N, 2)."""
        q = np.atleast_2d(np.asarray(local, dtype=np.float64))
        tx, ty = float(self.tangent[0]), float(self.tangent[1])
        out = np.empty(q.shape)
        out[:, 0] = self.point[0] + q[:, 0] * tx - q[:, 1] * ty
        out[:, 1] = self.point[1] + q[:, 0] * ty + q[:, 1] * tx
        return out


def _sin_over(kappa: float, s: np.ndarray) -> np.ndarray:
    """sin(kappa s) / kappa, exact at kappa = 0 (no cancellation for any other kappa)."""
    if kappa == 0.0:
        return s.astype(np.float64)
    return np.sin(kappa * s) / kappa


def _one_minus_cos_over(kappa: float, s: np.ndarray) -> np.ndarray:
    """(1 - cos(kappa s)) / kappa written as 2 sin^2(kappa s / 2) / kappa, exact at 0."""
    if kappa == 0.0:
        return np.zeros_like(s, dtype=np.float64)
    half = np.sin(0.5 * kappa * s)
    return 2.0 * half * half / kappa


@dataclass(frozen=True)
class ArcShape:
    """Needle shape in reference coordinates (see the module docstring). Units mm, rad, 1/mm."""

    e: float
    phi: float
    kappa: float = 0.0

    @property
    def vector(self) -> np.ndarray:
        return np.array([self.e, self.phi, self.kappa])

    @classmethod
    def from_vector(cls, x) -> ArcShape:
        e, phi, kappa = (x.tolist() if isinstance(x, np.ndarray) else x)[:3]
        return cls(float(e), float(phi), float(kappa))

    # ---------------------------------------------------------- in reference frame
    def start_local(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Start point, unit tangent and left normal (each (2,)) in reference coordinates."""
        p0 = np.array([0.0, self.e])
        t = np.array([np.cos(self.phi), np.sin(self.phi)])
        n = np.array([-t[1], t[0]])
        return p0, t, n

    def points_local(self, s) -> np.ndarray:
        """Points (N, 2) at arc lengths ``s`` (N,) mm, reference coordinates."""
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        c, sn = math.cos(self.phi), math.sin(self.phi)
        a = _sin_over(self.kappa, s)
        out = np.empty((len(s), 2))
        if self.kappa == 0.0:
            out[:, 0] = a * c
            out[:, 1] = self.e + a * sn
            return out
        b = _one_minus_cos_over(self.kappa, s)
        out[:, 0] = a * c - b * sn
        out[:, 1] = self.e + a * sn + b * c
        return out

    def tangents_local(self, s) -> np.ndarray:
        """Unit tangents (N, 2) at arc lengths ``s``, reference coordinates."""
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        out = np.empty((len(s), 2))
        if self.kappa == 0.0:
            out[:, 0] = math.cos(self.phi)
            out[:, 1] = math.sin(self.phi)
            return out
        ang = self.phi + self.kappa * s
        out[:, 0] = np.cos(ang)
        out[:, 1] = np.sin(ang)
        return out

    def coordinates_local(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s`` (N,) of the closest curve point and signed lateral offset (N,).

        ``q`` (N, 2) reference coordinates. Lateral offset is positive toward the
        curve's left normal. Exact for lines and circles (the closest point on the
        full circle; arc lengths are in (-pi/|kappa|, pi/|kappa|]).
        """
        q = np.asarray(q, dtype=np.float64)
        c, sn = math.cos(self.phi), math.sin(self.phi)
        k = self.kappa
        if k == 0.0:
            # one rotation of the points, then the start point's offsets
            m = q @ np.array([[c, -sn], [sn, c]])
            return m[:, 0] - self.e * sn, m[:, 1] - self.e * c
        n = (-sn, c)
        dx = q[:, 0]
        dy = q[:, 1] - self.e
        # the tiny-curvature test below reads max |along|; one point's |along| (its
        # floats: the same two products and sum as the arrays') is a lower bound, and a
        # rounded product is monotone, so a point that fails the test decides it
        decided = False
        if len(q):
            x_last, y_last = q[-1].tolist()
            decided = abs(k) * abs(x_last * c + (y_last - self.e) * sn) >= 1e-6
        if not decided:
            along = dx * c + dy * sn
            across = dy * c - dx * sn
            extent = float(np.abs(along).max()) if along.size else 0.0
            if abs(k) * extent < 1e-6:
                # second-order correction keeps tiny curvatures consistent with the arc
                return along, across - 0.5 * k * along * along
        radius = 1.0 / k
        cx, cy = -radius * n[0], -radius * n[1]  # start point relative to the centre
        rx, ry = dx - radius * n[0], dy - radius * n[1]  # q relative to the centre
        dist = np.hypot(rx, ry)
        ang = np.arctan2(cx * ry - cy * rx, cx * rx + cy * ry)
        s = ang / k
        # sign(k) (|radius| - dist): a negation is exact, so no product is needed
        lateral = abs(radius) - dist if k > 0 else dist - abs(radius)
        return s, lateral

    # --------------------------------------------------------------- in the plane
    def points_plane(self, ref: Reference, s) -> np.ndarray:
        """Points (N, 2) plane mm at arc lengths ``s``."""
        return ref.to_plane(self.points_local(s))

    def pose_plane(self, ref: Reference, s: float) -> tuple[float, float, float, float]:
        """Point (u, v) plane mm and unit tangent (du, dv) at arc length ``s`` mm.

        Scalar arithmetic for one point (the formulas of :meth:`points_plane` and
        :meth:`tangents_plane`, without their array set-up).
        """
        e, phi, k = self.e, self.phi, self.kappa
        c, sn = math.cos(phi), math.sin(phi)
        if k == 0.0:
            x, y = s * c, e + s * sn
            lx, ly = c, sn
        else:
            a = math.sin(k * s) / k
            h = math.sin(0.5 * k * s)
            b = 2.0 * h * h / k
            x, y = a * c - b * sn, e + a * sn + b * c
            lx, ly = math.cos(phi + k * s), math.sin(phi + k * s)
        px, py, tx, ty = ref._floats
        return px + x * tx - y * ty, py + x * ty + y * tx, lx * tx - ly * ty, lx * ty + ly * tx

    def lateral_jacobian(self, s: float) -> tuple[float, float, float]:
        """Derivatives of the point at arc length ``s`` (mm), across the needle (along
        the normal at ``s``), with respect to ``(e, phi, kappa)``: ``(cos(phi + kappa
        s), sin(kappa s) / kappa, (1 - cos(kappa s)) / kappa^2)``, i.e. ``(cos(phi), s,
        s^2 / 2)`` for a straight needle. Units mm/mm, mm/rad, mm^2."""
        phi, k = self.phi, self.kappa
        if k == 0.0:
            return math.cos(phi), float(s), 0.5 * s * s
        h = math.sin(0.5 * k * s)
        return math.cos(phi + k * s), math.sin(k * s) / k, 2.0 * h * h / (k * k)

    def lateral_variance(self, s: float, covariance: np.ndarray) -> float:
        """Variance (mm^2) of the point at arc length ``s`` across the needle, for a
        shape covariance whose leading (3, 3) block is that of ``(e, phi, kappa)``
        (first-order propagation with :meth:`lateral_jacobian`)."""
        j = self.lateral_jacobian(s)
        p = covariance[:3, :3].tolist()
        return float(sum(j[a] * p[a][b] * j[b] for a in range(3) for b in range(3)))

    def tangents_plane(self, ref: Reference, s) -> np.ndarray:
        """Unit tangents (N, 2) in plane mm axes at arc lengths ``s``."""
        tl = self.tangents_local(s)
        tx, ty = float(ref.tangent[0]), float(ref.tangent[1])
        out = np.empty(tl.shape)
        out[:, 0] = tl[:, 0] * tx - tl[:, 1] * ty
        out[:, 1] = tl[:, 0] * ty + tl[:, 1] * tx
        return out

    def to_model(self, ref: Reference, geometry: PlaneGeometry, kind: str) -> NeedleModel:
        """The thesis' parameters in the frame's pixels: line ``(rho, theta_deg)`` or arc ``(a, b, r)``.

        Arc radii are converted with the mean pixel spacing (MR pixels are square in
        practice; the internal model is in mm and does not need it).
        """
        if kind == "line":
            # the points at arc lengths 0 and 10 mm, in pixels (scalar arithmetic)
            c, sn = math.cos(self.phi), math.sin(self.phi)
            px, py, tx, ty = ref._floats
            sr, sc = geometry.pixel_spacing
            u0 = px - self.e * ty
            v0 = py + self.e * tx
            du = 10.0 * (c * tx - sn * ty)
            dv = 10.0 * (c * ty + sn * tx)
            p1 = (u0 / sc, v0 / sr)
            p2 = ((u0 + du) / sc, (v0 + dv) / sr)
            return NeedleModel.of_floats("line", line_normal_form(p1, p2))
        # start_local, ref.to_plane and geometry.plane_to_pixel of the centre, in
        # scalars (the same operations in the same order)
        k = self.kappa if abs(self.kappa) > 1e-9 else 1e-9
        t0, t1 = float(np.cos(self.phi)), float(np.sin(self.phi))
        cx, cy = 0.0 + (-t1) / k, self.e + t0 / k  # p0 + n / k, n = (-t1, t0)
        px, py, tx, ty = ref._floats
        u = px + cx * tx - cy * ty
        v = py + cx * ty + cy * tx
        sr, sc = geometry.pixel_spacing
        spacing = 0.5 * (sr + sc)
        params = (float(u / sc), float(v / sr), float(abs(1.0 / k) / spacing))
        return NeedleModel.of_floats("arc", params)


def line_normal_form(p1, p2) -> tuple[float, float]:
    """(rho, theta_deg) of the line through pixels ``p1``, ``p2`` (column, row).

    ``col cos(theta) + row sin(theta) = rho`` with theta in [0, 180) degrees.
    """
    x1, y1 = float(p1[0]), float(p1[1])
    theta = math.atan2(float(p2[1]) - y1, float(p2[0]) - x1) + math.pi / 2.0
    theta = theta % math.pi
    rho = x1 * math.cos(theta) + y1 * math.sin(theta)
    return float(rho), math.degrees(theta)
