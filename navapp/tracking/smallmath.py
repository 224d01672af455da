"""Small dense linear algebra in Python floats, where ``np.linalg`` costs mostly overhead.

``np.linalg.inv`` / ``np.linalg.solve`` of a 3x3 matrix spend several microseconds in
argument handling; the tracker inverts a few per frame (the arc fit's normal equations,
the Kalman innovation of a curved needle, the Hough ellipsoid's covariance). These
helpers give the same inverse up to float rounding: the matrix is first equilibrated
(``D A D`` with ``D = diag(1 / sqrt(a_ii))``, exact scalings up to rounding) so the
mixed units (mm, rad, 1/mm) do not cost precision in the cofactors, then inverted by
its adjugate. Anything unusual (a non-positive or non-finite diagonal, a zero or
non-finite determinant) goes to ``np.linalg`` as before, so degenerate inputs behave
exactly as they did.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["inverse_3x3", "inverse_3x3_floats", "solve_3x3", "solve_3x3_floats"]


def _inverse_rows(rows) -> list[list[float]] | None:
    """Inverse of the 3x3 ``rows`` (nested lists of floats) by the equilibrated
    adjugate, or None when the fast path does not apply (see the module docstring)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = rows
    if not (a00 > 0.0 and a11 > 0.0 and a22 > 0.0) or not math.isfinite(a00 + a11 + a22):
        return None
    s0, s1, s2 = 1.0 / math.sqrt(a00), 1.0 / math.sqrt(a11), 1.0 / math.sqrt(a22)
    b00, b01, b02 = a00 * s0 * s0, a01 * s0 * s1, a02 * s0 * s2
    b10, b11, b12 = a10 * s1 * s0, a11 * s1 * s1, a12 * s1 * s2
    b20, b21, b22 = a20 * s2 * s0, a21 * s2 * s1, a22 * s2 * s2
    c00 = b11 * b22 - b12 * b21
    c01 = b12 * b20 - b10 * b22
    c02 = b10 * b21 - b11 * b20
    det = b00 * c00 + b01 * c01 + b02 * c02
    if det == 0.0 or not math.isfinite(det):
        return None
    c10 = b02 * b21 - b01 * b22
    c11 = b00 * b22 - b02 * b20
    c12 = b01 * b20 - b00 * b21
    c20 = b01 * b12 - b02 * b11
    c21 = b02 * b10 - b00 * b12
    c22 = b00 * b11 - b01 * b10
    # inv(a) = D inv(D a D) D, inv(b) = C^T / det
    r = 1.0 / det
    return [
        [c00 * r * s0 * s0, c10 * r * s0 * s1, c20 * r * s0 * s2],
        [c01 * r * s1 * s0, c11 * r * s1 * s1, c21 * r * s1 * s2],
        [c02 * r * s2 * s0, c12 * r * s2 * s1, c22 * r * s2 * s2],
    ]


def _rows(a) -> list:
    return a.tolist() if isinstance(a, np.ndarray) else [[float(v) for v in r] for r in a]


def inverse_3x3(a) -> np.ndarray:
    """Inverse (3, 3) of ``a`` (3, 3) (an array or nested sequences). Raises
    ``np.linalg.LinAlgError`` when singular, like ``np.linalg.inv``."""
    inv = _inverse_rows(_rows(a))
    if inv is None:
        return np.linalg.inv(np.asarray(a, dtype=np.float64))
    return np.array(inv)


def solve_3x3(a, b) -> tuple[float, float, float]:
    """``a^-1 b`` as three floats for ``a`` (3, 3) and ``b`` (3,), through the inverse
    of :func:`inverse_3x3`. Raises ``np.linalg.LinAlgError`` when singular."""
    rows = _rows(a)
    inv = _inverse_rows(rows)
    if inv is None:
        inv = np.linalg.inv(np.asarray(rows, dtype=np.float64)).tolist()
    b0, b1, b2 = (float(v) for v in b)
    return tuple(row[0] * b0 + row[1] * b1 + row[2] * b2 for row in inv)


def inverse_3x3_floats(rows: list) -> np.ndarray:
    """:func:`inverse_3x3` of ``rows``, nested lists of Python floats (e.g. normal
    equations built in floats), read as they are: the same inverse without the
    element-by-element ``float()`` copy that an arbitrary nested sequence needs."""
    inv = _inverse_rows(rows)
    if inv is None:
        return np.linalg.inv(np.asarray(rows, dtype=np.float64))
    return np.array(inv)


def solve_3x3_floats(rows: list, b) -> tuple[float, float, float]:
    """:func:`solve_3x3` of ``rows`` (nested lists) and ``b`` (3 values), all Python
    floats, read as they are (no ``float()`` copies): the same three floats."""
    inv = _inverse_rows(rows)
    if inv is None:
        inv = np.linalg.inv(np.asarray(rows, dtype=np.float64)).tolist()
    b0, b1, b2 = b
    r0, r1, r2 = inv
    return (
        r0[0] * b0 + r0[1] * b1 + r0[2] * b2,
        r1[0] * b0 + r1[1] * b1 + r1[2] * b2,
        r2[0] * b0 + r2[1] * b1 + r2[2] * b2,
    )
