"""Frames whose plane does not contain the robot's needle are reported ``lost``, not guessed.

The sequence spec: a frame in which the needle cannot be seen (out of plane) is one
"where a tracker should say so rather than guess". A plane parallel to the needle's
but shifted away from it, or one the needle crosses, shows no needle; whatever dark
line it holds is something else.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from navapp.geometry import PlaneGeometry, normalize
from navapp.tracking import NeedleTracker, TrackerConfig, TrackStatus
from navapp.tracking.prior import project_kinematics
from navapp.tracking.simulator import SimulationConfig, simulate_sequence


@lru_cache(maxsize=1)
def _sequence():
    return simulate_sequence(SimulationConfig(frames=16, seed=0))


def _shifted(frame, mm: float):
    """``frame`` with its plane moved ``mm`` along its normal (the pixels unchanged)."""
    g = frame.geometry
    moved = replace(g, origin=np.asarray(g.origin) + mm * np.asarray(g.normal))
    return replace(frame, geometry=moved)


def _track(frames, config=None):
    tracker = NeedleTracker(_sequence().kinematics, config)
    return [tracker.step(f) for f in frames]


def _tip_errors(results):
    truth = _sequence().truth.by_instance()
    return [
        float(np.linalg.norm(r.tip_lps - truth[r.instance].tip))
        for r in results
        if r.status is TrackStatus.TRACKED
    ]


def test_max_offplane_follows_the_needle_from_entry_to_depth():
    seq = _sequence()
    g = seq.frames[0].geometry
    prior = project_kinematics(seq.kinematics, g)
    assert prior.max_offplane(40.0) < 1e-6  # the thesis protocol's needle lies in the plane
    moved = project_kinematics(seq.kinematics, _shifted(seq.frames[0], 7.5).geometry)
    assert moved.max_offplane(40.0) == pytest.approx(7.5, abs=1e-9)
    # tilted out of the plane by 10 degrees about the entry: the distance grows with depth
    kin = seq.kinematics
    d = normalize(kin.direction)
    tilted = replace(
        kin, direction=normalize(np.cos(np.radians(10)) * d + np.sin(np.radians(10)) * g.normal)
    )
    p = project_kinematics(tilted, g)
    assert p.max_offplane(20.0) == pytest.approx(20.0 * np.sin(np.radians(10)), rel=1e-6)
    assert p.max_offplane(60.0) == pytest.approx(60.0 * np.sin(np.radians(10)), rel=1e-6)


def test_a_plane_shifted_away_from_the_needle_is_lost_without_a_tip():
    frames = [_shifted(f, 25.0) for f in _sequence().frames]
    results = _track(frames)
    assert [r.status for r in results] == [TrackStatus.LOST] * len(frames)
    assert all(r.tip_lps is None and r.tip_pixel is None for r in results)
    assert all(r.prediction is not None for r in results)


def test_a_plane_within_the_tolerance_still_tracks():
    frames = [_shifted(f, 3.0) for f in _sequence().frames]
    results = _track(frames)
    assert all(r.status is TrackStatus.TRACKED for r in results[4:])
    # the tolerance is a setting: 2 mm refuses the same frames
    refused = _track(frames, TrackerConfig(max_offplane_mm=2.0))
    assert {r.status for r in refused} == {TrackStatus.LOST}


def test_off_plane_frames_between_in_plane_ones_leave_the_tracking_intact():
    seq = _sequence()
    mixed = [f if i % 2 == 0 else _shifted(f, 40.0) for i, f in enumerate(seq.frames)]
    results = _track(mixed)
    in_plane, off_plane = results[0::2], results[1::2]
    assert {r.status for r in off_plane} == {TrackStatus.LOST}
    assert all(r.status is TrackStatus.TRACKED for r in in_plane)
    alone = _tip_errors(_track(seq.frames[0::2]))
    assert max(_tip_errors(in_plane)) <= max(alone) + 0.1


def test_a_plane_the_needle_crosses_is_lost():
    seq = _sequence()
    frame = seq.frames[8]
    d = normalize(seq.kinematics.direction)
    # a plane through the needle's middle, perpendicular to it
    row = normalize(np.cross(d, frame.geometry.normal))
    col = normalize(np.cross(d, row))
    g = frame.geometry
    centre = np.asarray(seq.kinematics.entry_point) + 20.0 * d
    half = 0.5 * np.array([g.columns * g.pixel_spacing[1], g.rows * g.pixel_spacing[0]])
    crossing = PlaneGeometry(
        centre - half[0] * row - half[1] * col, row, col, g.pixel_spacing, g.rows, g.columns
    )
    assert not project_kinematics(seq.kinematics, crossing).visible_in_plane
    results = _track([replace(f, geometry=crossing) for f in seq.frames[:6]])
    assert {r.status for r in results} == {TrackStatus.LOST}
