"""The statspeed fast paths agree exactly with the general computations they replace."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navapp.tracking.kalman import GatedUpdate
from navapp.tracking.smallmath import (
    inverse_3x3,
    inverse_3x3_floats,
    solve_3x3,
    solve_3x3_floats,
)
from navapp.tracking.stats import percentile_list
from navapp.tracking.tracker import Detection


def _percentile_list_per_call(values, qs) -> list[float]:
    """percentile_list as it was: the ranks computed on every call, numpy scalars read
    through float() and ``stats._lerp``'s interpolation."""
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
def test_percentile_list_by_rank_plan_equals_the_per_call_ranks(dtype):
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
