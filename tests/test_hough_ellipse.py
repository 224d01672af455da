"""The curved Hough searches the prediction's ellipsoid, not its bounding box.

The box is 3 marginal sigmas per axis, so its corners lie up to 5.2 sigmas out: a dark
structure there outvoted the needle in the first frames of the realistic curved seed 15
(every detection gated out, the tip from the kinematics alone, 3 mm across the needle).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navapp.tracking import NeedleTracker, TrackerConfig
from navapp.tracking.curve import ArcShape
from navapp.tracking.hough import hough_tangent_arcs
from navapp.tracking.simulator import SimulationConfig, simulate_sequence

# a prediction (e mm, phi rad, kappa 1/mm) and its 1-sigma errors
_CENTRE = np.array([0.0, 0.0, 0.006])
_SIGMA = np.array([2.0, math.radians(4.0), 0.0009])


def _votes(rng):
    """A needle 1 sigma off the prediction, 30 mm long, and a longer, denser dark
    structure near the search box's corner (2.7 sigmas on every axis: 4.7 sigmas)."""
    needle = ArcShape(*(_CENTRE + _SIGMA * np.array([-0.6, -0.9, 0.4])))
    corner = ArcShape(*(_CENTRE + _SIGMA * 2.7))
    pts = [
        needle.points_local(rng.uniform(0, 30, 300)) + rng.normal(0, 0.2, (300, 2)),
        corner.points_local(rng.uniform(0, 45, 600)) + rng.normal(0, 0.2, (600, 2)),
    ]
    return needle, corner, np.vstack(pts)


def _search(pts, ellipse):
    half = 3.0 * _SIGMA
    peak = hough_tangent_arcs(
        pts,
        None,
        (_CENTRE[0] - half[0], _CENTRE[0] + half[0]),
        0.4,
        (_CENTRE[1] - half[1], _CENTRE[1] + half[1]),
        math.radians(0.75),
        (_CENTRE[2] - half[2], _CENTRE[2] + half[2]),
        2 * half[2] / 8,
        ellipse=ellipse,
    )
    return None if peak is None else peak.shape


def test_the_ellipse_keeps_the_corner_structure_from_winning():
    needle, corner, pts = _votes(np.random.default_rng(3))
    tip = 30.0
    box = _search(pts, None)
    assert np.linalg.norm(box.points_local([tip]) - corner.points_local([tip])) < 1.0
    got = _search(pts, (_CENTRE, np.diag(_SIGMA**2), 9.0))
    # within about a bin of the needle (0.4 mm, 0.75 deg over 30 mm: 0.8 mm)
    assert np.linalg.norm(got.points_local([tip]) - needle.points_local([tip])) < 1.0


def test_the_ellipse_with_nothing_inside_finds_nothing():
    _, corner, _ = _votes(np.random.default_rng(4))
    pts = corner.points_local(np.linspace(0, 45, 200))
    assert _search(pts, (_CENTRE, np.diag(_SIGMA**2), 9.0)) is None


def _early_across_rms(sim, config, frames=24):
    tracker = NeedleTracker(sim.kinematics, config)
    across, tracked = [], 0
    for frame, truth in list(zip(sim.frames, sim.truth.frames, strict=True))[:frames]:
        r = tracker.step(frame)
        if r.tip_lps is None or not truth.visible:
            continue
        tracked += r.status.value == "tracked"
        err = r.tip_lps - truth.tip
        along = float(err @ truth.direction)
        across.append(float(np.linalg.norm(err - along * truth.direction)))
    return math.sqrt(float(np.mean(np.square(across)))), tracked


@pytest.mark.slow
def test_realistic_curved_seed_15_first_frames_are_tracked_across():
    """Measured: 3.01 mm across (0 of 20 visible frames tracked) with the box alone,
    0.36 mm (16 tracked) with the 3-sigma ellipsoid."""
    sim = simulate_sequence(SimulationConfig.realistic(seed=15, curved=True))
    box_rms, box_tracked = _early_across_rms(sim, TrackerConfig(hough_ellipse_sigmas=0.0))
    rms, tracked = _early_across_rms(sim, TrackerConfig())
    assert box_rms > 2.5 and box_tracked <= 3
    assert rms < 0.6 and tracked >= 12
