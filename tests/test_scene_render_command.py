"""``navapp render`` end to end: real files through the real loaders, real OSMesa."""

from __future__ import annotations

import subprocess
import sys

import nibabel
import nrrd
import numpy as np
import pytest

from navapp.cli import main
from navapp.geometry import lps_to_ras
from navapp.imaging.dicom_write import write_dicom_series
from navapp.imaging.phantom import PhantomSpec
from navapp.scene import read_png
from navapp.scene.testing import blob_volume, rotation


def tile_centres(width: int, height: int) -> dict[str, tuple[float, float]]:
    """Pixel (x, y) of each slice view's centre in the Four-Up image."""
    w0, h0 = width // 2, height // 2
    w1, h1 = width - w0, height - h0
    return {
        "axial": ((w0 - 1) / 2, (h0 - 1) / 2),
        "sagittal": ((w0 - 1) / 2, h0 + (h1 - 1) / 2),
        "coronal": (w0 + (w1 - 1) / 2, h0 + (h1 - 1) / 2),
    }


def red_centroid(image: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    tile = image[y0:y1, x0:x1].astype(int)
    red = (tile[..., 0] > 200) & (tile[..., 1] < 70) & (tile[..., 2] < 70)
    ys, xs = np.nonzero(red)
    assert len(xs) > 0, "no red marker in the tile"
    return np.array([xs.mean() + x0, ys.mean() + y0])


def test_render_demo_with_a_plan(tmp_path, capsys):
    fiducial_ras = lps_to_ras(PhantomSpec().fiducials[1])  # patient right, anterior
    out = tmp_path / "demo.png"
    argv = ["render", "demo", "--out", str(out), "--size", "320", "240"]
    argv += ["--target", *map(str, fiducial_ras), "--entry", "20", "60", "10"]
    assert main(argv) == 0
    assert "wrote" in capsys.readouterr().out
    image = read_png(out)
    assert image.shape == (240, 320, 3)
    # The slices go through the target, so its marker is at every slice view's centre.
    boxes = {
        "axial": (0, 0, 160, 120),
        "sagittal": (0, 120, 160, 240),
        "coronal": (160, 120, 320, 240),
    }
    for name, (x, y) in tile_centres(320, 240).items():
        np.testing.assert_allclose(red_centroid(image, *boxes[name]), [x, y], atol=1.0)


def test_render_demo_is_oriented_like_slicer(tmp_path):
    # A fiducial on the patient's right (R 45) and anterior (A 35) of the centre line.
    fiducial_ras = lps_to_ras(PhantomSpec().fiducials[1])
    out = tmp_path / "demo.png"
    argv = ["render", "demo", "--out", str(out), "--size", "400", "400"]
    argv += ["--point", "0", "0", str(fiducial_ras[2]), "--window", "4000", "--level", "2000"]
    assert main(argv) == 0
    axial = read_png(out)[:200, :200].astype(int).sum(axis=2)
    ys, xs = np.nonzero(axial >= 0.95 * axial.max())
    # Right on the screen's left, anterior at the top, by about 45 and 35 mm.
    dx, dy = xs.mean() - 99.5, ys.mean() - 99.5
    assert dx < -20 and dy < -15
    assert dx / dy == pytest.approx(45.0 / 35.0, rel=0.15)


@pytest.mark.parametrize("fmt", ["nrrd", "nifti", "dicom"])
def test_render_a_generated_oblique_volume(tmp_path, fmt):
    blob_ras = np.array([-6.0, 10.0, 31.0])
    volume = blob_volume([blob_ras], direction=rotation([0.3, 1.0, 0.2], 0.35), sigma_mm=2.0)
    if fmt == "nrrd":
        path = tmp_path / "blob.nrrd"
        header = {
            "space": "left-posterior-superior",
            "space directions": volume.ijk_to_lps[:3, :3].T,
            "space origin": volume.ijk_to_lps[:3, 3],
        }
        nrrd.write(str(path), np.transpose(volume.voxels, (2, 1, 0)).copy(), header)
    elif fmt == "dicom":
        path = tmp_path / "series"
        write_dicom_series(volume, path)
    else:
        path = tmp_path / "blob.nii.gz"
        image = nibabel.Nifti1Image(np.transpose(volume.voxels, (2, 1, 0)), volume.ijk_to_ras)
        nibabel.save(image, str(path))
    out = tmp_path / "blob.png"
    argv = ["render", str(path), "--out", str(out), "--size", "242", "242"]
    argv += ["--point", *map(str, blob_ras), "--window", "1000", "--level", "500"]
    assert main(argv) == 0
    image = read_png(out).astype(int).sum(axis=2)
    for x, y in tile_centres(242, 242).values():
        x0, y0 = int(x) - 30, int(y) - 30  # away from the view labels
        tile = image[y0 : y0 + 61, x0 : x0 + 61]
        yy, xx = np.nonzero(tile >= 0.6 * tile.max())
        np.testing.assert_allclose([xx.mean() + x0, yy.mean() + y0], [x, y], atol=1.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["render", "{tmp}/missing", "--out", "{tmp}/x.png"], "no such file or folder"),
        (["render", "{tmp}/bad.nrrd", "--out", "{tmp}/x.png"], "bad.nrrd"),
        (["render", "demo", "--out", "{tmp}/x.jpg"], "must be a .png"),
        (["render", "demo", "--out", "{tmp}/x.png", "--size", "4", "4"], "--size"),
        (["render", "demo", "--out", "{tmp}/x.png", "--window", "10"], "go together"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    (tmp_path / "bad.nrrd").write_text("this is not a volume\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("navapp: error:") and message in err
    assert "\n" not in err
    assert not (tmp_path / "x.png").exists()


def test_missing_volume_from_a_real_process(tmp_path):
    command = [sys.executable, "-m", "navapp", "render", str(tmp_path / "nope")]
    result = subprocess.run(
        [*command, "--out", str(tmp_path / "x.png")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert f"{tmp_path / 'nope'}: no such file or folder" in result.stderr
