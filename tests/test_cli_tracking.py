"""``navapp simulate`` and ``navapp evaluate`` end to end, including bad input."""

import json
import subprocess
import sys

import numpy as np
import pydicom
import pytest

from navapp.cli import main
from navapp.sequence import TrackingSequence, read_results, write_results
from navapp.tracking.result import TrackStatus


@pytest.fixture(scope="module")
def thesis_seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "thesis"
    assert main(["simulate", str(out), "--frames", "6"]) == 0
    return out


def _truth_results(folder, offset_mm=0.4):
    """results.csv rows whose tips are the truth shifted along the frame's rows."""
    from navapp.sequence import ResultRow

    seq = TrackingSequence.open(folder)
    frames = list(seq.frames())
    rows = []
    for frame, tf in zip(frames, seq.truth.frames, strict=True):
        g = frame.geometry
        if not tf.visible:
            rows.append(ResultRow(tf.instance, "lost", None, None, None, 1.0))
            continue
        tip = tf.tip + offset_mm * g.row_direction
        rows.append(
            ResultRow(tf.instance, "tracked", tip, g.patient_to_pixel(tip)[0][0], tf.direction, 1.5)
        )
    return rows


def test_simulate_writes_a_thesis_protocol_sequence(thesis_seq, capsys):
    seq = TrackingSequence.open(thesis_seq)
    assert len(seq) == 6 and seq.truth is not None
    assert seq.kinematics.curvature is None
    ds = pydicom.dcmread(seq.frame_files[0][1])
    assert (ds.Columns, ds.Rows) == (576, 584)
    assert [float(v) for v in ds.PixelSpacing] == [0.352, 0.352]
    assert ds.BitsStored == 8


def test_simulate_curved_realistic_and_individual_options(tmp_path, capsys):
    out = tmp_path / "real"
    assert (
        main(["simulate", str(out), "--curved", "--realistic", "--frames", "30", "--seed", "4"])
        == 0
    )
    assert "with realism" in capsys.readouterr().out
    seq = TrackingSequence.open(out)
    assert seq.kinematics.curvature is not None
    assert any(not tf.visible for tf in seq.truth.frames)
    ds = pydicom.dcmread(seq.frame_files[0][1])
    assert ds.BitsStored == 12 and "RescaleSlope" in ds
    assert abs(float(ds.ImageOrientationPatient[5])) > 1e-3  # oblique
    one = tmp_path / "one"
    args = ["simulate", str(one), "--frames", "3", "--noise", "0.1", "--oblique", "10"]
    assert main([*args, "--size", "200", "180", "--spacing", "0.7"]) == 0
    ds = pydicom.dcmread(TrackingSequence.open(one).frame_files[0][1])
    assert (ds.Columns, ds.Rows) == (200, 180) and ds.BitsStored == 8


def test_simulate_refuses_to_overwrite_a_sequence(thesis_seq, capsys):
    assert main(["simulate", str(thesis_seq), "--frames", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("navapp: error:") and "already holds a sequence" in err
    assert "\n" not in err
    assert main(["simulate", str(thesis_seq.parent / "zero"), "--frames", "0"]) == 2
    assert "frames must be at least 1" in capsys.readouterr().err
    small = ["simulate", str(thesis_seq.parent / "small"), "--size", "128", "128"]
    assert main([*small, "--frames", "3"]) == 2
    assert "leaves the 128x128 frame" in capsys.readouterr().err
    assert main([*small, "--frames", "3", "--entry", "10", "20", "--angle", "30"]) == 0


def test_evaluate_with_results_reports_plots_and_json(thesis_seq, tmp_path, capsys):
    csv = write_results(tmp_path / "results.csv", _truth_results(thesis_seq, 0.4))
    plots = tmp_path / "plots"
    out_json = tmp_path / "report.json"
    code = main(
        [
            "evaluate",
            str(thesis_seq),
            "--results",
            str(csv),
            "--plots",
            str(plots),
            "--json",
            str(out_json),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "RMSE 0.400 mm" in text and "reported tracked: 0 of 0" in text
    report = json.loads(out_json.read_text())
    assert report["tip_rmse_mm"] == pytest.approx(0.4, abs=1e-4)
    assert report["status_counts"]["tracked"] == 6
    assert len(report["frames"]) == 6
    assert {p.name for p in plots.iterdir()} >= {"tip_error_scatter.png", "time_vs_depth.png"}


def _copy_sequence(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_bad_kinematics_names_the_field(thesis_seq, tmp_path, capsys):
    missing = _copy_sequence(thesis_seq, tmp_path / "nokin")
    (missing / "kinematics.json").unlink()
    assert main(["evaluate", str(missing), "--results", "x.csv"]) == 2
    assert "kinematics.json" in capsys.readouterr().err

    bad = _copy_sequence(thesis_seq, tmp_path / "badkin")
    data = json.loads((bad / "kinematics.json").read_text())
    del data["direction"]
    (bad / "kinematics.json").write_text(json.dumps(data))
    assert main(["evaluate", str(bad), "--results", "x.csv"]) == 2
    err = capsys.readouterr().err
    assert "'direction'" in err and err.count("\n") == 1

    data["direction"] = [1.0, 1.0, 0.0]
    (bad / "kinematics.json").write_text(json.dumps(data))
    assert main(["evaluate", str(bad), "--results", "x.csv"]) == 2
    assert "'direction'" in capsys.readouterr().err

    (bad / "kinematics.json").write_text("{not json")
    assert main(["evaluate", str(bad), "--results", "x.csv"]) == 2
    assert "kinematics.json" in capsys.readouterr().err


def test_non_dicom_or_geometry_free_frame_names_the_file(thesis_seq, tmp_path, capsys):
    junk = _copy_sequence(thesis_seq, tmp_path / "junk")
    (junk / "frames" / "notes.txt").write_text("not an image")
    assert main(["evaluate", str(junk), "--results", "x.csv"]) == 2
    err = capsys.readouterr().err
    assert "notes.txt" in err and err.count("\n") == 1

    nogeo = _copy_sequence(thesis_seq, tmp_path / "nogeo")
    victim = sorted((nogeo / "frames").iterdir())[2]
    ds = pydicom.dcmread(victim)
    del ds.ImagePositionPatient
    ds.save_as(victim)
    csv = write_results(tmp_path / "r.csv", _truth_results(thesis_seq))
    assert main(["evaluate", str(nogeo), "--results", str(csv)]) == 2
    err = capsys.readouterr().err
    assert victim.name in err and "ImagePositionPatient" in err


def test_evaluate_without_truth_or_with_bad_results(thesis_seq, tmp_path, capsys):
    notruth = _copy_sequence(thesis_seq, tmp_path / "notruth")
    (notruth / "truth.json").unlink()
    assert main(["evaluate", str(notruth), "--results", "x.csv"]) == 2
    assert "truth.json" in capsys.readouterr().err
    broken = tmp_path / "broken.csv"
    broken.write_text("instance,status\n1,tracked\n")
    assert main(["evaluate", str(thesis_seq), "--results", str(broken)]) == 2
    assert "broken.csv" in capsys.readouterr().err


def test_bad_input_through_a_real_process(thesis_seq, tmp_path):
    junk = _copy_sequence(thesis_seq, tmp_path / "junk")
    (junk / "frames" / "frame_0003.dcm").write_bytes(b"\0" * 300)
    proc = subprocess.run(
        [sys.executable, "-m", "navapp", "evaluate", str(junk), "--results", "x.csv"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "frame_0003.dcm" in lines[0]
    assert "Traceback" not in proc.stderr


def test_a_reader_that_went_away_stops_the_output_quietly(thesis_seq):
    """``navapp evaluate SEQ | head``: the pipe is closed before navapp prints its report."""
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "navapp", "evaluate", str(thesis_seq)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr
    assert proc.returncode == 141  # 128 + SIGPIPE, as a shell reports a closed pipe


# ----------------------------------------------------------- with the tracker
@pytest.fixture
def tracker():
    return pytest.importorskip("navapp.tracking.tracker", reason="tracker not merged yet")


def test_simulate_track_evaluate_end_to_end(tracker, thesis_seq, tmp_path, capsys):
    out_json = tmp_path / "r.json"
    plots = tmp_path / "plots"
    assert main(["evaluate", str(thesis_seq), "--json", str(out_json), "--plots", str(plots)]) == 0
    report = json.loads(out_json.read_text())
    assert report["tip_frames"] == 6
    assert report["tip_rmse_mm"] < 2.0
    # the tracker ran in process: the filter's model is scored against the fitted truth line
    assert report["parameters"][0]["name"] == "rho_px"
    assert report["parameters"][0]["filter_frames"] >= 5
    names = {p.name for p in plots.iterdir()}
    assert "error_rho_px.png" in names and any(n.startswith("overlay_") for n in names)


def test_black_white_and_needle_free_frames_never_crash(tracker, thesis_seq, tmp_path):
    track_sequence = tracker.track_sequence

    seq_dir = _copy_sequence(thesis_seq, tmp_path / "odd")
    files = sorted((seq_dir / "frames").iterdir())
    from navapp.tracking.base_images import load_base_image

    base = load_base_image().as_8bit()
    for path, pixels in zip(
        files[2:5],
        (np.zeros((584, 576), np.uint8), np.full((584, 576), 255, np.uint8), base),
        strict=True,
    ):
        ds = pydicom.dcmread(path)
        ds.PixelData = pixels.tobytes()
        ds.save_as(path)
    results = track_sequence(TrackingSequence.open(seq_dir))
    assert len(results) == 6
    for r in results[2:5]:
        assert r.status in (TrackStatus.PREDICTED, TrackStatus.LOST)
    csv = write_results(tmp_path / "odd.csv", [r.to_row() for r in results])
    assert len(read_results(csv)) == 6


@pytest.fixture
def with_track_command(monkeypatch):
    """``navapp track`` (navapp.commands.track) in the CLI's module list."""
    from navapp import cli

    if "navapp.commands.track" not in cli.COMMAND_MODULES:
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "navapp.commands.track"))


def test_simulate_then_track_then_evaluate_the_csv(tracker, with_track_command, tmp_path, capsys):
    seq = tmp_path / "curved"
    assert main(["simulate", str(seq), "--curved", "--frames", "8"]) == 0
    csv = tmp_path / "results.csv"
    assert main(["track", str(seq), "--out", str(csv), "--quiet"]) == 0
    rows = read_results(csv)
    assert [r.instance for r in rows] == list(range(1, 9))
    capsys.readouterr()
    out_json = tmp_path / "report.json"
    assert main(["evaluate", str(seq), "--results", str(csv), "--json", str(out_json)]) == 0
    assert "tip error over" in capsys.readouterr().out
    report = json.loads(out_json.read_text())
    assert report["model"] == "arc" and report["tip_frames"] == 8


def test_track_details_give_source_and_uncertainty_per_frame(
    tracker, with_track_command, thesis_seq, tmp_path, capsys
):
    import csv as csv_module

    from navapp.commands.track import DETAILS_HEADER

    out, details = tmp_path / "results.csv", tmp_path / "details.csv"
    assert main(["track", str(thesis_seq), "--out", str(out), "--details", str(details)]) == 0
    assert f"wrote {out} and {details}" in capsys.readouterr().out
    text = details.read_text()
    assert text.splitlines()[0] == DETAILS_HEADER
    rows = list(csv_module.DictReader(text.splitlines()))
    results = read_results(out)
    assert [int(r["instance"]) for r in rows] == [r.instance for r in results]
    assert [r["status"] for r in rows] == [r.status for r in results]
    for r in rows:
        assert r["tip_source"] in ("kinematics", "image", "fused")
        if r["status"] == "lost":
            assert r["tip_sigma_along_mm"] == "" and r["tip_sigma_lateral_mm"] == ""
        else:
            assert 0.0 < float(r["tip_sigma_lateral_mm"]) < float(r["tip_sigma_along_mm"]) < 5.0
    # the same file for both, or a folder: refused before any work, one clear line
    for bad, words in ((str(out), "name the same file"), (str(tmp_path), "is a folder")):
        assert main(["track", str(thesis_seq), "--out", str(out), "--details", bad]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1
