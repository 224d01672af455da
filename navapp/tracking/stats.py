"""Order statistics without ``np.percentile``'s per-call overhead.

The tracker takes a dozen percentiles and medians of small arrays (a few hundred to a
few thousand samples) per frame; ``np.percentile`` / ``np.median`` spend most of their
time in argument handling there. These helpers do one ``np.partition`` and the same
linear interpolation as numpy's default ``method="linear"`` (equal results up to
float rounding; the tests compare them).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "median_rows",
    "percentile",
    "percentile_columns",
    "percentile_list",
    "percentile_rows_inplace",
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


def percentile(values: np.ndarray, q: float) -> float:
    """:func:`percentiles` of one ``q`` as a float (no (1,) array around it)."""
    a = np.asarray(values).ravel()
    n = a.size
    if n == 0 or n > _SORT_PERCENTILES_BELOW:
        return float(percentiles(a, (q,))[0])
    last = n - 1
    if n <= _PYTHON_SORT_BELOW:
        part = sorted(a.tolist())
    else:
        part = _sorted_copy(a, values)
    pos = float(q) * last / 100.0
    lo = min(int(pos), last)
    t = pos - lo
    x0 = float(part[lo])
    if t == 0.0:
        return x0
    x1 = float(part[min(lo + 1, last)])
    d = x1 - x0
    return x1 - d * (1.0 - t) if t >= 0.5 else x0 + d * t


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
            continue
        x1 = float(part[min(lo + 1, last)])
        d = x1 - x0
        out.append(x1 - d * (1.0 - t) if t >= 0.5 else x0 + d * t)
    return out


def median_rows(values: np.ndarray, *, finite: bool = False) -> np.ndarray:
    """Median (R,) of every row of ``values`` (R, K), float64; NaN for rows holding a NaN.

    Same as ``np.median(values, axis=1)``. ``finite=True``: the caller guarantees no
    NaN (the check is skipped).
    """
    a = np.asarray(values)
    r, k = a.shape
    if k == 0:
        return np.full(r, np.nan)
    mid = k // 2
    if k <= _SORT_BELOW:
        # a full sort of a few columns beats np.partition's selection set-up
        part = a.copy()
        part.sort(axis=1)
    else:
        part = np.partition(a, [mid - 1, mid] if k % 2 == 0 else [mid], axis=1)
    if k % 2:
        out = part[:, mid].astype(np.float64)
    else:
        out = 0.5 * (part[:, mid - 1].astype(np.float64) + part[:, mid])
    if a.dtype.kind == "f" and not finite:
        bad = np.isnan(a).any(axis=1)
        if bad.any():
            out[bad] = np.nan
    return out


def percentile_columns(values: np.ndarray, q: float) -> np.ndarray:
    """The ``q``-th percentile (C,) of every column of ``values`` (R, C) (finite), float64.

    Same as ``np.percentile(values, q, axis=0)``.
    """
    a = np.asarray(values)
    n = a.shape[0]
    pos = float(q) * (n - 1) / 100.0
    lo = int(np.floor(pos))
    hi = min(lo + 1, n - 1)
    if n <= _SORT_COLUMNS_BELOW:
        # a sort of a few hundred rows beats np.partition's selection set-up
        part = a.copy()
        part.sort(axis=0)
    else:
        part = np.partition(a, sorted({lo, hi}), axis=0)
    x0 = part[lo].astype(np.float64)
    x1 = part[hi].astype(np.float64)
    # numpy's linear interpolation (monotone in t), its branch chosen once for all columns
    t = pos - lo
    d = x1 - x0
    return x1 - d * (1.0 - t) if t >= 0.5 else x0 + d * t


def percentile_rows_inplace(values: np.ndarray, q: float) -> np.ndarray:
    """The ``q``-th percentile (K,) of every row of ``values`` (K, R) (finite), float64,
    sorting ``values`` in place (the caller's scratch array): :func:`percentile_columns`
    of its transpose, the same values."""
    n = values.shape[1]
    pos = float(q) * (n - 1) / 100.0
    lo = int(np.floor(pos))
    hi = min(lo + 1, n - 1)
    values.sort(axis=1)
    x0 = values[:, lo].astype(np.float64)
    x1 = values[:, hi].astype(np.float64)
    t = pos - lo
    d = x1 - x0
    return x1 - d * (1.0 - t) if t >= 0.5 else x0 + d * t
