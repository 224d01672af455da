"""navapp.session: one observable state, change notification, re-entrancy guard."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navapp.errors import InputError
from navapp.imaging import Volume
from navapp.planning import Plan, RobotVerdict
from navapp.session import LinkState, LinkStatus, Session, volume_box_ras, volume_grid


def make_volume():
    return Volume(np.zeros((20, 40, 30), np.float32), np.diag([1.0, 1.0, 2.0, 1.0]))


def test_changes_notify_once_and_equal_values_do_nothing():
    s = Session()
    seen = []
    s.subscribe(lambda f, v: seen.append((f, None if v is None else tuple(v))), ["target_lps"])
    s.set_target([1, 2, 3])
    s.set_target(np.array([1.0, 2.0, 3.0]))  # same value: no notification
    s.set_target([1, 2, 4])
    s.set_target(None)
    assert seen == [("target_lps", (1, 2, 3)), ("target_lps", (1, 2, 4)), ("target_lps", None)]


def test_plan_is_derived_from_the_points():
    s = Session()
    assert s.plan is None
    s.set_target([0, 0, 50])
    assert s.plan is None
    s.set_entry([0, 0, 0])
    assert s.plan == Plan([0, 0, 50], [0, 0, 0])
    assert s.plan.length_mm == pytest.approx(50)
    s.set_plan(None)
    assert s.target_lps is None and s.entry_lps is None


def test_points_are_read_only_and_validated():
    s = Session()
    s.set_target([1, 2, 3])
    with pytest.raises(ValueError):
        s.target_lps[0] = 5
    with pytest.raises(InputError, match="target"):
        s.set_target([1, 2])
    with pytest.raises(InputError, match="robot position"):
        s.set_robot_position(np.eye(3))


def test_reentrant_change_is_queued_not_nested():
    s = Session()
    order = []

    def clamp_target(field, value):
        order.append(("clamp sees", field, None if value is None else float(value[2])))
        if value is not None and value[2] > 100:
            s.set_target([value[0], value[1], 100.0])  # nested change
        order.append(("clamp done", field))

    def observer(field, value):
        order.append(("observer sees", field, None if value is None else float(value[2])))

    s.subscribe(clamp_target, ["target_lps"])
    s.subscribe(observer, ["target_lps"])
    s.set_target([0, 0, 150])
    assert order == [
        ("clamp sees", "target_lps", 150.0),
        ("clamp done", "target_lps"),
        ("observer sees", "target_lps", 150.0),
        ("clamp sees", "target_lps", 100.0),
        ("clamp done", "target_lps"),
        ("observer sees", "target_lps", 100.0),
    ]
    assert s.target_lps[2] == 100.0


def test_widget_echo_does_not_loop():
    """A widget that writes back the value it was given stops after one round."""
    s = Session()
    calls = []

    def widget(field, value):
        calls.append(field)
        s.set_slice_point(value)  # echo

    s.subscribe(widget, ["slice_point_lps"])
    s.set_slice_point([1, 2, 3])
    assert calls == ["slice_point_lps"]


def test_failing_subscriber_does_not_stop_the_others(caplog):
    s = Session()
    seen = []

    def broken(field, value):
        raise RuntimeError("widget bug")

    s.subscribe(broken)
    s.subscribe(lambda f, v: seen.append(f))
    s.set_robot_phase("START_UP")
    assert seen == ["robot_phase"]
    assert "widget bug" in caplog.text


def test_unsubscribe_and_unknown_fields():
    s = Session()
    seen = []
    unsubscribe = s.subscribe(lambda f, v: seen.append(f))
    s.set_robot_phase("PLANNING")
    unsubscribe()
    s.set_robot_phase("TARGETING")
    assert seen == ["robot_phase"]
    with pytest.raises(InputError):
        s.subscribe(lambda f, v: None, ["nope"])
    with pytest.raises(InputError):
        s.get("nope")


def test_volume_moves_the_slice_point_to_its_centre_and_unload_clears():
    s = Session()
    vol = make_volume()
    assert volume_grid(vol)[1] == (30, 40, 20)
    s.set_volume(vol, "phantom")
    np.testing.assert_allclose(s.slice_point_lps, [14.5, 19.5, 19.0])
    assert s.volume_name == "phantom"
    s.set_volume(None)
    assert s.slice_point_lps is None and s.volume_name == ""


def test_plan_warnings_use_the_volume_and_the_verdict():
    s = Session()
    s.set_volume(make_volume())
    s.set_target([10, 10, 20])
    s.set_entry([10, 10, 2])
    assert s.plan_warnings() == ()
    s.set_robot_verdict(RobotVerdict(False, "outside workspace"))
    assert [w.code for w in s.plan_warnings()] == ["unreachable"]
    s.set_entry([10, 10, -30])  # a new plan forgets the old verdict
    assert s.robot_verdict is None
    assert [w.code for w in s.plan_warnings()] == ["outside_volume"]


def test_links_phase_position_and_log():
    s = Session()
    fields = []
    s.subscribe(lambda f, v: fields.append(f))
    s.set_robot_link(LinkStatus(LinkState.CONNECTED, "127.0.0.1", 18936))
    assert s.robot_link.label == "connected 127.0.0.1:18936"
    s.set_robot_phase("TARGETING")
    pose = np.eye(4)
    pose[:3, 3] = [0, 0, 40]
    s.set_target([0, 0, 50])
    s.set_robot_position(pose)
    assert s.distance_to_target_mm() == pytest.approx(10)
    entry = s.add_log("robot", "sent", "CMD_1 TARGETING")
    assert s.log[-1] is entry and len(entry.clock) == 12
    s.set_robot_link(LinkStatus(LinkState.DISCONNECTED))
    assert s.robot_phase == "UNDEFINED"
    assert fields == [
        "robot_link",
        "robot_phase",
        "target_lps",
        "robot_position_lps",
        "log",
        "robot_link",
        "robot_phase",
    ]
    s.add_tracking_result({"tip": np.zeros(3)})
    s.add_tracking_result({"tip": np.ones(3)})
    assert len(s.tracking) == 2
    s.clear_tracking()
    assert s.tracking == ()


def test_insertion_depth_is_observed_and_cleared():
    s = Session()
    seen = []
    s.subscribe(lambda f, v: seen.append((f, v)), ["insertion_depth_mm"])
    assert s.insertion_depth_mm is None
    s.set_insertion_depth(12)
    s.set_insertion_depth(12.0)  # same value: no notification
    assert s.insertion_depth_mm == 12.0 and isinstance(s.insertion_depth_mm, float)
    s.set_insertion_depth(None)
    assert seen == [("insertion_depth_mm", 12.0), ("insertion_depth_mm", None)]


def test_volume_box_ras_of_an_oblique_volume():
    assert volume_box_ras(None) is None
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    ijk_to_lps = np.array(
        [
            [c, -s, 0.0, 10.0],
            [s, c, 0.0, -20.0],
            [0.0, 0.0, 2.0, 5.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    vol = Volume(np.zeros((20, 40, 30), np.float32), ijk_to_lps)  # i: 0..29, j: 0..39, k: 0..19
    low, high = volume_box_ras(vol)
    # LPS x = 10 + c i - s j, y = -20 + s i + c j, z = 5 + 2 k; RAS = (-x, -y, z)
    np.testing.assert_allclose(low, [-(10.0 + 29 * c), -(-20.0 + 29 * s + 39 * c), 5.0])
    np.testing.assert_allclose(high, [-(10.0 - 39 * s), 20.0, 43.0])
    np.testing.assert_allclose(high, [9.5, 20.0, 43.0])
