"""The tracker's order statistics equal numpy's (linear percentiles, medians)."""

import numpy as np
import pytest

from navapp.tracking.stats import (
    median_rows,
    percentile,
    percentile_columns,
    percentiles,
)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 101, 2000])
def test_percentiles_match_numpy(n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=n).astype(np.float32)
    qs = (0.0, 1.0, 25.0, 50.0, 75.0, 95.0, 99.0, 100.0)
    np.testing.assert_allclose(percentiles(x, qs), np.percentile(x, qs), rtol=1e-6, atol=1e-7)
    for n in (50, 300, 5000):  # Python sort, np.sort and np.partition paths
        y = np.round(rng.normal(size=n), 1)  # ties too
        qs = (1.0, 25.0, 50.0, 99.0)
        np.testing.assert_allclose(percentiles(y, qs), np.percentile(y, qs), rtol=0, atol=1e-12)
    x2 = x.reshape(1, -1)
    assert percentiles(x2[:, ::2], (50.0,))[0] == pytest.approx(np.median(x2[:, ::2]))


@pytest.mark.parametrize("k", [1, 2, 5, 8, 17, 40])
def test_median_rows_and_percentile_columns_match_numpy(k):
    rng = np.random.default_rng(k)
    a = rng.normal(size=(30, k))
    np.testing.assert_allclose(median_rows(a), np.median(a, axis=1))
    np.testing.assert_allclose(median_rows(a, finite=True), np.median(a, axis=1))
    np.testing.assert_allclose(
        median_rows(a.astype(np.float32)), np.median(a.astype(np.float32), axis=1)
    )
    np.testing.assert_allclose(percentile_columns(a, 50.0), np.percentile(a, 50.0, axis=0))
    np.testing.assert_allclose(percentile_columns(a, 37.0), np.percentile(a, 37.0, axis=0))


@pytest.mark.parametrize("rows", [1, 2, 45, 256, 257, 600])
def test_percentile_columns_sorted_and_partitioned_match_numpy(rows):
    # up to 256 rows the columns are sorted, above partitioned: both as np.percentile
    a = np.random.default_rng(rows).normal(size=(rows, 8))
    for q in (0.0, 37.0, 50.0, 95.0, 100.0):
        np.testing.assert_allclose(percentile_columns(a, q), np.percentile(a, q, axis=0))
    np.testing.assert_allclose(
        percentile_columns(a[:, 3:], 50.0), np.percentile(a[:, 3:], 50.0, axis=0)
    )


@pytest.mark.parametrize("n", [1, 2, 7, 64, 65, 5000])
def test_percentile_is_percentiles_of_one_q(n):
    x = np.random.default_rng(n).normal(size=n).astype(np.float32)
    for q in (0.0, 1.0, 37.0, 50.0, 99.0, 100.0):
        assert percentile(x, q) == percentiles(x, (q,))[0]
        assert percentile(x, q) == pytest.approx(np.percentile(x.astype(np.float64), q))


def test_median_rows_propagates_nan():
    a = np.arange(12.0).reshape(3, 4)
    a[1, 2] = np.nan
    out = median_rows(a)
    assert np.isnan(out[1]) and out[0] == 1.5 and out[2] == 9.5


def test_percentiles_of_nothing_is_an_error():
    with pytest.raises(ValueError):
        percentiles(np.zeros(0), (50.0,))


@pytest.mark.parametrize("n", [1, 2, 45, 64, 65, 300])
def test_percentile_columns_in_place_of_a_transpose_is_percentile_of_each_row(n):
    a = np.random.default_rng(n).normal(size=(9, n)).astype(np.float32)
    expected = [percentile(row, 50.0) for row in a]
    cols = percentile_columns(a.T, 37.0)
    out = percentile_columns(a.astype(np.float64).T, 50.0, overwrite_input=True)
    assert out.tolist() == expected
    np.testing.assert_array_equal(percentile_columns(a.copy().T, 37.0, overwrite_input=True), cols)


@pytest.mark.parametrize("k", [1, 2, 7, 16, 17, 30])
def test_median_rows_in_place_equals_the_copying_median(k):
    a = np.random.default_rng(k).normal(size=(11, k))
    a[3, k // 2] = np.nan
    expected = median_rows(a)
    scratch = a.copy()
    out = median_rows(scratch, overwrite_input=True)
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(np.sort(scratch, axis=1), np.sort(a, axis=1))
