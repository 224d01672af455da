"""Void-tip calibration: the engine's sign convention, refusals, files, and the CLI end to end.

Small simulated phantom runs (256x256 frames, 60 frames, wide void with noise) whose
void ends a known distance past (+1.5 mm) or short of (-0.5 mm) the real tip.
"""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from navapp.cli import main
from navapp.errors import InputError
from navapp.sequence import TrackingSequence
from navapp.tracking.calibration import (
    CALIBRATED_OFFSET_SIGMA_FLOOR_MM,
    CALIBRATION_FORMAT,
    SequenceCalibration,
    StoredCalibration,
    VoidTipCalibration,
    along_tip_errors,
    calibrate_void_tip_offset,
    fit_robot_depth_scale,
    format_calibration,
    parse_tip_offset,
    read_calibration,
    read_calibration_file,
    write_calibration,
)
from navapp.tracking.evaluation import evaluate
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig, track_sequence

SMALL = dict(artifact=True, noise_fraction=0.05, seed=3, frames=60, columns=256, rows=256)


def _phantom(folder, offset_mm, **changes):
    cfg = SimulationConfig(**{**SMALL, "void_tip_offset_mm": offset_mm, **changes})
    return TrackingSequence.open(simulate_sequence(cfg).write(folder))


@pytest.fixture(scope="module")
def past(tmp_path_factory):
    """The void ends 1.5 mm past the real tip."""
    return _phantom(tmp_path_factory.mktemp("calib") / "past", 1.5)


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """The void ends 0.5 mm short of the real tip."""
    return _phantom(tmp_path_factory.mktemp("calib") / "short", -0.5)


@pytest.fixture(scope="module")
def calibrations(past, short):
    return {1.5: calibrate_void_tip_offset([past]), -0.5: calibrate_void_tip_offset([short])}


@pytest.mark.parametrize("true_offset", [1.5, -0.5])
def test_calibration_recovers_the_simulated_offset_with_its_sign(calibrations, true_offset):
    cal = calibrations[true_offset]
    # measured: +1.596 and -0.453 (the end detector adds its own ~0.05-0.1 mm)
    assert cal.void_tip_offset_mm == pytest.approx(true_offset, abs=0.2)
    assert cal.frames_used >= 40 and cal.sequences[0].frames_total == 60
    assert cal.ci95_mm[0] <= cal.void_tip_offset_mm <= cal.ci95_mm[1]
    assert 0.0 < cal.spread_mm < 0.5
    # tracked with the estimate, the image-placed tips have no bias left
    assert cal.residual_frames >= 40
    assert abs(cal.residual_bias_mm) < 0.1


@pytest.mark.parametrize("true_offset", [1.5, -0.5])
def test_tracking_with_the_calibrated_offset_removes_the_bias(
    past, short, calibrations, true_offset
):
    seq = past if true_offset > 0 else short
    before = evaluate(seq, track_sequence(seq))
    after = evaluate(seq, track_sequence(seq, calibrations[true_offset].tracker_config()))
    # the uncalibrated bias has the offset's sign
    assert np.sign(before.tip_along_mean_mm) == np.sign(true_offset)
    assert abs(after.tip_along_mean_mm) < 0.35 * abs(before.tip_along_mean_mm)
    assert after.tip_rmse_mm < before.tip_rmse_mm
    assert after.tip_rmse_mm < 0.35  # measured 0.25 (+1.5) and 0.27 (-0.5)


def test_a_run_already_calibrated_measures_the_remainder(past, calibrations):
    """Estimate = the run's own offset + its residual: the same answer from any start."""
    cal = calibrate_void_tip_offset([past], config=TrackerConfig(void_tip_offset_mm=1.0))
    assert cal.base_offset_mm == 1.0
    assert cal.void_tip_offset_mm == pytest.approx(calibrations[1.5].void_tip_offset_mm, abs=0.1)


def test_errors_come_only_from_tracked_frames_placed_by_the_image(past):
    results = track_sequence(past)
    errors, total = along_tip_errors(past, results)
    image_tracked = [
        r for r in results if r.status.value == "tracked" and r.tip_source.value != "kinematics"
    ]
    assert total == 60 and len(errors) == len(image_tracked) > 0
    # the first frames, before the void's end is confirmed, are placed by the robot
    assert results[0].tip_source.value == "kinematics"


def test_several_sequences_pool_their_frames(past, tmp_path):
    other = _phantom(tmp_path / "other", 1.5, seed=5)
    cal = calibrate_void_tip_offset([past, other], verify=False)
    assert len(cal.sequences) == 2
    assert cal.frames_used == sum(s.frames_used for s in cal.sequences)
    assert cal.void_tip_offset_mm == pytest.approx(1.5, abs=0.2)
    assert cal.residual_bias_mm is None
    assert str(other.folder) in format_calibration(cal)


def _calibration(ci95, medians):
    parts = tuple(SequenceCalibration(f"seq{i}", 220, 180, m) for i, m in enumerate(medians))
    return VoidTipCalibration(-0.4, 0.2, ci95, 180 * len(medians), 0.0, 20, parts)


def test_the_offsets_standard_error_for_the_trackers_intervals():
    # one sequence: the bootstrap interval alone, at least the floor
    wide = _calibration((-0.596, -0.204), [-0.4])  # half width 0.196: 1.96 x 0.1
    assert wide.offset_sigma_mm == pytest.approx(0.1, abs=1e-5)
    wider = _calibration((-0.792, -0.008), [-0.4])
    assert wider.offset_sigma_mm == pytest.approx(0.2, abs=1e-5)
    narrow = _calibration((-0.45, -0.35), [-0.4])
    assert narrow.offset_sigma_mm == CALIBRATED_OFFSET_SIGMA_FLOOR_MM
    # several: the spread of their medians adds in quadrature (sd 0.3 here)
    spread = _calibration((-0.792, -0.008), [-0.7, -0.4, -0.1])
    assert spread.offset_sigma_mm == pytest.approx(np.hypot(0.2, 0.3), abs=1e-5)
    config = spread.tracker_config()
    assert config.void_tip_offset_mm == -0.4
    assert config.void_tip_offset_sigma_mm == pytest.approx(spread.offset_sigma_mm)
    assert "standard error given to the tracker's intervals: 0.361 mm" in format_calibration(spread)


def test_refuses_a_sequence_without_truth(past, tmp_path):
    folder = tmp_path / "no_truth"
    shutil.copytree(past.folder, folder)
    (folder / "truth.json").unlink()
    with pytest.raises(InputError, match=r"no truth\.json"):
        calibrate_void_tip_offset([TrackingSequence.open(folder)])
    with pytest.raises(InputError, match=r"no truth\.json"):  # even after a good one
        calibrate_void_tip_offset([past, TrackingSequence.open(folder)])


def test_refuses_when_too_few_frames_qualify(past, tmp_path):
    # the thesis protocol over 6 frames: the void's end is never confirmed
    seq = TrackingSequence.open(
        simulate_sequence(replace(SimulationConfig(), frames=6, columns=256, rows=256)).write(
            tmp_path / "short_run"
        )
    )
    with pytest.raises(InputError, match="at least 20 are needed"):
        calibrate_void_tip_offset([seq])
    with pytest.raises(InputError, match="at least 1000 are needed"):
        calibrate_void_tip_offset([past], min_frames=1000, verify=False)
    with pytest.raises(InputError, match="no sequence"):
        calibrate_void_tip_offset([])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("abc", "expected a number"),
        ("", "expected a number"),
        ("nan", "finite"),
        ("-inf", "finite"),
        ("12", "beyond"),
    ],
)
def test_parse_tip_offset_refuses_nonsense(text, message):
    with pytest.raises(InputError, match=message):
        parse_tip_offset(text)


def test_parse_tip_offset_accepts_numbers():
    assert parse_tip_offset("-0.46") == -0.46
    assert parse_tip_offset("1.5") == 1.5


def test_calibration_file_round_trip_and_bad_files(calibrations, tmp_path):
    path = write_calibration(tmp_path / "cal.json", calibrations[-0.5])
    data = json.loads(path.read_text())
    assert data["format"] == CALIBRATION_FORMAT
    assert data["frames_used"] == calibrations[-0.5].frames_used
    assert read_calibration(path) == calibrations[-0.5].void_tip_offset_mm
    # the phantom's robot is exact: its depth scale measures 0 to rounding
    scale = calibrations[-0.5].depth_scale.scale_error
    assert abs(scale) < 1e-9
    assert read_calibration_file(path) == StoredCalibration(
        calibrations[-0.5].void_tip_offset_mm, calibrations[-0.5].offset_sigma_mm, scale
    )
    # a file written before the standard error and the scale were stored still reads
    del data["void_tip_offset_sigma_mm"], data["robot_depth_scale_error"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    stored = read_calibration_file(old)
    assert stored == (calibrations[-0.5].void_tip_offset_mm, None, None)
    assert stored.tracker_config() == TrackerConfig(
        void_tip_offset_mm=calibrations[-0.5].void_tip_offset_mm
    )
    bad = tmp_path / "bad.json"
    for text, message in (
        ("not json", "not JSON"),
        ("[1, 2]", "JSON object"),
        ('{"void_tip_offset_mm": 0.5}', "field 'format'"),
        (f'{{"format": "{CALIBRATION_FORMAT}"}}', "missing field 'void_tip_offset_mm'"),
        (f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": NaN}}', "finite"),
        (f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": true}}', "a number"),
        (f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": 40}}', "beyond"),
        (
            f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": 0.5, '
            '"void_tip_offset_sigma_mm": -0.1}',
            "'void_tip_offset_sigma_mm': a standard error cannot be negative",
        ),
        (
            f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": 0.5, '
            '"void_tip_offset_sigma_mm": "small"}',
            "'void_tip_offset_sigma_mm': expected a number",
        ),
        (
            f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": 0.5, '
            '"robot_depth_scale_error": "2 %"}',
            "'robot_depth_scale_error': expected a number",
        ),
        (
            f'{{"format": "{CALIBRATION_FORMAT}", "void_tip_offset_mm": 0.5, '
            '"robot_depth_scale_error": 0.5}',
            r"'robot_depth_scale_error': expected a finite scale error within \+-0\.2",
        ),
    ):
        bad.write_text(text)
        with pytest.raises(InputError, match=message):
            read_calibration(bad)
    with pytest.raises(InputError, match="no such calibration file"):
        read_calibration(tmp_path / "missing.json")
    with pytest.raises(InputError, match="is a folder"):
        write_calibration(tmp_path, calibrations[-0.5])


# ------------------------------------------------------------------ robot depth scale
#: A robot whose depth alone is wrong: 4 % too much, 1 mm bias, 0.3 mm noise per frame.
ROBOT_SCALE = dict(
    kinematic_errors=True,
    entry_error_mm=0.0,
    direction_error_deg=0.0,
    radius_error_fraction=0.0,
    depth_bias_mm=1.0,
    depth_scale_error=0.04,
    depth_noise_mm=0.3,
)


@pytest.fixture(scope="module")
def scaled_robot(tmp_path_factory):
    """The void ends 0.5 mm short of the tip; the robot reports 4 % too much depth."""
    return _phantom(tmp_path_factory.mktemp("calib") / "scaled", -0.5, **ROBOT_SCALE)


def test_the_robots_depth_scale_is_measured_from_its_kinematics(scaled_robot, tmp_path):
    fit = fit_robot_depth_scale([scaled_robot])
    # 60 frames over 21.7 mm of depth: measured +0.0426 +- 0.0060 (220 frames over 77 mm
    # bring the error near 0.001)
    assert fit.scale_error == pytest.approx(0.04, abs=0.012)
    assert 0.0 < fit.sigma < 0.01
    assert abs(fit.scale_error - 0.04) < 3.0 * fit.sigma
    assert fit.residual_mm == pytest.approx(0.3, rel=0.3)  # the depth noise
    assert fit.frames_used == 60 and fit.span_mm > 20.0
    # the opposite sign; pooled with the first run, one slope for both: about 0
    other = _phantom(tmp_path / "low", -0.5, **{**ROBOT_SCALE, "depth_scale_error": -0.04})
    assert fit_robot_depth_scale([other]).scale_error == pytest.approx(-0.04, abs=0.012)
    both = fit_robot_depth_scale([scaled_robot, other])
    assert both.frames_used == 120 and abs(both.scale_error) < 0.012


def test_the_scale_fit_ignores_the_robots_shape_errors(tmp_path):
    """A curved needle whose robot also has the entry, direction and radius wrong (and no
    depth noise, to see the fit exactly): the reported depth is fitted against the true
    tip's own advance, not against where the robot thinks the tip is, so the 15 %
    radius error does not read as a scale. (Fitting the robot's tip error against its
    depth read +5.5 % here.)"""
    errors = {**ROBOT_SCALE, "entry_error_mm": 1.5, "direction_error_deg": 3.0}
    errors.update(radius_error_fraction=0.15, depth_noise_mm=0.0)
    seq = _phantom(tmp_path / "curved", -0.5, curved=True, frames=70, **errors)
    fit = fit_robot_depth_scale([seq])
    assert fit.scale_error == pytest.approx(0.04, abs=1e-4)


def test_a_short_run_measures_no_scale_and_a_broken_robot_is_refused(tmp_path):
    short_run = _phantom(tmp_path / "forty", -0.5, **{**ROBOT_SCALE, "frames": 40})
    assert fit_robot_depth_scale([short_run]) is None  # 14 mm of depth
    cal = calibrate_void_tip_offset([short_run], verify=False)
    assert cal.depth_scale is None
    assert cal.tracker_config().robot_depth_scale_error == 0.0
    assert "robot depth scale: not measured" in format_calibration(cal)
    broken = _phantom(tmp_path / "broken", -0.5, **{**ROBOT_SCALE, "depth_scale_error": 0.3})
    refused = r"the robot reports 1[23]\d\.\d % of the needle's depth, more than 20 % off"
    with pytest.raises(InputError, match=refused):
        calibrate_void_tip_offset([broken])


def test_the_tracker_divides_the_robots_scale_out(scaled_robot):
    """Before the void's end is seen the tip sits at the robot's depth: 4 % of 28 mm too
    deep, less the bias's 1 mm the scale does not explain; with the scale given, only
    the bias. The results still report the depth the robot said."""
    plain = track_sequence(scaled_robot)
    scaled = track_sequence(scaled_robot, TrackerConfig(robot_depth_scale_error=0.04))
    truth = scaled_robot.truth.by_instance()

    def along(r):
        tf = truth[r.instance]
        return float((r.tip_lps - tf.tip) @ tf.direction)

    first_plain, first_scaled = along(plain[0]), along(scaled[0])
    assert plain[0].tip_source.value == scaled[0].tip_source.value == "kinematics"
    depth = scaled_robot.kinematics.depth_at(plain[0].instance)
    assert first_plain - first_scaled == pytest.approx(depth * (1 - 1 / 1.04), abs=0.05)
    assert first_scaled == pytest.approx(1.0 / 1.04, abs=0.4)  # bias (+ depth noise)
    assert [r.insertion_depth_mm for r in scaled] == [r.insertion_depth_mm for r in plain]


def test_calibration_takes_the_scale_out_before_measuring_the_offset(scaled_robot):
    cal = calibrate_void_tip_offset([scaled_robot])
    assert cal.depth_scale.scale_error == pytest.approx(0.04, abs=0.012)
    config = cal.tracker_config()
    assert config.robot_depth_scale_error == cal.depth_scale.scale_error
    assert cal.void_tip_offset_mm == pytest.approx(-0.5, abs=0.2)
    assert abs(cal.residual_bias_mm) < 0.1
    text = format_calibration(cal)
    assert "robot depth scale: +4." in text and "more depth than the needle went" in text
    # without it, the offset is measured on the robot's depth as reported
    plain = calibrate_void_tip_offset([scaled_robot], depth_scale=False, verify=False)
    assert plain.depth_scale is None
    assert plain.tracker_config().robot_depth_scale_error == 0.0


# ------------------------------------------------------------------ command line
def test_cli_simulate_calibrate_track_evaluate(tmp_path, capsys):
    seq = tmp_path / "phantom"
    assert (
        main(
            [
                "simulate",
                str(seq),
                "--artifact",
                "--noise",
                "0.05",
                "--tip-offset",
                "-0.5",
                "--frames",
                "60",
                "--size",
                "256",
                "256",
                "--seed",
                "3",
            ]
        )
        == 0
    )
    capsys.readouterr()
    cal_json = tmp_path / "cal.json"
    assert main(["calibrate", str(seq), "--json", str(cal_json)]) == 0
    out = capsys.readouterr().out
    assert "void-tip offset: -0.4" in out and "short of the real tip" in out
    assert "frames used: " in out and "along-needle bias" in out
    offset = json.loads(cal_json.read_text())["void_tip_offset_mm"]
    assert offset == pytest.approx(-0.5, abs=0.2)

    # track with the file and with the value typed (a negative number after the option)
    csv_file, csv_typed = tmp_path / "file.csv", tmp_path / "typed.csv"
    assert main(["track", str(seq), "--out", str(csv_file), "--calibration", str(cal_json)]) == 0
    assert f"void-tip offset {offset:+.3f} mm" in capsys.readouterr().out
    assert main(["track", str(seq), "--out", str(csv_typed), "--tip-offset", f"{offset!r}"]) == 0
    capsys.readouterr()
    assert _same_tips(csv_file, csv_typed)  # times differ, tips do not

    # evaluate: the calibrated run has a smaller along-needle bias than the uncalibrated
    reports = {}
    for name, extra in (("plain", []), ("calibrated", ["--tip-offset", f"{offset!r}"])):
        out_json = tmp_path / f"{name}.json"
        assert main(["evaluate", str(seq), "--json", str(out_json), *extra]) == 0
        reports[name] = json.loads(out_json.read_text())
    printed = capsys.readouterr().out
    assert f"tracker void-tip offset: {offset:+.3f} mm" in printed
    assert reports["plain"]["void_tip_offset_mm"] == 0.0
    assert reports["calibrated"]["void_tip_offset_mm"] == offset
    assert abs(reports["calibrated"]["tip_along_mean_mm"]) < abs(
        reports["plain"]["tip_along_mean_mm"]
    )
    # scoring the calibrated results.csv gives the calibrated numbers
    assert main(["evaluate", str(seq), "--results", str(csv_file)]) == 0
    assert f"RMSE {reports['calibrated']['tip_rmse_mm']:.3f} mm" in capsys.readouterr().out


def test_cli_calibrates_the_robots_depth_scale_and_tracks_with_it(scaled_robot, tmp_path, capsys):
    seq = str(scaled_robot.folder)
    cal_json = tmp_path / "cal.json"
    assert main(["calibrate", seq, "--json", str(cal_json), "--no-verify"]) == 0
    assert "robot depth scale: +4." in capsys.readouterr().out
    scale = json.loads(cal_json.read_text())["robot_depth_scale_error"]
    assert scale == pytest.approx(0.04, abs=0.012)
    out = tmp_path / "r.csv"
    assert main(["track", seq, "--out", str(out), "--calibration", str(cal_json)]) == 0
    assert f"robot depth scale {100 * scale:+.2f} %" in capsys.readouterr().out
    report = tmp_path / "report.json"
    assert main(["evaluate", seq, "--calibration", str(cal_json), "--json", str(report)]) == 0
    assert "robot depth scale error: +4." in capsys.readouterr().out
    assert json.loads(report.read_text())["robot_depth_scale_error"] == scale
    # without the JSON, the typed offset would lose the scale: the hint says so
    assert main(["calibrate", seq, "--no-verify"]) == 0
    assert "--json and use --calibration FILE to keep" in capsys.readouterr().out
    # --no-depth-scale: the offset alone
    plain = tmp_path / "plain.json"
    assert main(["calibrate", seq, "--json", str(plain), "--no-verify", "--no-depth-scale"]) == 0
    assert "robot depth scale: not measured" in capsys.readouterr().out
    assert json.loads(plain.read_text())["robot_depth_scale_error"] is None


def _same_tips(a, b):
    from navapp.sequence import read_results

    ra, rb = read_results(a), read_results(b)
    return all(
        x.status == y.status and np.allclose(x.tip_lps, y.tip_lps)
        for x, y in zip(ra, rb, strict=True)
        if x.tip_lps is not None
    )


def _one_line_error(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("navapp: error:"), err
    assert message in err, err


def test_cli_bad_inputs_give_one_line_and_exit_2(past, tmp_path, capsys):
    seq, out = str(past.folder), str(tmp_path / "r.csv")
    for value, message in (("abc", "expected a number"), ("nan", "finite"), ("25", "beyond")):
        _one_line_error(capsys, ["track", seq, "--out", out, "--tip-offset", value], message)
        _one_line_error(capsys, ["evaluate", seq, "--tip-offset", value], message)
    cal = tmp_path / "cal.json"
    cal.write_text('{"format": "something else"}')
    _one_line_error(capsys, ["track", seq, "--out", out, "--calibration", str(cal)], "format")
    _one_line_error(
        capsys, ["evaluate", seq, "--calibration", str(tmp_path / "none.json")], "no such"
    )
    _one_line_error(
        capsys,
        ["track", seq, "--out", out, "--tip-offset", "1", "--calibration", str(cal)],
        "use one",
    )
    _one_line_error(
        capsys, ["evaluate", seq, "--results", out, "--tip-offset", "1"], "nothing is tracked"
    )
    _one_line_error(capsys, ["calibrate", str(tmp_path)], "no 'frames' folder")
    _one_line_error(capsys, ["calibrate", str(tmp_path / "nothing")], "not a sequence folder")
    no_truth = tmp_path / "no_truth"
    shutil.copytree(past.folder, no_truth)
    (no_truth / "truth.json").unlink()
    _one_line_error(capsys, ["calibrate", seq, str(no_truth)], "no truth.json")
    _one_line_error(
        capsys, ["calibrate", seq, "--min-frames", "500", "--no-verify"], "at least 500"
    )
    _one_line_error(capsys, ["calibrate", seq, "--json", str(tmp_path)], "is a folder")


@pytest.mark.slow
def test_realistic_phantom_run_recovers_the_simulators_offset(tmp_path):
    """Every realism option on, full-size frames (about 10 s): the void ends 0.5 mm short."""
    cfg = SimulationConfig.realistic(seed=1000)
    seq = TrackingSequence.open(simulate_sequence(cfg).write(tmp_path / "realistic"))
    cal = calibrate_void_tip_offset([seq])
    assert cal.void_tip_offset_mm == pytest.approx(-0.5, abs=0.15)  # measured -0.459
    assert cal.frames_used >= 100
    assert abs(cal.residual_bias_mm) < 0.1  # measured +0.04


def test_a_calibration_file_gives_the_tracker_its_offset_and_standard_error(calibrations, tmp_path):
    from argparse import Namespace

    from navapp.commands.tracking import tracker_config_from_args

    cal = calibrations[-0.5]
    path = write_calibration(tmp_path / "cal.json", cal)
    config = tracker_config_from_args(Namespace(tip_offset=None, calibration=str(path)))
    assert config.void_tip_offset_mm == cal.void_tip_offset_mm
    assert config.void_tip_offset_sigma_mm == cal.offset_sigma_mm
    # a typed offset has no known error: the intervals keep the uncalibrated default
    typed = tracker_config_from_args(Namespace(tip_offset="-0.4", calibration=None))
    assert typed.void_tip_offset_mm == -0.4
    assert typed.void_tip_offset_sigma_mm == TrackerConfig().void_tip_offset_sigma_mm
