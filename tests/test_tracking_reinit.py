"""Shape restarts (``NeedleTracker._maybe_reinitialise``) and the curvature bound
(``NeedleTracker._bound_curvature``) keep the shape near the robot's kinematics; the
per-parameter restart test (``TrackerConfig.reinit_component_chi2``) is off by default."""

import math

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


def _curved_tracker(config: TrackerConfig) -> NeedleTracker:
    """A curved-needle tracker past one thesis frame (filter, x0 and P0 set)."""
    sim = simulate_sequence(SimulationConfig(curved=True, frames=1))
    tracker = NeedleTracker(sim.kinematics, config)
    tracker.step(sim.frames[0])
    return tracker


def _tip_errors(sim, config: TrackerConfig, frames: int) -> list[tuple]:
    """(instance, status, tip error (3,) LPS mm, true tangent (3,)) of the visible
    frames with a tip among the first ``frames`` of ``sim``, tracked with ``config``."""
    tracker = NeedleTracker(sim.kinematics, config)
    out = []
    for frame, truth in zip(sim.frames[:frames], sim.truth.frames[:frames], strict=True):
        r = tracker.step(frame)
        if truth.visible and r.tip_lps is not None:
            out.append((frame.instance, str(r.status), r.tip_lps - truth.tip, truth.direction))
    return out


def _restart_after_three(tracker: NeedleTracker, z: np.ndarray, R: np.ndarray) -> bool:
    """Offer the same rejected detection three frames running; whether the third restarts."""
    tracker._rejected = []
    restarted = False
    for _ in range(3):
        tracker._frames += 1
        restarted = tracker._maybe_reinitialise(z, R, 3)
    return restarted


@pytest.mark.parametrize("m_kappa, restarts", [(9.0, True), (13.0, False)])
def test_a_restart_cannot_put_its_whole_disagreement_into_the_curvature(m_kappa, restarts):
    # the curvature m_kappa robot variances (P0 + R) away, the rest on the robot's
    # kinematics: jointly m_kappa < 16.27 (99.9 %, 3 dof) in both cases, but 13 is
    # beyond 10.83, the 99.9 % point of the curvature alone
    tracker = _curved_tracker(TrackerConfig(reinit_component_chi2=10.828))
    R = np.diag([0.15**2, math.radians(1.3) ** 2, 1.6e-3**2])
    s_kk = tracker._P0[2, 2] + R[2, 2]
    z = tracker._x0[:3] + np.array([0.0, 0.0, math.sqrt(m_kappa * s_kk)])
    assert _restart_after_three(tracker, z, R) is restarts
    if restarts:
        assert tracker._filter.x[2] == pytest.approx(z[2])
    # the joint test alone (the rule off) restarts both
    joint_only = _curved_tracker(TrackerConfig(reinit_component_chi2=0.0))
    assert _restart_after_three(joint_only, z, R)


@pytest.mark.slow
def test_a_short_curved_needle_is_not_restarted_onto_a_wrong_curvature():
    # realistic curved seed 4, the robot reporting its depth 1 mm short and 3 % long: at
    # 25 mm of insertion the edge refit of frames 4-6 bent the arc to a curvature 13-14
    # (1/mm x 1e-3) against the robot's 5.9 (the truth: 5.0); the joint gate restarted
    # the shape onto it at frame 6 (its curvature 3.8 sigma out), and frames 6-22 were
    # reported tracked with the tip 2.2-3.1 mm off across the needle
    cfg = SimulationConfig.realistic(
        curved=True, seed=4, depth_bias_mm=-1.0, depth_scale_error=0.03, frames=220
    )
    sim = simulate_sequence(cfg)

    def errors(config):
        return [
            (status, float(np.linalg.norm(e)))
            for instance, status, e, _ in _tip_errors(sim, config, 23)
            if instance >= 6
        ]

    # the curvature bound (kappa_bound_chi2) off in both: alone it also keeps this
    # restart's tip within 1.9 mm
    with_rule = errors(TrackerConfig(kappa_bound_chi2=0.0, reinit_component_chi2=10.828))
    without = errors(TrackerConfig(kappa_bound_chi2=0.0, reinit_component_chi2=0.0))
    # measured without: frames 6-20 tracked at 2.16-3.02 mm (21-22 predicted, 3.1 mm)
    assert sum(s == "tracked" and e > 2.0 for s, e in without) >= 12
    # measured with: 1.46 mm at frame 6 (predicted), then tracked at 0.24-0.74 mm
    assert max(e for _, e in with_rule) < 1.6
    assert all(e < 1.0 for s, e in with_rule if s == "tracked")


def test_the_curvature_is_projected_onto_the_robots_interval_along_the_covariance():
    tracker = _curved_tracker(TrackerConfig())
    prior = tracker._prior
    k0 = prior.kappa
    half = math.sqrt(10.828) * (0.15 * abs(k0) + 1e-5)  # 99.9 % of the robot's radius error
    P = np.diag([0.2**2, math.radians(1.5) ** 2, 1.5e-3**2, 1.0])
    P[1, 2] = P[2, 1] = -0.95 * math.sqrt(P[1, 1] * P[2, 2])  # a short arc: phi ~ -kappa
    x = np.array([1.0, math.radians(2.0), k0 + 2.0 * half, 0.5])
    tracker._filter.reset(x, P)
    tracker._bound_curvature(prior)
    bounded = tracker._filter.x
    excess = x[2] - (k0 + half)
    assert bounded[2] == pytest.approx(k0 + half)
    # the anticorrelated angle rises as the bend is taken back; e and depth stay
    assert bounded[1] == pytest.approx(x[1] - P[1, 2] / P[2, 2] * excess)
    assert bounded[1] > x[1]
    assert (bounded[0], bounded[3]) == (pytest.approx(1.0), pytest.approx(0.5))
    np.testing.assert_array_equal(tracker._filter.P, P)
    # below the interval: onto its lower edge; inside it: untouched
    tracker._filter.reset(np.array([1.0, 0.0, k0 - 1.5 * half, 0.0]), P)
    tracker._bound_curvature(prior)
    assert tracker._filter.x[2] == pytest.approx(k0 - half)
    inside = np.array([1.0, 0.0, k0 + 0.9 * half, 0.0])
    tracker._filter.reset(inside, P)
    tracker._bound_curvature(prior)
    np.testing.assert_array_equal(tracker._filter.x, inside)


@pytest.mark.slow
def test_a_consistent_wrong_bend_is_not_followed_beyond_the_robots_curvature():
    # realistic curved seed 4, the robot's depth 1 mm long and 3 % short: the edge refit
    # of the first frames bends the arc to a curvature of 12-15 (1/mm x 1e-3) frame
    # after frame, against the robot's 5.9 (truth 5.0); the filter, taking each frame as
    # independent, followed it to 12 and reported frames 9-19 tracked 1.9-2.8 mm off
    # across the needle
    cfg = SimulationConfig.realistic(
        curved=True, seed=4, depth_bias_mm=1.0, depth_scale_error=-0.03, frames=220
    )
    sim = simulate_sequence(cfg)

    def lateral(config):
        return [
            float(np.linalg.norm(e - (e @ d) * d)) for _, _, e, d in _tip_errors(sim, config, 22)
        ]

    without = lateral(TrackerConfig(kappa_bound_chi2=0.0))
    bounded = lateral(TrackerConfig())
    assert max(without) > 2.5  # measured 2.89 mm (frame 21)
    assert max(bounded[1:]) < 1.7  # measured at most 1.55 mm (frames 8 and 10)
    assert max(bounded[11:]) < 0.5  # measured 0.04-0.39 mm from frame 12 on
