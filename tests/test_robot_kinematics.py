"""Needle-guide kinematics: forward/inverse round trips, workspace, speeds, feedback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navapp.errors import InputError
from navapp.geometry import is_rigid, make_rigid, orthonormal_frame
from navapp.robot.kinematics import (
    JointState,
    NeedleGuideKinematics,
    SpeedLimits,
    WorkspaceLimits,
    guide_rotation,
    needle_direction,
    plan_insertion,
    plan_move,
)


@pytest.fixture
def kin():
    return NeedleGuideKinematics()


def test_home_points_along_z(kin):
    pose = kin.forward(JointState())
    assert np.allclose(pose[:3, 2], [0, 0, 1])
    assert np.allclose(pose[:3, 3], [0, 0, kin.guide_length_mm])
    assert is_rigid(pose)


def test_direction_convention():
    assert np.allclose(
        needle_direction(0, 30), [math.sin(math.radians(30)), 0, math.cos(math.radians(30))]
    )
    assert np.allclose(needle_direction(30, 0), [0, -0.5, math.cos(math.radians(30))])
    assert is_rigid(np.pad(guide_rotation(17, -23), ((0, 1), (0, 1))) + np.diag([0, 0, 0, 1]))


def test_forward_inverse_round_trip_over_the_workspace(kin):
    rng = np.random.default_rng(4)
    lim = kin.limits
    for _ in range(300):
        j = JointState(
            rng.uniform(*lim.x_mm),
            rng.uniform(*lim.y_mm),
            rng.uniform(*lim.pitch_deg),
            rng.uniform(*lim.yaw_deg),
            rng.uniform(*lim.depth_mm),
        )
        r = kin.inverse(kin.forward(j))
        assert r.reachable, r.violations
        assert np.allclose(r.joints.as_array(), j.as_array(), atol=1e-6)
        assert r.position_error_mm < 1e-6


def test_reachable_pose_keeps_the_asked_roll(kin):
    direction = needle_direction(10, -5)
    target = kin.forward(JointState(5, 5, 10, -5, 60))[:3, 3]
    rotation = orthonormal_frame(direction, hint=[0.3, 0.9, 0.1])
    asked = make_rigid(rotation, target)
    r = kin.inverse(asked)
    assert r.reachable
    assert np.allclose(r.pose, asked, atol=1e-9)


@pytest.mark.parametrize(
    ("joints", "culprit"),
    [
        (JointState(80, 0, 0, 0, 50), "x_mm"),
        (JointState(0, -70, 0, 0, 50), "y_mm"),
        (JointState(0, 0, 45, 0, 50), "pitch_deg"),
        (JointState(0, 0, 0, -40, 50), "yaw_deg"),
        (JointState(0, 0, 0, 0, 200), "depth_mm"),
    ],
)
def test_out_of_workspace_is_refused_with_the_reason(kin, joints, culprit):
    r = kin.inverse(kin.forward(joints))
    assert not r.reachable
    assert len(r.violations) == 1 and r.violations[0].startswith(culprit)
    assert kin.limits.violations(r.joints) == ()  # the clamped pose is inside
    assert r.position_error_mm > 1.0


def test_target_behind_the_guide_is_unreachable(kin):
    r = kin.inverse(make_rigid(None, [0, 0, 5.0]))  # before the guide exit
    assert not r.reachable and "depth_mm" in r.reason


def test_direction_away_from_the_axis(kin):
    r = kin.inverse(make_rigid(np.diag([1.0, -1.0, -1.0]), [0, 0, 50]))
    assert not r.reachable and r.exact_joints is None


def test_non_rigid_target_is_bad_input(kin):
    with pytest.raises(InputError):
        kin.inverse(np.diag([2.0, 1, 1, 1]))


def test_move_duration_from_the_slowest_joint():
    speeds = SpeedLimits(base_mm_s=8, angle_deg_s=10, insertion_mm_s=5)
    path = plan_move(JointState(), JointState(16, 4, 5, 0, 0), speeds)
    assert path.duration_s == pytest.approx(2.0)
    mid = path.at(1.0)
    assert mid.x_mm == pytest.approx(8) and mid.y_mm == pytest.approx(2)
    assert mid.pitch_deg == pytest.approx(2.5)
    assert path.at(10.0) == path.goal
    assert path.at(-1.0) == JointState()


def test_move_retracts_the_needle_before_the_guide_moves():
    speeds = SpeedLimits()
    start = JointState(0, 0, 0, 0, 20)
    path = plan_move(start, JointState(10, 0, 0, 0, 0), speeds)
    assert len(path.segments) == 2
    assert path.segments[0].goal == start.with_depth(0)
    # While the guide moves, the needle is out.
    for t in np.linspace(path.segments[0].duration_s, path.duration_s, 7):
        assert path.at(t).depth_mm == pytest.approx(0)


def test_insertion_profile():
    path = plan_insertion(JointState(), 30.0, 5.0)
    assert path.duration_s == pytest.approx(6.0)
    assert path.at(3.0).depth_mm == pytest.approx(15.0)
    with pytest.raises(InputError):
        plan_insertion(JointState(), 30.0, 0.0)


def test_feedback_still_reachable(kin):
    target = np.array([0, 0, 100.0])
    ok, miss, _ = kin.target_still_reachable([0, 0.5, 60], [0, 0, 1], target, depth_mm=40)
    assert ok and miss == pytest.approx(0.5)
    ok, miss, reason = kin.target_still_reachable([0, 5, 60], [0, 0, 1], target, depth_mm=40)
    assert not ok and "misses" in reason
    ok, _, reason = kin.target_still_reachable([0, 0, 110], [0, 0, 1], target, depth_mm=90)
    assert not ok and "behind" in reason
    ok, _, _ = kin.target_still_reachable([0, 0, 99.5], [0, 0, 1], target, depth_mm=80)
    assert ok


def test_calibration_for_entry_places_the_guide(kin):
    entry = np.array([10.0, -20.0, 30.0])
    direction = np.array([0.0, 0.6, 0.8])
    clb = kin.calibration_for_entry(entry, direction, standoff_mm=5)
    assert is_rigid(clb)
    home_exit = clb @ np.append(kin.guide_exit(JointState()), 1.0)
    assert np.allclose(home_exit[:3], entry - 5 * direction)
    assert np.allclose(clb[:3, 2], direction)


def test_limits_validation():
    with pytest.raises(InputError):
        WorkspaceLimits(x_mm=(5, -5))
    with pytest.raises(InputError):
        SpeedLimits(base_mm_s=0)
