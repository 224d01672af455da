"""The first detection weighs the Hough votes by the robot's prior (lines and arcs).

A dark structure parallel to the needle, a few millimetres beside the robot's line,
can hold more votes than a needle that gaps half hide. Until a detection has entered
the filter there is nothing but the robot's prior to tell them apart, and the gate
(99.9 %) lets a line 2.6 sigma off through. Choosing the peak by votes times the
prior's Gaussian, then climbing to the votes' own local maximum, keeps the needle.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from navapp.tracking import NeedleTracker, TrackStatus
from navapp.tracking.hough import hough_lines_bounded
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


def _two_lines():
    """Points (N, 2) (x, y) mm of two horizontal lines: a weak one at y = 0.8 (the
    needle, near the prior's y = 0) and one at y = 5.2 with twice its votes."""
    x = np.arange(0.0, 30.0, 0.35)
    weak = np.column_stack([x, np.full_like(x, 0.8)])
    strong = np.column_stack([x, np.full_like(x, 5.2)])
    pts = np.vstack([weak, strong])
    w = np.concatenate([np.ones(len(x)), 2.0 * np.ones(len(x))])
    return pts, w, weak


def test_the_prior_chooses_the_likely_line_and_the_votes_place_it():
    pts, w, weak = _two_lines()
    window = dict(rho0=0.0, theta0=math.pi / 2, drho=7.0, dtheta=math.radians(12.0))
    window.update(rho_step=0.25, theta_step=math.radians(0.5))
    alone = hough_lines_bounded(pts, w, **window)
    assert abs(alone.rho - 5.2) < 0.1  # the votes alone take the structure
    prior = np.diag([2.0**2, math.radians(4.0) ** 2])  # (rho mm, theta rad)
    with_prior = hough_lines_bounded(pts, w, **window, prior=prior)
    assert abs(with_prior.rho - 0.8) < 0.1
    # placed by the votes, not pulled toward the prior's centre
    only_weak = hough_lines_bounded(weak, None, **window)
    assert abs(with_prior.rho - only_weak.rho) < 1e-9
    assert abs(with_prior.theta - only_weak.theta) < 1e-9
    # a structure far more voted than the prior's odds still wins
    w_far = np.concatenate([np.ones(len(weak)), 1e6 * np.ones(len(weak))])
    assert abs(hough_lines_bounded(pts, w_far, **window, prior=prior).rho - 5.2) < 0.1


@lru_cache(maxsize=1)
def _seed20():
    return simulate_sequence(SimulationConfig.realistic(frames=60, seed=20))


def _run(config: TrackerConfig):
    sim = _seed20()
    tracker = NeedleTracker(sim.kinematics, config)
    results = [tracker.step(f) for f in sim.frames]
    pairs = list(zip(results, sim.truth.frames, strict=True))
    errors = [
        float(np.linalg.norm(r.tip_lps - t.tip))
        for r, t in pairs
        if t.visible and r.tip_lps is not None
    ]
    invisible = sum(r.status is TrackStatus.TRACKED and not t.visible for r, t in pairs)
    return float(np.sqrt(np.mean(np.square(errors)))), invisible


def test_a_parallel_structure_is_not_taken_for_the_needle_in_the_first_frame():
    rmse, invisible = _run(TrackerConfig())
    votes_only, invisible_votes_only = _run(TrackerConfig(line_prior_until_accepted=False))
    assert votes_only > 5.0 and invisible_votes_only >= 1  # measured: 9.18 mm, 1 frame
    assert rmse < 1.5 and invisible == 0  # measured: 1.16 mm


def test_the_first_arc_is_weighed_by_the_prior_too():
    # realistic curved seed 8 of a 60-frame simulation: measured 4.56 mm with the votes
    # alone (the first arc bent onto a dark structure), 1.63 with the prior
    sim = simulate_sequence(SimulationConfig.realistic(frames=60, seed=8, curved=True))

    def rmse(config):
        tracker = NeedleTracker(sim.kinematics, config)
        errors = []
        for frame, truth in zip(sim.frames, sim.truth.frames, strict=True):
            r = tracker.step(frame)
            if truth.visible and r.tip_lps is not None:
                errors.append(float(np.linalg.norm(r.tip_lps - truth.tip)))
        return float(np.sqrt(np.mean(np.square(errors))))

    assert rmse(TrackerConfig(arc_prior_until_accepted=False)) > 4.0
    assert rmse(TrackerConfig()) < 2.0
