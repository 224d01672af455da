"""Order statistics without ``np.percentile``'s per-call overhead.

The tracker takes a dozen percentiles and medians of small arrays (a few hundred to a
few thousand samples) per frame; ``np.percentile`` / ``np.median`` spend most of their
time in argument handling there. These helpers do one ``np.partition`` and the same
linear interpolation as numpy's default ``method="linear"`` (equal results up to
float rounding; the tests compare them).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "median_rows",
    "median_sorted",
    "percentile",
    "percentile_columns",
    "percentile_list",
    "percentiles",
]

#: rows of at most this many columns are sorted instead of partitioned (same result)
_SORT_BELOW = 16
#: percentile_columns of at most this many rows sorts the columns (same result)
_SORT_COLUMNS_BELOW = 256
#: percentiles of at most this many values sort a Python list (faster than numpy's
#: sort only below ~16 values, measured)
_PYTHON_SORT_BELOW = 16
#: percentiles of at most this many values sort them: numpy's (SIMD) sort is faster
#: than a multi-kth np.partition at every size measured here (3k..50k values: 4-8x)
_SORT_PERCENTILES_BELOW = 1 << 20


def _sorted_copy(a: np.ndarray, values) -> np.ndarray:
    """``a`` (1-D, from ``np.asarray(values).ravel()``) sorted, ``values`` untouched:
    sorted in place when the ravel already made a copy of its own (a strided view)."""
    if a.base is not None or a is values:
        a = a.copy()
    a.sort()  # np.sort without its wrapper
    return a


def _lerp(x0, x1, t: float):
    """numpy's linear interpolation between the order statistics ``x0`` and ``x1``
    (floats or arrays) at the fraction ``t`` (monotone in ``t``)."""
    d = x1 - x0
    return x1 - d * (1.0 - t) if t >= 0.5 else x0 + d * t


def percentile(values: np.ndarray, q: float) -> float:
    """:func:`percentiles` of one ``q`` as a float (no (1,) array around it)."""
    return percentile_list(values, (q,))[0]


def percentiles(values: np.ndarray, qs) -> np.ndarray:
    """Percentiles ``qs`` (K,) in [0, 100] of all of ``values`` (any shape, finite), float64 (K,).

    Same definition as ``np.percentile(values, qs)`` (linear interpolation between
    the closest ranks). ``values`` must not be empty.
    """
    return np.array(percentile_list(values, qs))


def percentile_list(values: np.ndarray, qs) -> list[float]:
    """:func:`percentiles` as a list of floats (no array around them)."""
    a = np.asarray(values).ravel()
    n = a.size
    if n == 0:
        raise ValueError("percentiles of an empty array")
    last = n - 1
    if n <= _PYTHON_SORT_BELOW:
        # a Python sort beats numpy's call overhead on a dozen values
        part = sorted(a.tolist())
    elif n <= _SORT_PERCENTILES_BELOW:
        part = _sorted_copy(a, values)
    else:
        kth = set()
        for q in qs:
            lo = min(int(float(q) * last / 100.0), last)
            kth.update((lo, min(lo + 1, last)))
        part = np.partition(a, sorted(kth))
    out = []
    for q in qs:
        pos = float(q) * last / 100.0
        lo = min(int(pos), last)
        t = pos - lo
        x0 = float(part[lo])
        if t == 0.0:
            out.append(x0)
        elif t >= 0.5:
            # _lerp's two branches in line (the same operations, no call)
            x1 = float(part[min(lo + 1, last)])
            out.append(x1 - (x1 - x0) * (1.0 - t))
        else:
            out.append(x0 + (float(part[min(lo + 1, last)]) - x0) * t)
    return out


def median_rows(
    values: np.ndarray, *, finite: bool = False, overwrite_input: bool = False
) -> np.ndarray:
    """Median (R,) of every row of ``values`` (R, K), float64; NaN for rows holding a NaN.

    Same as ``np.median(values, axis=1)``. ``finite=True``: the caller guarantees no
    NaN (the check is skipped). ``overwrite_input=True``: ``values`` (an array) is the
    caller's scratch, reordered within its rows instead of copied (as in ``np.median``).
    """
    a = np.asarray(values)
    r, k = a.shape
    if k == 0:
        return np.full(r, np.nan)
    mid = k // 2
    part = a if overwrite_input else a.copy()
    sorted_rows = k <= _SORT_BELOW
    if sorted_rows:
        # a full sort of a few columns beats np.partition's selection set-up
        part.sort(axis=1)
    else:
        part.partition([mid - 1, mid] if k % 2 == 0 else [mid], axis=1)
    if k % 2:
        out = part[:, mid].astype(np.float64)
    elif a.dtype == np.float64:
        # 0.5 * (x + y) without the float64 copy of x (the same products)
        out = part[:, mid - 1] + part[:, mid]
        out *= 0.5
    else:
        out = 0.5 * (part[:, mid - 1].astype(np.float64) + part[:, mid])
    if a.dtype.kind == "f" and not finite:
        # a sorted row holds its NaN last (numpy sorts NaN to the end): one column read
        # instead of a reduction along the short axis (one short loop per row)
        bad = np.isnan(part[:, -1]) if sorted_rows else np.isnan(a).any(axis=1)
        if bad.any():
            out[bad] = np.nan
    return out


def percentile_columns(
    values: np.ndarray, q: float, *, overwrite_input: bool = False
) -> np.ndarray:
    """The ``q``-th percentile (C,) of every column of ``values`` (R, C) (finite), float64.

    Same as ``np.percentile(values, q, axis=0)``. ``overwrite_input=True``: ``values``
    (an array, e.g. the transpose of the caller's scratch, whose columns are then
    contiguous) is reordered within its columns instead of copied.
    """
    a = np.asarray(values)
    n = a.shape[0]
    pos = float(q) * (n - 1) / 100.0
    lo = math.floor(pos)  # np.floor's value, as an int, without a numpy call
    hi = min(lo + 1, n - 1)
    part = a if overwrite_input else a.copy()
    if n <= _SORT_COLUMNS_BELOW:
        # a sort of a few hundred rows beats np.partition's selection set-up
        part.sort(axis=0)
    else:
        part.partition(sorted({lo, hi}), axis=0)
    x0, x1 = part[lo], part[hi]
    if part.dtype != np.float64:
        x0, x1 = x0.astype(np.float64), x1.astype(np.float64)
    # the interpolation's branch is chosen once for all columns (its results are new
    # arrays: float64 rows are read in place, not copied first)
    return _lerp(x0, x1, pos - lo)


def median_sorted(values: np.ndarray) -> float:
    """``percentile(values, 50.0)`` of ``values`` (N,) (N >= 1) already sorted ascending,
    read in place: the same order statistics and interpolation (``50 (N - 1) / 100`` is
    exactly ``(N - 1) / 2``, so the fraction is 0 or 1/2) without the sorted copy."""
    last = len(values) - 1
    lo = last // 2
    x0 = float(values[lo])
    if last % 2 == 0:
        return x0
    return _lerp(x0, float(values[lo + 1]), 0.5)
