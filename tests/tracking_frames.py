"""Seeded synthetic needle frames for the tracking tests (no simulator, plain numpy + OpenCV).

A textured background in 12-bit scale (smooth blobs plus speckle), a needle painted
as a multiplicative dark band (exact distance to a segment or a circular arc,
anti-aliased), blurred, and the matching :class:`Kinematics`. Units: pixels unless
``_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from navapp.geometry import PlaneGeometry, normalize
from navapp.sequence import Curvature, Frame, KinematicFrame, Kinematics


def oblique_geometry(rows=256, cols=256, spacing=0.5, tilt_deg=30.0) -> PlaneGeometry:
    """A plane rotated ``tilt_deg`` about an oblique axis, centred near the origin."""
    axis = normalize([0.3, 0.8, 0.5])
    rot, _ = cv2.Rodrigues((axis * math.radians(tilt_deg)).reshape(3, 1))
    return PlaneGeometry.from_centre(
        [12.0, -30.0, 55.0],
        rot @ [1.0, 0.0, 0.0],
        rot @ [0.0, 1.0, 0.0],
        (spacing, spacing),
        rows,
        cols,
    )


def background(rng, shape, level=2000.0, contrast=0.35, speckle=0.04) -> np.ndarray:
    """Smooth anatomy-like texture around ``level`` (12-bit scale), float32."""
    blobs = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 6.0)
    blobs /= max(float(np.std(blobs)), 1e-6)
    img = level * (1.0 + contrast * np.tanh(blobs))
    img *= 1.0 + speckle * rng.normal(0, 1, shape).astype(np.float32)
    return img.astype(np.float32)


@dataclass(frozen=True)
class NeedleSpec:
    """A needle in pixel coordinates: entry (col, row), angle (rad, +col toward +row), radius."""

    entry: tuple[float, float] = (40.0, 50.0)
    angle: float = math.radians(35.0)
    radius_px: float | None = None  # None: straight; > 0 bends toward +angle (clockwise on screen)

    def point(self, s: float) -> np.ndarray:
        e = np.asarray(self.entry, dtype=np.float64)
        t = np.array([math.cos(self.angle), math.sin(self.angle)])
        if self.radius_px is None:
            return e + s * t
        n = np.array([-t[1], t[0]])
        r = self.radius_px
        return e + r * math.sin(s / r) * t + r * (1 - math.cos(s / r)) * n

    def distance(self, cols, rows, length) -> tuple[np.ndarray, np.ndarray]:
        """Exact distance (px) of pixel centres from the (infinite) centreline, and arc length."""
        e = np.asarray(self.entry, dtype=np.float64)
        t = np.array([math.cos(self.angle), math.sin(self.angle)])
        dc, dr = cols - e[0], rows - e[1]
        if self.radius_px is None:
            along = dc * t[0] + dr * t[1]
            across = -dc * t[1] + dr * t[0]
            d = np.abs(across)
            s = along
        else:
            r = self.radius_px
            n = np.array([-t[1], t[0]])
            c = e + r * n
            vc, vr = cols - c[0], rows - c[1]
            a0 = math.atan2(e[1] - c[1], e[0] - c[0])
            ang = np.angle(np.exp(1j * (np.arctan2(vr, vc) - a0)))
            s = ang * r
            d = np.abs(np.hypot(vc, vr) - r)
        return d, s


def paint_needle(img, spec: NeedleSpec, length_px, width_px=5.0, depth=0.8, blur_px=1.5):
    """Multiply ``img`` by a dark band ``width_px`` wide along ``spec`` up to ``length_px``.

    The band has flat, anti-aliased ends at arc lengths 0 and ``length_px`` (a void
    that stops at the tip), so the true tip is the end of the band's centreline.
    """
    rows, cols = np.mgrid[0 : img.shape[0], 0 : img.shape[1]].astype(np.float64)
    d, s = spec.distance(cols, rows, length_px)
    ends = np.clip(s + 0.5, 0.0, 1.0) * np.clip(length_px + 0.5 - s, 0.0, 1.0)
    cover = (np.clip(width_px / 2 + 0.5 - d, 0.0, 1.0) * ends).astype(np.float32)
    if blur_px > 0:
        cover = cv2.GaussianBlur(cover, (0, 0), blur_px)
    return (img * (1.0 - depth * cover)).astype(np.float32)


def kinematics_for(
    geometry,
    spec: NeedleSpec,
    depths_mm,
    *,
    entry_error_mm=(0.0, 0.0),
    angle_error_deg=0.0,
    radius_error=0.0,
    depth_bias_mm=0.0,
) -> Kinematics:
    """The robot's view of ``spec`` in ``geometry`` (LPS), with optional errors."""
    sp = geometry.pixel_spacing[0]
    entry = geometry.pixel_to_patient(spec.entry)[0]
    entry = entry + geometry.plane_direction_to_patient(entry_error_mm)[0]
    a = spec.angle + math.radians(angle_error_deg)
    t = normalize(geometry.plane_direction_to_patient([math.cos(a), math.sin(a)])[0])
    curvature = None
    if spec.radius_px is not None:
        n = normalize(geometry.plane_direction_to_patient([-math.sin(a), math.cos(a)])[0])
        curvature = Curvature(spec.radius_px * sp * (1 + radius_error), n)
    frames = tuple(
        KinematicFrame(i + 1, float(d + depth_bias_mm), float(i)) for i, d in enumerate(depths_mm)
    )
    return Kinematics(entry, t, 1.2, curvature, frames)


def make_sequence(
    seed=0,
    n=30,
    curved=False,
    geometry=None,
    start_px=60.0,
    step_px=2.0,
    scale=(1.0, 0.0),
    **errors,
):
    """Frames (list), kinematics, true tips (LPS, list) for a synthetic insertion."""
    rng = np.random.default_rng(seed)
    g = geometry or oblique_geometry()
    spec = NeedleSpec(radius_px=(300.0 if curved else None))
    base = background(rng, g.shape)
    frames, tips, depths = [], [], []
    for i in range(n):
        length = start_px + step_px * i
        img = paint_needle(base, spec, length)
        img = img * (1.0 + 0.02 * rng.normal(0, 1, img.shape).astype(np.float32))
        img = scale[0] * img + scale[1]
        frames.append(Frame(img.astype(np.float32), g, instance=i + 1, time_s=float(i)))
        tips.append(g.pixel_to_patient(spec.point(length))[0])
        depths.append(length * g.pixel_spacing[0])
    kin = kinematics_for(g, spec, depths, **errors)
    return frames, kin, tips, spec, g
