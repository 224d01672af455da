"""Pure geometry for scene actors (numpy only): needle curves, boxes, cylinders.

All points are RAS mm unless a docstring says otherwise.
"""

from __future__ import annotations

import numpy as np

from navapp.geometry import GeometryError, normalize

__all__ = ["needle_curve"]


def needle_curve(
    entry,
    direction,
    length_mm: float,
    radius_mm: float | None = None,
    bend_direction=None,
    samples: int = 64,
) -> np.ndarray:
    """Points (samples, 3) along a needle from ``entry`` to its tip (the last point).

    Straight when ``radius_mm`` is None or infinite; otherwise a circular arc of
    that radius, leaving ``entry`` along ``direction`` and curving towards
    ``bend_direction`` (its component orthogonal to ``direction``); the arc length
    is ``length_mm``.
    """
    p0 = np.asarray(entry, dtype=np.float64).reshape(3)
    d = normalize(direction, "needle direction")
    length = float(length_mm)
    if not np.isfinite(length) or length < 0:
        raise GeometryError(f"needle length must be >= 0 mm, got {length_mm!r}")
    samples = max(2, int(samples))
    s = np.linspace(0.0, length, samples)
    if radius_mm is None or not np.isfinite(radius_mm):
        return p0 + s[:, np.newaxis] * d
    radius = float(radius_mm)
    if radius <= 0:
        raise GeometryError(f"needle bending radius must be > 0 mm, got {radius_mm!r}")
    if bend_direction is None:
        raise GeometryError("a curved needle needs a bend direction")
    b = np.asarray(bend_direction, dtype=np.float64).reshape(3)
    n = normalize(b - np.dot(b, d) * d, "needle bend direction (orthogonal to the needle)")
    theta = s / radius
    return (
        p0
        + radius * np.sin(theta)[:, np.newaxis] * d
        + radius * (1.0 - np.cos(theta))[:, np.newaxis] * n
    )
