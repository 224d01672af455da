"""navapp-sequence/1: DICOM frames with oblique geometry, kinematics, truth, results.csv."""

import json

import numpy as np
import pytest

from navapp.geometry import PlaneGeometry, orthonormal_frame
from navapp.sequence import (
    Curvature,
    Frame,
    KinematicFrame,
    Kinematics,
    ResultRow,
    SequenceError,
    TrackingSequence,
    Truth,
    TruthFrame,
    read_dicom_frame,
    read_results,
    write_results,
    write_sequence,
)


def oblique_geometry(rows=30, columns=40):
    rot = orthonormal_frame([0.2, 0.3, 0.93], hint=[1, 0.4, 0])
    return PlaneGeometry([10.0, -5.0, 3.0], rot[:, 0], rot[:, 1], (0.5, 0.352), rows, columns)


def make_kinematics(instances, curved=False):
    curv = Curvature(300.0, np.array([0.0, 1.0, 0.0])) if curved else None
    return Kinematics(
        np.array([1.0, 2.0, 3.0]),
        np.array([1.0, 0.0, 0.0]),
        1.2,
        curv,
        tuple(KinematicFrame(i, 10.0 + i, float(i)) for i in instances),
    )


def test_sequence_round_trip_with_rescale_and_shuffled_file_order(tmp_path):
    g = oblique_geometry()
    rng = np.random.default_rng(0)
    frames = [
        Frame(rng.uniform(0, 3000, g.shape).astype(np.float32), g, instance=i) for i in (3, 1, 2)
    ]
    truth = Truth(
        tuple(
            TruthFrame(i, np.array([i, 0.0, 0.0]), np.array([0, 0, 1.0]), i != 2) for i in (1, 2, 3)
        )
    )
    write_sequence(
        tmp_path / "seq",
        frames,
        make_kinematics([1, 2, 3], curved=True),
        truth,
        bits_stored=12,
        rescale_slope=0.75,
        rescale_intercept=-10.0,
    )
    # file names carry no meaning: rename so that name order differs from instance order
    files = sorted((tmp_path / "seq" / "frames").iterdir())
    for k, f in enumerate(files):
        f.rename(f.with_name(f"z{9 - k}.dcm"))
    seq = TrackingSequence.open(tmp_path / "seq")
    assert seq.instances == [1, 2, 3]
    got = list(seq.frames())
    by_inst = {f.instance: f for f in frames}
    for f in got:
        src = by_inst[f.instance]
        assert np.allclose(f.geometry.origin, g.origin)
        assert np.allclose(f.geometry.row_direction, g.row_direction, atol=1e-7)
        assert (
            np.max(np.abs(f.pixels - np.clip(src.pixels, -10, 0.75 * 4095 - 10))) <= 0.75 / 2 + 1e-3
        )
    assert seq.kinematics.curvature.radius_mm == 300.0
    assert seq.truth.by_instance()[2].visible is False


def test_kinematics_errors_name_the_field(tmp_path):
    g = oblique_geometry(4, 4)
    write_sequence(tmp_path / "s", [Frame(np.zeros(g.shape), g, instance=1)], make_kinematics([1]))
    path = tmp_path / "s" / "kinematics.json"
    data = json.loads(path.read_text())
    for mutate, needle in [
        (lambda d: d.pop("entry_point"), "'entry_point'"),
        (lambda d: d.update(direction=[0, 0, 2]), "'direction'"),
        (lambda d: d.update(frames=[{"instance": 1}]), "insertion_depth_mm"),
        (lambda d: d.update(needle_diameter_mm="wide"), "needle_diameter_mm"),
        (lambda d: d.update(coordinates="RAS"), "'coordinates'"),
    ]:
        bad = json.loads(json.dumps(data))
        mutate(bad)
        path.write_text(json.dumps(bad))
        with pytest.raises(SequenceError, match=needle):
            TrackingSequence.open(tmp_path / "s")
    path.write_text("{not json")
    with pytest.raises(SequenceError, match="not valid JSON"):
        TrackingSequence.open(tmp_path / "s")


def test_non_dicom_and_geometry_free_files_are_named(tmp_path):
    bad = tmp_path / "x.dcm"
    bad.write_bytes(b"hello")
    with pytest.raises(SequenceError, match=r"x\.dcm"):
        read_dicom_frame(bad)
    import pydicom
    from pydicom.data import get_testdata_file

    ds = pydicom.dcmread(get_testdata_file("MR_small.dcm"))
    del ds.ImageOrientationPatient
    p = tmp_path / "noiop.dcm"
    ds.save_as(p)
    with pytest.raises(SequenceError, match="ImageOrientationPatient"):
        read_dicom_frame(p)


def test_real_pydicom_mr_file_reads_with_geometry():
    from pydicom.data import get_testdata_file

    f = read_dicom_frame(get_testdata_file("MR_small.dcm"))
    assert f.pixels.shape == (64, 64) and f.pixels.dtype == np.float32
    assert np.isclose(np.linalg.norm(f.geometry.normal), 1.0)


def test_results_csv_round_trip_and_header(tmp_path):
    rows = [
        ResultRow(
            1, "tracked", np.array([1.0, 2, 3]), np.array([4.5, 6.25]), np.array([0, 0, 1.0]), 1.5
        ),
        ResultRow(2, "lost", None, None, None, 0.7),
    ]
    p = write_results(tmp_path / "r.csv", rows)
    assert p.read_text().splitlines()[0] == (
        "instance,status,tip_x,tip_y,tip_z,tip_col,tip_row,dir_x,dir_y,dir_z,time_ms"
    )
    back = read_results(p)
    assert back[0].status == "tracked" and np.allclose(back[0].tip_pixel, [4.5, 6.25])
    assert back[1].tip_lps is None
    with pytest.raises(SequenceError):
        ResultRow(3, "predicted", None, None, None, 1.0)
