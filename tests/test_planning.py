"""navapp.planning: path geometry, target transform, angles, warnings, Markups JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from navapp.errors import InputError
from navapp.geometry import is_rigid, lps_to_ras
from navapp.planning import (
    MARKUPS_SCHEMA,
    Plan,
    RobotVerdict,
    check_plan,
    demo_calibration_ras,
    demo_plan,
    load_plan,
    manual_target_pose,
    plan_from_markups,
    plan_to_markups,
    point_inside_volume,
    save_plan,
)


def test_length_direction_and_ras_views():
    plan = Plan(target_lps=[10.0, 20.0, 30.0], entry_lps=[10.0, 20.0, -10.0])
    assert plan.length_mm == pytest.approx(40.0)
    np.testing.assert_allclose(plan.direction_lps, [0, 0, 1])
    np.testing.assert_allclose(plan.target_ras, [-10, -20, 30])
    np.testing.assert_allclose(plan.point_at_depth(10.0), [10, 20, 0])
    again = Plan.from_ras(plan.target_ras, plan.entry_ras)
    assert again == plan


def test_arrays_are_read_only_and_plan_is_frozen():
    plan = Plan([1, 2, 3], [4, 5, 6])
    with pytest.raises(ValueError):
        plan.target_lps[0] = 0
    with pytest.raises(AttributeError):
        plan.target_lps = np.zeros(3)


def test_bad_points_raise_input_error():
    with pytest.raises(InputError, match="target"):
        Plan([1, 2], [0, 0, 0])
    with pytest.raises(InputError, match="entry"):
        Plan([1, 2, 3], [0, float("nan"), 0])
    with pytest.raises(InputError, match="no direction"):
        _ = Plan([1, 2, 3], [1, 2, 3]).direction_lps


def test_target_transform_is_rigid_with_z_along_path_and_deterministic():
    rng = np.random.default_rng(5)
    for _ in range(20):
        target, entry = rng.normal(scale=50, size=(2, 3))
        plan = Plan(target, entry)
        m = plan.target_transform_lps()
        assert is_rigid(m)
        np.testing.assert_allclose(m[:3, 3], target)
        np.testing.assert_allclose(m[:3, 2], (target - entry) / np.linalg.norm(target - entry))
        np.testing.assert_array_equal(m, Plan(target, entry).target_transform_lps())
        ras = plan.target_transform_ras()
        np.testing.assert_allclose(ras[:3, 3], lps_to_ras(target))
        np.testing.assert_allclose(ras[:3, 2], lps_to_ras(m[:3, 2]))


def test_angles_relative_to_default_insertion_axis():
    # Default robot frame: x = Right, y = Anterior, insertion z = Superior.
    straight = Plan.from_ras([0, 0, 50], [0, 0, 0])
    a = straight.angles()
    assert a.total_deg == pytest.approx(0.0)
    assert a.horizontal_deg == pytest.approx(0.0)
    assert a.vertical_deg == pytest.approx(0.0)
    tilted = Plan.from_ras([10, 0, 10], [0, 0, 0])  # 45 deg towards Right
    a = tilted.angles()
    assert a.total_deg == pytest.approx(45.0)
    assert a.horizontal_deg == pytest.approx(45.0)
    assert a.vertical_deg == pytest.approx(0.0)
    up = Plan.from_ras([0, 10 * math.tan(math.radians(30)), 10], [0, 0, 0])
    assert up.angles().vertical_deg == pytest.approx(30.0)
    assert up.angles().horizontal_deg == pytest.approx(0.0)


def test_angles_follow_a_calibration():
    # Robot rotated so its insertion axis points along patient Anterior (LPS -y).
    axes = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    assert np.allclose(np.cross(axes[:, 0], axes[:, 1]), axes[:, 2])
    plan = Plan(target_lps=[0, 0, 0], entry_lps=-axes[:, 2] * 30)
    assert plan.angles(axes).total_deg == pytest.approx(0.0, abs=1e-9)
    calib = np.eye(4)
    calib[:3, :3] = axes
    assert plan.angles(calib).total_deg == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InputError):
        plan.angles(np.eye(2))


def test_check_plan_warnings():
    affine = np.diag([2.0, 2.0, 3.0, 1.0])  # 2 x 2 x 3 mm voxels, origin at 0
    shape = (50, 50, 20)  # grid spans -1..99, -1..99, -1.5..58.5 mm
    good = Plan([50, 50, 30], [50, 50, 5])
    assert check_plan(good, ijk_to_lps=affine, shape_ijk=shape) == ()
    close = Plan([50, 50, 30], [50, 50, 28])
    assert [w.code for w in check_plan(close, ijk_to_lps=affine, shape_ijk=shape)] == ["too_close"]
    outside = Plan([50, 50, 30], [50, 50, -20])
    (w,) = check_plan(outside, ijk_to_lps=affine, shape_ijk=shape)
    assert w.code == "outside_volume" and "entry" in w.message
    refused = RobotVerdict(reachable=False, reason="outside workspace")
    codes = [w.code for w in check_plan(close, verdict=refused)]
    assert codes == ["too_close", "unreachable"]
    assert check_plan(good, verdict=RobotVerdict(reachable=True)) == ()
    with pytest.raises(InputError):
        check_plan(good, ijk_to_lps=affine)


def test_point_inside_volume_with_oblique_affine():
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    affine = np.eye(4)
    affine[:3, :3] = rot
    affine[:3, 3] = [100, 0, 0]
    shape = (10, 20, 5)
    # voxel (9, 19, 4) -> LPS (100 - 19, 9, 4)
    assert point_inside_volume([81, 9, 4], affine, shape)
    assert not point_inside_volume([79, 9, 4], affine, shape)


def test_markups_round_trip(tmp_path):
    plan = Plan([12.5, -30.25, 48.0], [40.0, 10.0, -5.5])
    path = save_plan(tmp_path / "plan.mrk.json", plan)
    doc = json.loads(path.read_text())
    assert doc["@schema"] == MARKUPS_SCHEMA
    node = doc["markups"][0]
    assert node["type"] == "Fiducial" and node["coordinateSystem"] == "LPS"
    assert node["coordinateUnits"] == "mm" and node["name"] == "Plan"
    labels = [p["label"] for p in node["controlPoints"]]
    assert labels == ["Target", "Entry"]
    for p in node["controlPoints"]:
        assert set(p) >= {
            "id",
            "label",
            "position",
            "orientation",
            "selected",
            "locked",
            "visibility",
            "positionStatus",
        }
        assert p["positionStatus"] == "defined"
        assert len(p["orientation"]) == 9
    assert load_plan(path) == plan


def test_markups_in_ras_is_converted():
    doc = plan_to_markups(Plan([1, 2, 3], [4, 5, 6]))
    node = doc["markups"][0]
    node["coordinateSystem"] = "RAS"
    for p in node["controlPoints"]:
        p["position"] = [-p["position"][0], -p["position"][1], p["position"][2]]
    assert plan_from_markups(doc) == Plan([1, 2, 3], [4, 5, 6])


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d.pop("@schema"), "@schema"),
        (lambda d: d.update(markups=[]), "markups"),
        (lambda d: d["markups"][0].pop("controlPoints"), "controlPoints"),
        (lambda d: d["markups"][0].update(coordinateSystem="XYZ"), "coordinateSystem"),
        (
            lambda d: d["markups"][0]["controlPoints"][0].update(position=[1, 2]),
            "controlPoints[0].position",
        ),
        (
            lambda d: d["markups"][0]["controlPoints"][1].update(position="a"),
            "controlPoints[1].position",
        ),
        (
            lambda d: d["markups"][0]["controlPoints"][1].pop("position"),
            "controlPoints[1].position",
        ),
        (lambda d: d["markups"][0]["controlPoints"][1].update(label="F-2"), "'Entry'"),
        (
            lambda d: d["markups"][0]["controlPoints"][0].update(positionStatus="undefined"),
            "positionStatus",
        ),
        (lambda d: d["markups"][0]["controlPoints"][0].update(label=7), "label"),
    ],
)
def test_malformed_markups_name_the_field(mutate, needle):
    doc = plan_to_markups(Plan([1, 2, 3], [4, 5, 6]))
    mutate(doc)
    with pytest.raises(InputError) as info:
        plan_from_markups(doc, "plan.mrk.json")
    assert needle in str(info.value)
    assert "plan.mrk.json" in str(info.value)


def test_load_plan_bad_files(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        load_plan(tmp_path / "missing.mrk.json")
    bad = tmp_path / "bad.mrk.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_plan(bad)
    binary = tmp_path / "bin.mrk.json"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InputError):
        load_plan(binary)


def test_manual_target_pose_follows_an_oblique_plan_or_the_insertion_axis():
    plan = Plan(target_lps=[12.0, -8.0, 35.0], entry_lps=[30.0, 4.0, -10.0])
    pose = manual_target_pose([1.0, 2.0, 3.0], plan)
    assert is_rigid(pose)
    np.testing.assert_array_equal(pose[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(pose[:3, :3], plan.target_transform_lps()[:3, :3])
    np.testing.assert_allclose(pose[:3, 2], plan.direction_lps, atol=1e-12)

    # no plan: z along the default insertion axis (LPS +z = Superior)
    pose = manual_target_pose([1.0, 2.0, 3.0])
    assert is_rigid(pose)
    np.testing.assert_allclose(pose[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    # a degenerate plan counts as none; a tilted calibration gives its z column
    tilt = math.radians(20.0)
    calibration = np.eye(4)
    calibration[:3, :3] = [
        [1.0, 0.0, 0.0],
        [0.0, math.cos(tilt), -math.sin(tilt)],
        [0.0, math.sin(tilt), math.cos(tilt)],
    ]
    calibration[:3, 3] = [5.0, 5.0, 5.0]
    same = Plan(target_lps=[1.0, 1.0, 1.0], entry_lps=[1.0, 1.0, 1.0])
    pose = manual_target_pose([-4.0, 0.5, 60.0], same, calibration)
    assert is_rigid(pose)
    np.testing.assert_allclose(pose[:3, 2], [0.0, -math.sin(tilt), math.cos(tilt)], atol=1e-12)
    np.testing.assert_array_equal(pose[:3, 3], [-4.0, 0.5, 60.0])
    with pytest.raises(InputError):
        manual_target_pose([1.0, 2.0])
    with pytest.raises(InputError):
        manual_target_pose([1.0, 2.0, 3.0], None, np.eye(2))


def test_demo_plan_and_calibration_numbers():
    box = np.array([[-100.0, -100.0, -100.0], [100.0, 100.0, 100.0]])
    plan = demo_plan([1.0, 2.0, 3.0], box)
    np.testing.assert_allclose(plan.target_lps, [-9.0, 8.0, 7.0])
    np.testing.assert_allclose(plan.entry_lps, [-15.0, 8.0, -38.0])
    assert plan.length_mm == pytest.approx(math.hypot(6.0, 45.0))
    assert plan.angles().total_deg == pytest.approx(math.degrees(math.atan2(6.0, 45.0)))
    # a small volume clips both points into its box
    clipped = demo_plan([0.0, 0.0, 0.0], np.array([[-12.0, -5.0, -20.0], [12.0, 5.0, 20.0]]))
    np.testing.assert_allclose(clipped.target_lps, [-10.0, 5.0, 4.0])
    np.testing.assert_allclose(clipped.entry_lps, [-12.0, 5.0, -20.0])
    with pytest.raises(InputError):
        demo_plan([0.0, 0.0, 0.0], np.zeros((0, 3)))

    calibration = demo_calibration_ras(plan)
    assert is_rigid(calibration)
    np.testing.assert_array_equal(calibration[:3, :3], np.eye(3))
    # origin: the target in RAS, 25 mm below the entry along S
    np.testing.assert_allclose(calibration[:3, 3], [9.0, -8.0, -38.0 - 25.0])
    np.testing.assert_allclose(demo_calibration_ras(plan, 10.0)[:3, 3], [9.0, -8.0, -48.0])
    np.testing.assert_array_equal(demo_calibration_ras(None), np.eye(4))
