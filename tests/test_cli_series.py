"""``navapp series``: the series of a real DICOM folder, skipped files, bad folders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from navapp.cli import main
from navapp.imaging import load_volume
from navapp.imaging.dicom_write import DicomWriteOptions, write_dicom_series
from navapp.scene.testing import blob_volume


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Two MR series (48 and 12 slices) in sub-folders, a text file and a broken DICOM."""
    root = tmp_path_factory.mktemp("study")
    big = blob_volume([np.array([0.0, 0.0, 0.0])], sigma_mm=3.0)
    write_dicom_series(
        big,
        root / "t2",
        DicomWriteOptions(series_description="T2 axial", series_number=3, uid_seed="big"),
    )
    small = big.__class__(big.voxels[:12].copy(), big.ijk_to_lps)
    write_dicom_series(
        small,
        root / "scout",
        DicomWriteOptions(series_description="scout", series_number=1, uid_seed="small"),
    )
    (root / "notes.txt").write_text("not an image")
    (root / "broken.dcm").write_bytes(b"\0" * 128 + b"DICM" + b"\x02\x00\x10\x00garbage" * 5)
    return root


def test_lists_series_default_first_with_the_skipped_files(folder, capsys):
    assert main(["series", str(folder)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:4] == ["number", "modality", "description", "frames"]
    assert lines[1].startswith("*") and "T2 axial" in lines[1] and "MR" in lines[1]
    assert "scout" in lines[2] and not lines[2].startswith("*")
    assert "skipped: 1 not DICOM, 1 unreadable" in out
    assert "unreadable: " in out and "broken.dcm" in out


def test_json_gives_uids_that_load(folder, capsys):
    assert main(["series", str(folder), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    series = doc["series"]
    assert [s["description"] for s in series] == ["T2 axial", "scout"]
    assert [s["number_of_frames"] for s in series] == [48, 12]
    volume = load_volume(folder / "scout", series_uid=series[1]["uid"])
    assert volume.voxels.shape[0] == 12
    assert doc["non_dicom_files"] and doc["unreadable_files"]


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p / "missing", "no such folder"),
        (lambda p: (p / "a.txt").write_text("x") and p / "a.txt", "not a folder"),
        (lambda p: p, "no DICOM image series found"),
    ],
)
def test_bad_folders_are_one_line_and_exit_2(tmp_path, capsys, make, message):
    target = make(tmp_path)
    assert main(["series", str(target)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err
