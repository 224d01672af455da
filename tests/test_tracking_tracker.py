"""NeedleTracker end to end on seeded synthetic frames, odd frames, plane changes, and the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracking_frames import NeedleSpec, background, make_sequence, paint_needle

from navapp import cli
from navapp.geometry import PlaneGeometry
from navapp.sequence import Frame, read_results
from navapp.tracking import NeedleTracker, TipSource, TrackStatus, track_sequence

ERRORS = dict(entry_error_mm=(0.8, -0.6), angle_error_deg=3.0, depth_bias_mm=1.5)


def _run(frames, kin):
    tracker = NeedleTracker(kin)
    return [tracker.step(f) for f in frames]


def _errors(results, tips):
    return np.array([np.linalg.norm(r.tip_lps - t) for r, t in zip(results, tips, strict=True)])


@pytest.mark.parametrize("curved", [False, True])
def test_tracks_a_needle_despite_kinematic_errors(curved):
    errors = dict(ERRORS, **({"radius_error": 0.15} if curved else {}))
    frames, kin, tips, _spec, g = make_sequence(seed=11, n=30, curved=curved, **errors)
    results = _run(frames, kin)
    assert all(r.status is TrackStatus.TRACKED for r in results)
    err = _errors(results, tips)
    # the robot alone is off by about 2 mm (1.5 mm depth bias, 1 mm entry, 3 degrees)
    assert float(np.sqrt(np.mean(err[-15:] ** 2))) < 0.4
    assert float(np.max(err)) < 2.5
    assert results[-1].tip_source is not TipSource.KINEMATICS
    # every reported tip lies in the frame's plane and matches its pixel position
    r = results[-1]
    assert np.allclose(g.pixel_to_patient(r.tip_pixel)[0], r.tip_lps, atol=1e-6)
    assert np.linalg.norm(r.direction_lps) == pytest.approx(1.0)
    assert r.model.kind == ("arc" if curved else "line")
    assert r.detection is not None and r.prediction is not None and r.time_ms > 0


def test_results_do_not_depend_on_the_value_scale():
    frames8, kin, _tips, _s, _g = make_sequence(seed=12, n=15, scale=(255.0 / 4095.0, 0.0))
    frames12, _k, _t, _s2, _g2 = make_sequence(seed=12, n=15, scale=(0.173, -25.0))
    a, b = _run(frames8, kin), _run(frames12, kin)
    assert [r.status for r in a] == [r.status for r in b]
    assert max(np.linalg.norm(x.tip_lps - y.tip_lps) for x, y in zip(a, b, strict=True)) < 0.05


def test_black_white_and_needle_free_frames_are_never_tracked():
    frames, kin, tips, _spec, g = make_sequence(seed=13, n=24)
    rng = np.random.default_rng(0)
    odd = {
        8: np.zeros(g.shape, np.float32),
        9: np.full(g.shape, 4095.0, np.float32),
        10: background(rng, g.shape),  # tissue, no needle
        11: np.full(g.shape, np.nan, np.float32),  # corrupt pixels
    }
    frames = [
        Frame(odd[i], g, instance=f.instance) if i in odd else f for i, f in enumerate(frames)
    ]
    results = _run(frames, kin)
    for i in odd:
        assert results[i].status is not TrackStatus.TRACKED
        if results[i].status is TrackStatus.PREDICTED:
            assert results[i].tip_lps is not None and np.all(np.isfinite(results[i].tip_lps))
    later = [r for i, r in enumerate(results) if i > 12]
    assert all(r.status is TrackStatus.TRACKED for r in later)  # it picks the needle up again
    assert float(np.max(_errors(results, tips)[13:])) < 1.0


def test_one_wrong_detection_does_not_drag_the_estimate():
    frames, kin, tips, spec, g = make_sequence(seed=14, n=20)
    # frame 12: only a dark line 1.5 mm beside the needle's path, turned by 2 degrees
    # (inside the ROI, so it is detected, but far outside what the filter expects)
    rng = np.random.default_rng(1)
    shifted = NeedleSpec(
        entry=(
            spec.entry[0] - 3.0 * math.sin(spec.angle),
            spec.entry[1] + 3.0 * math.cos(spec.angle),
        ),
        angle=spec.angle + math.radians(2.0),
    )
    length = 60.0 + 2.0 * 12
    frames[12] = Frame(paint_needle(background(rng, g.shape), shifted, length), g, instance=13)
    results = _run(frames, kin)
    assert results[12].status is TrackStatus.PREDICTED
    assert results[12].detection is not None  # it was seen, and rejected by the gate
    err = _errors(results, tips)
    assert err[12] < 1.5 and err[13] < 0.6


def test_frames_may_change_size_and_plane():
    frames, kin, tips, spec, g = make_sequence(seed=15, n=24)
    out = []
    for i, f in enumerate(frames):
        if 8 <= i < 16:  # a smaller crop of the same plane, another origin
            r0, c0 = 20, 10
            g2 = PlaneGeometry(
                g.pixel_to_patient([c0, r0])[0],
                g.row_direction,
                g.column_direction,
                g.pixel_spacing,
                g.rows - 40,
                g.columns - 30,
            )
            out.append(
                Frame(f.pixels[r0 : r0 + g2.rows, c0 : c0 + g2.columns], g2, instance=f.instance)
            )
        elif i >= 16:  # a plane turned 30 degrees about the needle, finer pixels, new tissue
            out.append(_turned_frame(f, spec, g, i))
        else:
            out.append(f)
    results = _run(out, kin)
    assert all(r.status is TrackStatus.TRACKED for r in results)
    err = _errors(results, tips)
    assert float(np.max(err[8:])) < 0.8


def _turned_frame(frame, spec, g, i):
    import cv2

    entry = g.pixel_to_patient(spec.entry)[0]
    axis = g.plane_direction_to_patient([math.cos(spec.angle), math.sin(spec.angle)])[0]
    rot, _ = cv2.Rodrigues((axis * math.radians(30.0)).reshape(3, 1))
    spacing = 0.4
    g2 = PlaneGeometry(
        entry - rot @ g.row_direction * 30 * spacing - rot @ g.column_direction * 40 * spacing,
        rot @ g.row_direction,
        rot @ g.column_direction,
        (spacing, spacing),
        300,
        300,
    )
    e2 = g2.patient_to_pixel(entry)[0][0]
    spec2 = NeedleSpec(entry=(float(e2[0]), float(e2[1])), angle=spec.angle)
    length = (60.0 + 2.0 * i) * 0.5 / spacing
    img = paint_needle(background(np.random.default_rng(i), g2.shape), spec2, length, width_px=6.0)
    return Frame(img, g2, instance=frame.instance)


# ------------------------------------------------------------------------- CLI
@pytest.fixture
def with_track_command(monkeypatch):
    if "navapp.commands.track" not in cli.COMMAND_MODULES:
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "navapp.commands.track"))


def test_navapp_track_writes_the_results_csv(tmp_path, with_track_command, capsys):
    from navapp.tracking.simulator import SimulationConfig, simulate_sequence

    seq_dir = simulate_sequence(SimulationConfig(frames=8)).write(tmp_path / "seq")
    out = tmp_path / "results.csv"
    assert cli.main(["track", str(seq_dir), "--out", str(out)]) == 0
    rows = read_results(out)
    assert [r.instance for r in rows] == list(range(1, 9))
    assert all(r.status == "tracked" for r in rows)
    assert "wrote" in capsys.readouterr().out
    from navapp.sequence import TrackingSequence

    again = track_sequence(TrackingSequence.open(seq_dir))
    assert np.allclose(again[-1].tip_lps, rows[-1].tip_lps, atol=1e-4)


def test_navapp_track_bad_input_is_one_line_and_exit_2(tmp_path, with_track_command, capsys):
    assert cli.main(["track", str(tmp_path / "nope"), "--out", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]
    (tmp_path / "bad" / "frames").mkdir(parents=True)
    (tmp_path / "bad" / "kinematics.json").write_text('{"format": "navapp-kinematics/1"}')
    assert cli.main(["track", str(tmp_path / "bad"), "--out", str(tmp_path / "r.csv")]) == 2
    assert "coordinates" in capsys.readouterr().err
