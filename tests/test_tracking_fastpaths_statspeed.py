"""The statspeed fast paths agree exactly with the general computations they replace."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.kalman import GatedUpdate
from navapp.tracking.roi import straighten_band
from navapp.tracking.smallmath import (
    inverse_3x3,
    inverse_3x3_floats,
    solve_3x3,
    solve_3x3_floats,
)
from navapp.tracking.stats import percentile_columns, percentile_list
from navapp.tracking.tracker import Detection


def _percentile_list_per_call(values, qs) -> list[float]:
    """percentile_list as it was: ``stats._lerp``'s interpolation by a call."""
    a = np.asarray(values).ravel()
    last = a.size - 1
    part = sorted(a.tolist()) if a.size <= 16 else np.sort(a)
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


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64, np.float16])
def test_percentile_list_with_the_interpolation_in_line_equals_lerp(dtype):
    rng = np.random.default_rng(7)
    qs_all = [(1.0, 99.0), (25.0, 50.0, 75.0, 95.0), [50.0], (0.0, 100.0, 33.3, 66.7)]
    for n in (1, 2, 3, 15, 16, 17, 100, 601, 1103, 4000):
        for qs in qs_all:
            values = (rng.normal(size=n) * 1000).astype(dtype)
            got = percentile_list(values, qs)
            assert got == _percentile_list_per_call(values, qs)
            assert all(type(v) is float for v in got)
        strided = (rng.normal(size=(n, 9)) * 1000).astype(dtype)[::3, ::2]
        assert percentile_list(strided, (1.0, 99.0)) == _percentile_list_per_call(
            strided, (1.0, 99.0)
        )


def test_3x3_of_python_floats_equals_the_general_3x3():
    rng = np.random.default_rng(11)
    for trial in range(300):
        a = rng.normal(size=(3, 3))
        a = a @ a.T + (0.0 if trial % 50 == 0 else 1e-3) * np.eye(3)  # some near-singular
        if trial % 7 == 0:
            a = a * np.array([1.0, 1e-3, 1e3])  # mixed units
        rows = a.tolist()
        b = tuple(rng.normal(size=3).tolist())
        assert solve_3x3_floats(rows, b) == solve_3x3(rows, b)
        np.testing.assert_array_equal(inverse_3x3_floats(rows), inverse_3x3(rows))
    singular = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]
    for f in (inverse_3x3_floats, lambda r: solve_3x3_floats(r, (1.0, 2.0, 3.0))):
        with pytest.raises(np.linalg.LinAlgError):
            f(singular)


def test_gated_update_and_detection_by_fields_equal_their_dataclass_constructors():
    assert GatedUpdate._of(True, 1.5, 9.2) == GatedUpdate(True, 1.5, 9.2)
    fields = [object() for _ in range(11)]
    fast, general = Detection._of(*fields), Detection(*fields)
    assert all(
        getattr(fast, f.name) is getattr(general, f.name) for f in dataclasses.fields(Detection)
    )


@pytest.mark.parametrize("curved", [False, True])
def test_band_spacings_kept_with_the_grids_equal_the_grids_differences(curved):
    rng = np.random.default_rng(5)
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 400, 400)
    ref = Reference(np.array([20.0, 30.0]), np.array([0.8, 0.6]))
    shape = ArcShape(0.3, 0.05, 0.004 if curved else 0.0)
    long_bands = 0
    for _ in range(40):
        step = float(rng.choice([0.3, 0.5, 0.7031, 1.1]))
        step_s = float(rng.uniform(0.2, 1.5))
        end = float(rng.uniform(5.0, 3000.0 * step_s if rng.random() < 0.3 else 120.0))
        width = float(rng.uniform(1.0, 6.0))
        band = straighten_band(
            g, ref, shape, -2.0, end, lambda s, w=width: np.full(len(s), w), 3.0, step, step_s
        )
        if band is None:
            continue
        assert band.step_s == float(band.s[1] - band.s[0])
        assert band.step_y == float(band.y[1] - band.y[0])
        long_bands += len(band.s) > 2048  # beyond the kept row grid: its own arange
    assert long_bands > 0


def test_percentile_columns_reading_float64_rows_in_place_equals_their_copies():
    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 26, 70, 300):
        for dtype in (np.float64, np.float32):
            for q in (0.0, 25.0, 50.0, 62.5, 90.0, 100.0):
                values = rng.normal(size=(9, n)).astype(dtype).T  # (n, 9), as the tracker's
                pos = q * (n - 1) / 100.0
                lo = int(np.floor(pos))
                part = np.sort(values, axis=0)
                x0 = part[lo].astype(np.float64)
                x1 = part[min(lo + 1, n - 1)].astype(np.float64)
                t = pos - lo
                want = x1 - (x1 - x0) * (1.0 - t) if t >= 0.5 else x0 + (x1 - x0) * t
                np.testing.assert_array_equal(percentile_columns(values, q), want)
