"""Adversarial bad input for ``navapp track`` / ``navapp evaluate`` and the sequence format.

Every case starts from a real sequence written by ``navapp simulate`` and breaks one
thing with pydicom or a text edit: kinematics.json, truth.json, frame files (real DICOM
files written by pydicom), results.csv, or the output path. A refusal must be exit
code 2 and one line naming the file and the field or tag; an accepted oddity must track
(lossless encodings give the same rows as the original frames); a failed run must leave
an existing results.csv as it was. (tests/test_cli_tracking.py already covers a missing
kinematics.json or field, a non-unit direction, invalid JSON, a text file and a
zero-filled file in frames/, a frame without ImagePositionPatient, and black, white and
needle-free frames through the tracker.)
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pydicom
import pytest
from pydicom.uid import ExplicitVRBigEndian, JPEG2000Lossless, RLELossless

from navapp.cli import main
from navapp.sequence import read_results

SIMULATE = ["--frames", "4", "--size", "320", "300"]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A 4-frame thesis-protocol sequence (320x300, 8-bit) and its results.csv."""
    root = tmp_path_factory.mktemp("audit")
    seq = root / "seq"
    assert main(["simulate", str(seq), *SIMULATE]) == 0
    csv = root / "results.csv"
    assert main(["track", str(seq), "--out", str(csv), "--quiet"]) == 0
    return seq, csv


@pytest.fixture
def seq(source, tmp_path):
    """A fresh copy of the source sequence to break."""
    return shutil.copytree(source[0], tmp_path / "seq")


def frame_files(seq):
    return sorted((seq / "frames").iterdir())


def edit_frame(path, change):
    ds = pydicom.dcmread(path)
    change(ds)
    ds.save_as(path)


def edit_json(path, change):
    data = json.loads(path.read_text())
    replaced = change(data)
    path.write_text(json.dumps(data if replaced is None else replaced))


def refused(capsys, argv, *needles):
    """Run the CLI, expect exit 2 and one ``navapp: error:`` line holding every needle."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("navapp: error: ") and "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def track(capsys, seq, out):
    capsys.readouterr()
    assert main(["track", str(seq), "--out", str(out), "--quiet"]) == 0, capsys.readouterr().err
    return read_results(out)


def rows_without_time(rows):
    return [
        (r.instance, r.status, *(tuple(np.round(v, 4)) for v in (r.tip_lps, r.tip_pixel)))
        for r in rows
    ]


def run_process(*argv):
    """The installed console entry point in a real process: (exit code, stderr)."""
    proc = subprocess.run(
        [sys.executable, "-m", "navapp", *map(str, argv)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    return proc.returncode, proc.stderr


# ------------------------------------------------------------------ kinematics.json
BEND = [-0.6427876096865394, 0.766044443118978, 0.0]  # perpendicular to the simulated direction

KINEMATICS = {
    "curvature radius 0": (
        lambda d: d.update(curvature={"radius_mm": 0, "bend_direction": BEND}),
        "'curvature'.radius_mm",
    ),
    "curvature radius negative": (
        lambda d: d.update(curvature={"radius_mm": -50.0, "bend_direction": BEND}),
        "'curvature'.radius_mm",
    ),
    "curvature not an object": (lambda d: d.update(curvature=0), "'curvature'"),
    "bend not perpendicular": (
        lambda d: d.update(curvature={"radius_mm": 90.0, "bend_direction": d["direction"]}),
        "bend_direction",
    ),
    "direction zero": (lambda d: d.update(direction=[0, 0, 0]), "'direction'"),
    "direction of strings": (lambda d: d.update(direction=["1", "0", "0"]), "'direction'"),
    "entry_point NaN": (lambda d: d.update(entry_point=[float("nan"), 0, 0]), "'entry_point'"),
    "wrong format tag": (lambda d: d.update(format="navapp-kinematics/2"), "'format'"),
    "missing frames": (lambda d: d.pop("frames") and None, "'frames'"),
    "a JSON list": (lambda d: [d], "expected a JSON object"),
    "frames item a list": (lambda d: d["frames"].__setitem__(1, [2, 28.5]), "frames[1]"),
    "instance 2.0": (lambda d: d["frames"][1].update(instance=2.0), "frames[1].instance"),
    "negative depth": (
        lambda d: d["frames"][0].update(insertion_depth_mm=-1.0),
        "frames[0].insertion_depth_mm",
    ),
    "frame without entry": (lambda d: d["frames"].pop(2) and None, "no entry for instance 3"),
}


@pytest.mark.parametrize("case", sorted(KINEMATICS))
def test_malformed_kinematics_names_the_field(case, seq, tmp_path, capsys):
    change, field = KINEMATICS[case]
    edit_json(seq / "kinematics.json", change)
    refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "kinematics.json", field)
    assert not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize(
    "raw, needle",
    [
        (b'{"format": "navapp-kinematics/1", "coordinates": "LPS\xe9"}', "not UTF-8 text"),
        ("{}".encode("utf-16"), "not UTF-8 text"),
        (b"[" * 100000 + b"]" * 100000, "nested too deeply"),
        (b'{"format": "navapp-kinematics/1", "entry_point": [1e400, 0, 0]', "not valid JSON"),
    ],
    ids=["latin-1 byte", "utf-16", "nested", "unterminated"],
)
def test_kinematics_file_that_is_not_utf8_json(raw, needle, seq, tmp_path, capsys):
    (seq / "kinematics.json").write_bytes(raw)
    refused(
        capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "kinematics.json", needle
    )


def test_infinite_depth_and_time_are_refused(seq, tmp_path, capsys):
    path = seq / "kinematics.json"
    text = path.read_text()
    data = json.loads(text)
    depth = data["frames"][1]["insertion_depth_mm"]
    path.write_text(text.replace(f"{depth}", "1e400", 1))
    refused(
        capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "insertion_depth_mm", "inf"
    )
    data["frames"][1]["time_s"] = float("nan")
    path.write_text(json.dumps(data))
    refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "frames[1].time_s")


def test_unknown_fields_and_a_byte_order_mark_are_accepted(source, seq, tmp_path, capsys):
    edit_json(
        seq / "kinematics.json",
        lambda d: (d.update(robot="smart-template"), d["frames"][0].update(note="x")) and None,
    )
    path = seq / "kinematics.json"
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    rows = track(capsys, seq, tmp_path / "r.csv")
    assert rows_without_time(rows) == rows_without_time(read_results(source[1]))


# ------------------------------------------------------------------------ frames
def _truncate_half(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _set(**values):
    def change(ds):
        for keyword, value in values.items():
            setattr(ds, keyword, value)

    return change


def _delete(keyword):
    return lambda ds: delattr(ds, keyword)


def _rgb(ds):
    grey = ds.pixel_array
    ds.SamplesPerPixel, ds.PhotometricInterpretation, ds.PlanarConfiguration = 3, "RGB", 0
    ds.PixelData = np.repeat(grey[..., None], 3, axis=2).tobytes()


def _two_frames(ds):
    ds.NumberOfFrames = 2
    ds.PixelData = ds.PixelData * 2


FRAMES = {
    "truncated to half": (_truncate_half, "truncated"),
    "no PixelData": (_delete("PixelData"), "no pixel data"),
    "no PixelSpacing": (_delete("PixelSpacing"), "PixelSpacing (0028,0030)"),
    "no ImageOrientationPatient": (
        _delete("ImageOrientationPatient"),
        "ImageOrientationPatient (0020,0037)",
    ),
    "orientation not orthogonal": (
        _set(ImageOrientationPatient=[1, 0, 0, 0.5, 0.8660254, 0]),
        "not orthogonal",
    ),
    "orientation not unit": (
        _set(ImageOrientationPatient=[2, 0, 0, 0, 2, 0]),
        "ImageOrientationPatient (0020,0037)",
    ),
    "zero spacing": (_set(PixelSpacing=[0, 0]), "PixelSpacing (0028,0030) must be positive"),
    "one spacing value": (_set(PixelSpacing=[0.352]), "PixelSpacing (0028,0030) needs 2"),
    "position of 2 values": (
        _set(ImagePositionPatient=[0, 0]),
        "ImagePositionPatient (0020,0032) needs 3",
    ),
    "no InstanceNumber": (_delete("InstanceNumber"), "InstanceNumber (0020,0013)"),
    "RGB": (_rgb, "colour image"),
    "two frames in one file": (_two_frames, "2 frames in one file"),
    "RescaleSlope 0": (_set(RescaleSlope=0, RescaleIntercept=5), "RescaleSlope (0028,1053)"),
    "Rows missing": (_delete("Rows"), "Rows (0028,0010)"),
}


@pytest.mark.parametrize("case", sorted(FRAMES))
def test_broken_frame_names_the_file_and_tag(case, seq, tmp_path, capsys):
    change, needle = FRAMES[case]
    victim = frame_files(seq)[2]
    if case == "truncated to half":
        change(victim)
    else:
        edit_frame(victim, change)
    refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], victim.name, needle)


def _patch_text_value(path, keyword, new: bytes):
    """Rewrite one short text element's bytes in the file, past pydicom's validation."""
    from pydicom.datadict import tag_for_keyword

    old = pydicom.dcmread(path).get_item(tag_for_keyword(keyword)).value  # the raw bytes
    new += b" " * (len(new) % 2)
    raw = path.read_bytes()
    at = raw.index(len(old).to_bytes(2, "little") + old)  # explicit VR: length, then value
    path.write_bytes(raw[:at] + len(new).to_bytes(2, "little") + new + raw[at + 2 + len(old) :])


@pytest.mark.parametrize(
    "keyword, value, needle",
    [
        ("InstanceNumber", b"", "InstanceNumber (0020,0013)"),
        ("InstanceNumber", b"x3", "InstanceNumber (0020,0013) must be an integer, got 'x3'"),
        ("InstanceNumber", b"3.5", "InstanceNumber (0020,0013) must be an integer, got '3.5'"),
        ("PixelSpacing", b"abc\\abc", "PixelSpacing (0028,0030): 'abc' is not a number"),
        ("ImagePositionPatient", b"nan\\0\\0", "ImagePositionPatient (0020,0032): 'nan'"),
    ],
)
def test_unreadable_tag_values_are_named(keyword, value, needle, seq, tmp_path, capsys):
    victim = frame_files(seq)[2]
    _patch_text_value(victim, keyword, value)
    line = refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], victim.name)
    assert needle in line
    assert "pydicom" not in capsys.readouterr().err  # no validation warnings around it


@pytest.mark.parametrize("slope", [b"abc", b"nan", b"inf"])
def test_unusable_rescale_slope_is_named(slope, seq, tmp_path, capsys):
    victim = frame_files(seq)[1]
    edit_frame(victim, _set(RescaleSlope=2, RescaleIntercept=0))
    _patch_text_value(victim, "RescaleSlope", slope)
    refused(
        capsys,
        ["track", str(seq), "--out", str(tmp_path / "r.csv")],
        victim.name,
        "RescaleSlope (0028,1053)",
    )


def test_duplicate_instance_names_both_files(seq, tmp_path, capsys):
    files = frame_files(seq)
    edit_frame(files[2], _set(InstanceNumber=2))
    refused(
        capsys,
        ["track", str(seq), "--out", str(tmp_path / "r.csv")],
        "duplicate InstanceNumber 2",
        files[1].name,
        files[2].name,
    )


def test_empty_or_unlistable_frames_folder(seq, tmp_path, capsys):
    for path in frame_files(seq):
        path.unlink()
    refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "no frame files")
    shutil.rmtree(seq / "frames")
    refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "no 'frames' folder")
    (seq / "frames").write_text("a file where the folder should be")
    refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "no 'frames' folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_frame_and_folder(seq, tmp_path, capsys):
    victim = frame_files(seq)[1]
    victim.chmod(0)
    try:
        refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], victim.name)
    finally:
        victim.chmod(0o644)
    (seq / "frames").chmod(0)
    try:
        refused(capsys, ["track", str(seq), "--out", str(tmp_path / "r.csv")], "cannot list")
    finally:
        (seq / "frames").chmod(0o755)


def test_hidden_files_and_a_dicomdir_are_skipped_with_a_warning(source, seq, tmp_path, caplog):
    from pydicom.data import get_testdata_file

    (seq / "frames" / ".DS_Store").write_bytes(b"\0\0\0\1Bud1" + bytes(64))
    (seq / "frames" / "._frame_0001.dcm").write_bytes(b"\0\5\26\7\0\2\0\0Mac OS X" + bytes(64))
    shutil.copy(get_testdata_file("DICOMDIR"), seq / "frames" / "DICOMDIR")
    with caplog.at_level("WARNING", logger="navapp.sequence"):
        assert main(["track", str(seq), "--out", str(tmp_path / "r.csv"), "--quiet"]) == 0
    skipped = sorted(r.getMessage().split(": ")[0].rsplit("/", 1)[-1] for r in caplog.records)
    assert skipped == [".DS_Store", "._frame_0001.dcm", "DICOMDIR"]
    rows = read_results(tmp_path / "r.csv")
    assert rows_without_time(rows) == rows_without_time(read_results(source[1]))


def _compress(syntax):
    def change(path):
        ds = pydicom.dcmread(path)
        ds.compress(syntax)
        ds.save_as(path)

    return change


def _big_endian(path):
    ds = pydicom.dcmread(path)
    ds.file_meta.TransferSyntaxUID = ExplicitVRBigEndian
    pydicom.dcmwrite(path, ds, implicit_vr=False, little_endian=False, force_encoding=True)


def _enhanced_mr(path):
    """The frame as an Enhanced MR file of one frame, geometry in the functional groups."""
    from pydicom.dataset import Dataset
    from pydicom.sequence import Sequence

    ds = pydicom.dcmread(path)
    position, orientation, measures = Dataset(), Dataset(), Dataset()
    position.ImagePositionPatient = ds.ImagePositionPatient
    orientation.ImageOrientationPatient = ds.ImageOrientationPatient
    measures.PixelSpacing, measures.SliceThickness = ds.PixelSpacing, ds.SliceThickness
    shared, per_frame = Dataset(), Dataset()
    shared.PlaneOrientationSequence = Sequence([orientation])
    shared.PixelMeasuresSequence = Sequence([measures])
    per_frame.PlanePositionSequence = Sequence([position])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    ds.PerFrameFunctionalGroupsSequence = Sequence([per_frame])
    del ds.ImagePositionPatient, ds.ImageOrientationPatient, ds.PixelSpacing
    ds.NumberOfFrames = 1
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.4.1"
    ds.save_as(path)


def _sixteen_bit_full_range(path):
    ds = pydicom.dcmread(path)
    values = ds.pixel_array.astype(np.uint16) * 257  # 0..65535
    ds.BitsAllocated, ds.BitsStored, ds.HighBit = 16, 16, 15
    ds.PixelData = values.tobytes()
    ds.save_as(path)


def _inverted_with_negative_slope(path):
    ds = pydicom.dcmread(path)
    ds.PixelData = (255 - ds.pixel_array).astype(np.uint8).tobytes()
    ds.RescaleSlope, ds.RescaleIntercept = -1, 255  # the same values once rescaled
    ds.save_as(path)


@pytest.mark.parametrize(
    "change",
    [
        _compress(RLELossless),
        _compress(JPEG2000Lossless),
        _big_endian,
        _enhanced_mr,
        _sixteen_bit_full_range,
        _inverted_with_negative_slope,
    ],
    ids=["RLE", "JPEG 2000 lossless", "big endian", "Enhanced MR", "16-bit x257", "slope -1"],
)
def test_lossless_encodings_track_like_the_original(change, source, seq, tmp_path, capsys):
    for path in frame_files(seq):
        change(path)
    rows = track(capsys, seq, tmp_path / "r.csv")
    assert rows_without_time(rows) == rows_without_time(read_results(source[1]))
    # evaluate reads the same headers (Enhanced MR geometry included)
    assert main(["evaluate", str(seq), "--results", str(tmp_path / "r.csv")]) == 0


def test_frames_of_another_size_and_featureless_frames_never_crash(seq, tmp_path, capsys):
    files = frame_files(seq)

    def crop(ds):
        ds.PixelData = np.ascontiguousarray(ds.pixel_array[20:260, 10:300]).tobytes()
        ds.Rows, ds.Columns = 240, 290
        origin = np.array([float(v) for v in ds.ImagePositionPatient])
        ds.ImagePositionPatient = (origin + np.array([10 * 0.352, 20 * 0.352, 0])).tolist()

    edit_frame(files[1], crop)
    edit_frame(files[2], lambda ds: setattr(ds, "PixelData", bytes(len(ds.PixelData))))
    edit_frame(files[3], lambda ds: setattr(ds, "PixelData", b"\xff" * len(ds.PixelData)))
    rows = track(capsys, seq, tmp_path / "r.csv")
    assert [r.instance for r in rows] == [1, 2, 3, 4]
    assert rows[1].status == "tracked"  # the cropped frame still shows the needle
    assert {r.status for r in rows[2:]} <= {"predicted", "lost"}


def test_every_frame_constant_twelve_bit(seq, tmp_path, capsys):
    for path in frame_files(seq):

        def constant(ds):
            ds.BitsAllocated, ds.BitsStored, ds.HighBit = 16, 12, 11
            ds.PixelData = np.full((ds.Rows, ds.Columns), 2048, np.uint16).tobytes()
            ds.RescaleSlope, ds.RescaleIntercept = 0.5, -100

        edit_frame(path, constant)
    rows = track(capsys, seq, tmp_path / "r.csv")
    assert len(rows) == 4 and {r.status for r in rows} <= {"predicted", "lost"}


# ----------------------------------------------------------------------- truth.json
def test_truth_missing_frames_or_duplicated_is_refused(source, seq, capsys):
    results = str(source[1])
    edit_json(seq / "truth.json", lambda d: d.update(frames=d["frames"][:2]))
    refused(
        capsys,
        ["evaluate", str(seq), "--results", results],
        "truth.json",
        "no entry for frame instance 3 (frame_0003.dcm), 4",
    )
    shutil.copy(source[0] / "truth.json", seq / "truth.json")
    edit_json(seq / "truth.json", lambda d: d["frames"].append(d["frames"][0]))
    refused(capsys, ["evaluate", str(seq), "--results", results], "duplicate instance 1")


# ---------------------------------------------------------------------- results.csv
def _edit_row(line_index, change):
    def edit(text):
        lines = text.splitlines()
        fields = lines[line_index].split(",")
        change(fields)
        lines[line_index] = ",".join(fields)
        return "\n".join(lines) + "\n"

    return edit


RESULTS = {
    "tip NaN": (_edit_row(2, lambda f: f.__setitem__(2, "nan")), ":3: tip_x: 'nan'"),
    "direction inf": (_edit_row(1, lambda f: f.__setitem__(8, "inf")), ":2: dir_y: 'inf'"),
    "partial lost row": (
        _edit_row(1, lambda f: f.__setitem__(slice(1, 4), ["lost", "1.0", ""])),
        ":2: tip_y is empty",
    ),
    "duplicate instance": (
        _edit_row(2, lambda f: f.__setitem__(0, "1")),
        ":3: instance 1 already has a row (line 2)",
    ),
    "instance 2.5": (_edit_row(2, lambda f: f.__setitem__(0, "2.5")), ":3: instance"),
    "time NaN": (_edit_row(1, lambda f: f.__setitem__(10, "nan")), ":2: time_ms"),
    "foreign instance": (_edit_row(2, lambda f: f.__setitem__(0, "99")), "instance 99 is not"),
}


@pytest.mark.parametrize("case", sorted(RESULTS))
def test_bad_results_rows_name_the_file_and_line(case, source, tmp_path, capsys):
    change, needle = RESULTS[case]
    csv = tmp_path / "bad.csv"
    csv.write_text(change(source[1].read_text()))
    refused(capsys, ["evaluate", str(source[0]), "--results", str(csv)], "bad.csv", needle)


def test_results_that_are_binary_or_carry_a_bom(source, tmp_path, capsys):
    csv = tmp_path / "bin.csv"
    csv.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    refused(capsys, ["evaluate", str(source[0]), "--results", str(csv)], "bin.csv", "UTF-8")
    excel = tmp_path / "excel.csv"
    excel.write_bytes(b"\xef\xbb\xbf" + source[1].read_bytes())
    assert len(read_results(excel)) == 4
    assert main(["evaluate", str(source[0]), "--results", str(excel)]) == 0


# ----------------------------------------------------------------------- outputs
def test_failed_run_leaves_an_existing_results_csv_as_it_was(seq, tmp_path, capsys):
    out = tmp_path / "results.csv"
    out.write_text("old results\n")
    victim = frame_files(seq)[3]  # the last frame: its pixels fail only after three are tracked
    edit_frame(
        victim, lambda ds: setattr(ds.file_meta, "TransferSyntaxUID", "1.2.826.0.1.3680043.99")
    )
    refused(capsys, ["track", str(seq), "--out", str(out)], victim.name, "cannot decode")
    assert out.read_text() == "old results\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv", "seq"]  # no temp file


def test_outputs_that_are_inputs_or_cannot_be_written(seq, tmp_path, capsys):
    kinematics = (seq / "kinematics.json").read_bytes()
    frame = frame_files(seq)[0]
    pixels = frame.read_bytes()
    for out in (seq / "kinematics.json", frame, seq / "frames" / "results.csv"):
        refused(capsys, ["track", str(seq), "--out", str(out)], str(out), "input of the sequence")
    assert (seq / "kinematics.json").read_bytes() == kinematics and frame.read_bytes() == pixels
    blocker = tmp_path / "file"
    blocker.write_text("x")
    refused(capsys, ["track", str(seq), "--out", str(blocker / "r.csv")], "is not a folder")
    refused(capsys, ["track", str(seq), "--out", str(tmp_path)], "is a folder")
    refused(
        capsys,
        ["evaluate", str(seq), "--json", str(seq / "truth.json")],
        "input of the sequence",
    )
    refused(capsys, ["evaluate", str(seq), "--plots", str(blocker)], "--plots names the folder")
    refused(capsys, ["evaluate", str(seq), "--json", str(tmp_path)], "is a folder")


def test_outputs_in_missing_folders_are_created(source, tmp_path, capsys):
    out = tmp_path / "new" / "dir" / "results.csv"
    report = tmp_path / "other" / "report.json"
    assert main(["track", str(source[0]), "--out", str(out), "--quiet"]) == 0
    assert main(["evaluate", str(source[0]), "--results", str(out), "--json", str(report)]) == 0
    assert len(read_results(out)) == 4 and json.loads(report.read_text())["tip_frames"] == 4


@pytest.mark.slow
def test_real_process_refusals_are_one_line_without_traceback(seq, tmp_path):
    """pydicom logs each failed decoder plugin with a traceback; the CLI shows one line."""
    from pydicom.data import get_testdata_file

    victim = frame_files(seq)[2]
    ds = pydicom.dcmread(get_testdata_file("JPEG-lossy.dcm"))  # 12-bit JPEG Extended
    reference = pydicom.dcmread(frame_files(seq)[1])
    for keyword in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing"):
        setattr(ds, keyword, getattr(reference, keyword))
    ds.InstanceNumber = 3
    ds.save_as(victim)
    code, err = run_process("track", seq, "--out", tmp_path / "r.csv")
    if code == 0:
        pytest.skip("an installed handler decodes 12-bit JPEG Extended")
    assert code == 2 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and victim.name in lines[0] and "cannot decode" in lines[0]
    if os.path.exists("/dev/full"):
        shutil.copy(frame_files(seq)[1], victim)
        edit_frame(victim, _set(InstanceNumber=3))
        code, err = run_process("track", seq, "--out", "/dev/full")
        assert code == 2 and "Traceback" not in err
        assert err.strip().splitlines() == [
            "navapp: error: /dev/full: cannot write the results.csv (No space left on device)"
        ]


def test_simulate_into_a_file_is_refused(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    refused(capsys, ["simulate", str(blocker), "--frames", "2"], "is a file")
    refused(capsys, ["simulate", str(blocker / "seq"), "--frames", "2"], "is not a folder")
    assert blocker.read_text() == "x"
