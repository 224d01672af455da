"""Residuals that err alike along the needle widen the reported lateral interval.

A detection's covariance ``rms^2 (J^T W J)^-1`` counts its rows as independent. When
a dark structure beside the void or a bend the model lacks pulls neighbouring rows
the same way, they are not, and the reported interval across the needle was too
narrow (realistic curved: 84.4 % inside a 95 % interval). The lag-1 correlation of
the binned residuals gives the AR(1) variance inflation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracking_runs import assert_same_tips_wider_intervals, track

from navapp.sequence import TrackingSequence
from navapp.tracking.curve import ArcShape
from navapp.tracking.evaluation import Z_95, evaluate
from navapp.tracking.hough import fit_arc, residual_correlation_inflation
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


def _ar1(rng: np.random.Generator, n: int, rho: float, sigma: float = 1.0) -> np.ndarray:
    """(n,) stationary AR(1) noise with lag-1 correlation ``rho`` and s.d. ``sigma``."""
    out = np.empty(n)
    out[0] = rng.normal()
    innovation = math.sqrt(1.0 - rho * rho)
    for i in range(1, n):
        out[i] = rho * out[i - 1] + innovation * rng.normal()
    return sigma * out


def test_independent_residuals_hardly_inflate():
    rng = np.random.default_rng(0)
    s = np.arange(60.0)
    factors = [
        residual_correlation_inflation(s, rng.normal(size=s.size), 1.0, 2) for _ in range(200)
    ]
    assert min(factors) >= 1.0
    assert np.mean(factors) < 1.15
    assert np.median(factors) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("rho", [0.5, 0.8])
def test_ar1_residuals_inflate_by_the_ar1_factor(rho):
    rng = np.random.default_rng(1)
    s = np.arange(400.0)
    factors = [residual_correlation_inflation(s, _ar1(rng, s.size, rho), 1.0, 2) for _ in range(50)]
    expected = (1.0 + rho) / (1.0 - rho)
    assert np.median(factors) == pytest.approx(expected, rel=0.25)


def test_pixels_are_averaged_per_bin_before_the_correlation():
    # ten pixels per bin, each bin's own offset independent: the pixels in one bin
    # agree, the bins do not, so nothing is inflated
    rng = np.random.default_rng(2)
    s = np.repeat(np.arange(80.0), 10) + rng.uniform(0.0, 0.99, 800)
    offsets = rng.normal(size=80)
    lateral = np.repeat(offsets, 10) + 0.05 * rng.normal(size=800)
    assert residual_correlation_inflation(s, lateral, 1.0, 2) < 1.4


def test_a_missing_bend_inflates_up_to_the_degrees_of_freedom():
    # the residuals of a line fitted to an arc: one parabola, every neighbour alike
    s = np.linspace(0.0, 30.0, 31)
    lateral = 0.01 * (s - 15.0) ** 2
    lateral -= lateral.mean()
    factor = residual_correlation_inflation(s, lateral, 1.0, 2)
    assert factor == pytest.approx(31 / 3)  # n_bins / (n_par + 1)


def test_too_few_bins_anticorrelation_and_flat_residuals_give_one():
    assert residual_correlation_inflation(np.array([0.0, 1.0, 2.0]), np.ones(3), 1.0, 2) == 1.0
    s = np.arange(40.0)
    alternating = np.where(np.arange(40) % 2 == 0, 1.0, -1.0)
    assert residual_correlation_inflation(s, alternating, 1.0, 2) == 1.0
    assert residual_correlation_inflation(s, np.zeros(40), 1.0, 2) == 1.0
    assert residual_correlation_inflation(np.array([]), np.array([]), 1.0, 2) == 1.0


def test_non_finite_input_gives_one_not_an_error():
    s = np.arange(40.0)
    lateral = np.sin(s / 5.0)
    for bad_s in (np.where(s == 7.0, np.nan, s), np.where(s == 7.0, np.inf, s)):
        assert residual_correlation_inflation(bad_s, lateral, 1.0, 2) == 1.0
    assert residual_correlation_inflation(s, np.where(s == 7.0, np.nan, lateral), 1.0, 2) == 1.0
    assert residual_correlation_inflation(s, lateral, 0.0, 2) == 1.0


def test_only_neighbouring_bins_are_compared():
    # a smooth error sampled every bin is strongly alike; sampled every other bin,
    # no two filled bins are neighbours and nothing says how alike they are
    dense = np.arange(0.0, 60.0)
    assert residual_correlation_inflation(dense, np.sin(dense / 10.0), 1.0, 2) > 5.0
    sparse = np.arange(0.0, 60.0, 2.0)
    assert residual_correlation_inflation(sparse, np.sin(sparse / 10.0), 1.0, 2) == 1.0


def _far_end_coverage(rho_row: float, length_mm: float, trials: int = 400):
    """Fraction of line fits whose far-end lateral error lies inside the 95 % interval,
    without and with the inflation: rows every 0.704 mm (the tracker's edge rows) over
    ``length_mm``, errors AR(1) with ``rho_row`` between rows, fitted as the tracker
    does (one independent sample per 1.5 mm)."""
    rng = np.random.default_rng(3)
    s = np.arange(0.0, length_mm, 0.704)
    plain, inflated = [], []
    for _ in range(trials):
        y = _ar1(rng, s.size, rho_row, sigma=0.3)
        fit = fit_arc(
            np.column_stack([s, y]),
            None,
            ArcShape(0.0, 0.0, 0.0),
            band_mm=5.0,
            fit_kappa=False,
            correlation_mm=1.5,
        )
        assert fit is not None and fit.inliers.all()
        tip = s[-1]
        error = fit.shape.e + math.tan(fit.shape.phi) * tip
        var = fit.shape.lateral_variance(tip, fit.covariance)
        factor = residual_correlation_inflation(fit.s, fit.lateral, 1.5, 2)
        plain.append(abs(error) <= Z_95 * math.sqrt(var))
        inflated.append(abs(error) <= Z_95 * math.sqrt(var * factor))
    return float(np.mean(plain)), float(np.mean(inflated))


def test_with_the_inflation_a_fits_interval_holds_about_95_percent_of_tips():
    # neighbouring 1.5 mm bins correlated 0.5: the fit's own interval holds about
    # 73 % of the far-end errors over 45 mm, the inflated one about 92 %
    plain, inflated = _far_end_coverage(0.5 ** (0.704 / 1.5), 45.0)
    assert plain < 0.8
    assert inflated >= 0.9


def test_independent_rows_keep_their_interval():
    plain, inflated = _far_end_coverage(0.0, 45.0)
    assert plain >= 0.95
    assert inflated == pytest.approx(plain, abs=0.01)


def test_a_short_fit_hides_part_of_a_slow_error():
    # over 15 mm (ten bins) part of the correlated error is in the fitted line itself:
    # the inflation helps, but does not reach 95 % (a known limit)
    plain, inflated = _far_end_coverage(0.5 ** (0.704 / 1.5), 15.0)
    assert inflated > plain + 0.1
    assert inflated < 0.95


def _track_both(sim) -> tuple[list, list]:
    """``sim`` tracked with the inflation and without: (results on, results off)."""
    return (
        track(sim, TrackerConfig(lateral_residual_correlation=True)),
        track(sim, TrackerConfig(lateral_residual_correlation=False)),
    )


def test_the_inflation_widens_the_lateral_interval_and_never_moves_the_tip():
    sim = simulate_sequence(SimulationConfig.realistic(curved=True, seed=1, frames=60))
    on, off = _track_both(sim)
    assert_same_tips_wider_intervals(on, off)
    placed = [(a, b) for a, b in zip(on, off, strict=True) if a.tip_lps is not None]
    assert all(a.tip_sigma_along_mm == b.tip_sigma_along_mm for a, b in placed)
    assert sum(a.tip_sigma_lateral_mm > 1.05 * b.tip_sigma_lateral_mm for a, b in placed) >= 10


@pytest.mark.slow
def test_on_a_realistic_curved_needle_the_interval_holds_95_percent(tmp_path):
    # realistic curved seed 1, a whole insertion: 86 % of the lateral errors inside the
    # 95 % interval without the inflation (measured), 98 % with it
    sim = simulate_sequence(SimulationConfig.realistic(curved=True, seed=1))
    seq = TrackingSequence.open(sim.write(tmp_path / "seq"))
    on, off = _track_both(sim)
    assert evaluate(seq, off).lateral_coverage_95 < 0.9
    assert evaluate(seq, on).lateral_coverage_95 >= 0.95
