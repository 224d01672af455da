"""The demo phantom: deterministic, written once as a real DICOM series, loaded by the DICOM path."""

from __future__ import annotations

import numpy as np
import pydicom
import pytest

from navapp.imaging import (
    PhantomSpec,
    demo_volume_path,
    list_dicom_series,
    load_demo_volume,
    make_phantom,
)
from navapp.imaging.phantom import CACHE_ENV, PHANTOM_VERSION, demo_cache_dir


def test_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    assert demo_cache_dir() == tmp_path / "cache"
    monkeypatch.delenv(CACHE_ENV)
    assert "navapp" in str(demo_cache_dir())


def test_demo_series_is_written_once_as_real_dicom(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    folder = demo_volume_path()
    assert folder == tmp_path / "demo" / f"phantom-v{PHANTOM_VERSION}"
    files = sorted(folder.glob("*.dcm"))
    assert len(files) == PhantomSpec().shape[0]
    stamps = [f.stat().st_mtime_ns for f in files]
    assert demo_volume_path() == folder
    assert [f.stat().st_mtime_ns for f in files] == stamps  # not rewritten
    assert [p.name for p in (tmp_path / "demo").iterdir()] == [folder.name]  # no scratch left

    ds = pydicom.dcmread(files[0])
    assert ds.SOPClassUID == "1.2.840.10008.5.1.4.1.1.4"  # MR Image Storage
    assert ds.Modality == "MR" and ds.BitsAllocated == 16 and ds.BitsStored == 12
    assert float(ds.RescaleSlope) == 1.25
    assert [float(v) for v in ds.ImageOrientationPatient] == [1, 0, 0, 0, 1, 0]
    assert [float(v) for v in ds.PixelSpacing] == [1.5, 1.5]
    assert float(ds.SliceThickness) == 1.5
    assert ds.pixel_array.max() <= 4095
    series = list_dicom_series(folder)
    assert len(series) == 1 and series[0].uid == ds.SeriesInstanceUID


def test_demo_volume_loads_through_dicom_and_matches_the_phantom(tmp_path):
    truth = make_phantom()
    loaded = load_demo_volume(tmp_path)
    assert loaded.shape == (64, 128, 128)
    np.testing.assert_allclose(loaded.ijk_to_lps, truth.ijk_to_lps, atol=1e-9)
    np.testing.assert_allclose(loaded.voxels, truth.voxels, atol=1.25 / 2 + 1e-3)
    assert loaded.metadata.modality == "MR"
    assert loaded.metadata.series_description.startswith("T2 AX synthetic phantom")
    assert loaded.metadata.source == str(demo_volume_path(tmp_path))


def test_phantom_anatomy_is_where_the_spec_says():
    spec = PhantomSpec()
    vol = make_phantom(spec)
    # The grid is centred on the patient origin, so the inclusion is at RAS (0, 0, 0).
    np.testing.assert_allclose(vol.center_lps, [0.0, 0.0, 0.0], atol=1e-9)

    def mean_near(point, radius=1.6):
        ijk = vol.lps_to_voxel(point)[0]
        i, j, k = (round(float(c)) for c in ijk)
        r = int(np.ceil(radius / spec.spacing_mm))
        return float(vol.voxels[k - r : k + r + 1, j - r : j + r + 1, i - r : i + r + 1].mean())

    central = mean_near([0.0, 0.0, 0.0])
    peripheral = mean_near([19.0, 0.0, 0.0])
    gel = mean_near([50.0, 0.0, 0.0])
    air = mean_near([0.0, -90.0, 0.0])
    assert 1000 < central < 1300
    assert 1350 < peripheral < 1800
    assert 750 < gel < 1100
    assert air < 80
    for fiducial in spec.fiducials:
        assert mean_near(fiducial, radius=1.0) > 2000  # gel is ~900
    # Not left/right symmetric: a flip would move the fiducials into gel.
    mirrored = np.array(spec.fiducials[0]) * [-1, 1, 1]
    assert mean_near(mirrored, radius=1.0) < 1300


def test_phantom_is_deterministic_with_rician_noise():
    a = make_phantom()
    b = make_phantom()
    np.testing.assert_array_equal(a.voxels, b.voxels)
    other = make_phantom(PhantomSpec(seed=7))
    assert not np.array_equal(a.voxels, other.voxels)
    background = a.voxels[:, :8, :8]  # air corner: Rayleigh noise, sigma 25
    assert background.min() >= 0.0
    assert background.mean() == pytest.approx(25.0 * np.sqrt(np.pi / 2), rel=0.1)
