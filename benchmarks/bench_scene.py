"""Scene benchmark: reslice and render the three slice views at 512x512 offscreen (OSMesa).

One iteration moves the slice point (so every reslice re-executes), then renders
the axial, coronal and sagittal views to numpy arrays with navapp.scene. The
volume is 256 x 256 x 200 float32 (the size of the imaging benchmark's series),
axis-aligned and oblique. Peers measured in the same run on the same sampling
grids (three 512x512 planes of linear interpolation in patient space):

- scipy.ndimage.map_coordinates (order=1), i.e. numpy trilinear sampling;
- SimpleITK ResampleImageFilter (linear) onto a 512x512x1 image per plane.

The peers only resample (no display); navapp's number includes reslicing,
window/level, texture upload, drawing and reading the pixels back, so the ratio
navapp / peer below 1 means navapp shows the three views faster than the peer can
merely compute them. Also reported: navapp's reslice alone, the 3D view, and the
1024x1024 Four-Up composition.

Usage: ``python benchmarks/bench_scene.py [--quick]``; prints a markdown table and
writes ``benchmarks/results/scene.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import summarise, write_results  # noqa: E402

from navapp.geometry import ras_to_lps  # noqa: E402
from navapp.imaging.volume import Volume  # noqa: E402
from navapp.scene import Scene  # noqa: E402
from navapp.scene.testing import rotation  # noqa: E402

SIZE = 512
SHAPE = (200, 256, 256)  # (k, j, i)
SPACING = (0.9, 0.9, 1.0)
BUDGET_MS = 100.0


def make_volume(oblique: bool) -> Volume:
    rng = np.random.default_rng(1)
    coarse = rng.normal(500.0, 120.0, (25, 32, 32)).astype(np.float32)
    voxels = np.repeat(np.repeat(np.repeat(coarse, 8, 0), 8, 1), 8, 2)
    voxels += rng.normal(0.0, 20.0, voxels.shape).astype(np.float32)
    direction = rotation([1.0, 0.4, 0.2], 0.35) if oblique else np.eye(3)
    half = (np.array(SHAPE[::-1]) - 1) / 2.0 * np.array(SPACING)
    return Volume.from_geometry(voxels, SPACING, -direction @ half, direction)


def slice_points(n: int) -> np.ndarray:
    """RAS points wandering around the volume centre (each differs from the last)."""
    t = np.arange(n)
    return np.column_stack([20 * np.sin(t * 0.7), 15 * np.cos(t * 0.5), 30 * np.sin(t * 0.3)])


def plane_grids(scene: Scene, point) -> list[np.ndarray]:
    """For each slice view at ``point``, the (SIZE*SIZE, 3) RAS positions of its pixels."""
    grids = []
    for name in ("axial", "coronal", "sagittal"):
        view = scene.slice_view(name)
        view.set_slice_point(point)
        s = view.pixel_spacing_mm
        u = (np.arange(SIZE) - (SIZE - 1) / 2.0) * s
        uu, vv = np.meshgrid(u, u)
        axes = view.axes
        grids.append(point + uu.reshape(-1, 1) * axes[:, 0] + vv.reshape(-1, 1) * axes[:, 1])
    return grids


def bench_navapp(volume: Volume, n: int) -> dict:
    points = slice_points(n + 3)
    with Scene(view_size=(SIZE, SIZE)) as scene:
        scene.set_volume(volume)
        for p in points[:3]:  # warm-up: windows, contexts, textures
            scene.set_slice_point(p)
            for name in ("axial", "coronal", "sagittal"):
                scene.render_to_array(name)
        full, reslice_only = [], []
        for p in points[3:]:
            t0 = time.perf_counter()
            scene.set_slice_point(p)
            images = [scene.render_to_array(name) for name in ("axial", "coronal", "sagittal")]
            full.append(time.perf_counter() - t0)
            assert all(im.shape == (SIZE, SIZE, 3) for im in images)
        for p in points[3:]:
            scene.set_slice_point(p + 0.5)
            t0 = time.perf_counter()
            for name in ("axial", "coronal", "sagittal"):
                scene.slice_view(name).reslice.Update()
            reslice_only.append(time.perf_counter() - t0)
        three_d, four_up = [], []
        for p in points[3 : 3 + max(3, n // 3)]:
            scene.set_slice_point(p)
            t0 = time.perf_counter()
            scene.render_to_array("3d")
            three_d.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            scene.compose_four_views((2 * SIZE, 2 * SIZE))
            four_up.append(time.perf_counter() - t0)
    return {
        "three_views": summarise(full),
        "reslice_only": summarise(reslice_only),
        "view_3d": summarise(three_d),
        "four_up_1024": summarise(four_up),
    }


def bench_scipy(volume: Volume, grids_per_point: list[list[np.ndarray]]) -> dict:
    from scipy.ndimage import map_coordinates

    voxels = volume.voxels
    samples = []
    for grids in grids_per_point:
        t0 = time.perf_counter()
        for ras in grids:
            ijk = volume.lps_to_voxel(ras_to_lps(ras))
            coords = ijk[:, ::-1].T  # (k, j, i) rows for the (k, j, i) array
            out = map_coordinates(voxels, coords, order=1, mode="constant", cval=0.0)
            out.reshape(SIZE, SIZE)
        samples.append(time.perf_counter() - t0)
    return summarise(samples)


def bench_simpleitk(volume: Volume, scene: Scene, points: np.ndarray) -> dict:
    import SimpleITK as sitk

    image = sitk.GetImageFromArray(volume.voxels)  # (k, j, i) array -> ITK (i, j, k)
    image.SetSpacing(tuple(float(s) for s in volume.spacing))
    image.SetOrigin(tuple(float(v) for v in volume.origin))
    image.SetDirection(tuple(float(v) for v in volume.direction.ravel()))
    samples = []
    for point in points:
        t0 = time.perf_counter()
        for name in ("axial", "coronal", "sagittal"):
            view = scene.slice_view(name)
            view.set_slice_point(point)
            s = view.pixel_spacing_mm
            axes_lps = ras_to_lps(view.axes.T).T  # columns right, up, normal in LPS
            corner_ras = view.display_to_ras(0, SIZE - 1)  # pixel (0, 0) of the plane grid
            resampler = sitk.ResampleImageFilter()
            resampler.SetInterpolator(sitk.sitkLinear)
            resampler.SetSize((SIZE, SIZE, 1))
            resampler.SetOutputSpacing((s, s, 1.0))
            resampler.SetOutputOrigin(tuple(ras_to_lps(corner_ras).tolist()))
            resampler.SetOutputDirection(tuple(axes_lps.ravel().tolist()))
            resampler.SetDefaultPixelValue(0.0)
            out = resampler.Execute(image)
            sitk.GetArrayViewFromImage(out)
        samples.append(time.perf_counter() - t0)
    return summarise(samples)


def same_work_check(volume: Volume, point) -> dict:
    """Median |difference| between navapp's and the peers' samples on one oblique plane
    (inside the volume), to show the three compute the same thing."""
    import SimpleITK as sitk
    from scipy.ndimage import map_coordinates
    from vtkmodules.util.numpy_support import vtk_to_numpy

    with Scene(view_size=(SIZE, SIZE)) as scene:
        scene.set_volume(volume)
        view = scene.slice_view("coronal")
        view.set_slice_point(point)
        view.reslice.Update()
        ours = vtk_to_numpy(view.reslice.GetOutput().GetPointData().GetScalars())
        ours = ours.reshape(SIZE, SIZE)[::-1]  # reslice rows run upwards; grid rows downwards
        ras = plane_grids(scene, point)[1]
        ijk = volume.lps_to_voxel(ras_to_lps(ras))
        theirs = map_coordinates(volume.voxels, ijk[:, ::-1].T, order=1, cval=0.0)
        theirs = theirs.reshape(SIZE, SIZE)[::-1]  # plane_grids rows run upwards too
        image = sitk.GetImageFromArray(volume.voxels)
        image.SetSpacing(tuple(float(v) for v in volume.spacing))
        image.SetOrigin(tuple(float(v) for v in volume.origin))
        image.SetDirection(tuple(float(v) for v in volume.direction.ravel()))
        resampler = sitk.ResampleImageFilter()
        resampler.SetInterpolator(sitk.sitkLinear)
        resampler.SetSize((SIZE, SIZE, 1))
        resampler.SetOutputSpacing((view.pixel_spacing_mm, view.pixel_spacing_mm, 1.0))
        resampler.SetOutputOrigin(tuple(ras_to_lps(view.display_to_ras(0, SIZE - 1)).tolist()))
        resampler.SetOutputDirection(tuple(ras_to_lps(view.axes.T).T.ravel().tolist()))
        itk = sitk.GetArrayFromImage(resampler.Execute(image))[0][::-1]
    inside = (theirs != 0) & (itk != 0) & (ours != 0)
    return {
        "plane": "coronal",
        "samples_compared": int(inside.sum()),
        "median_abs_diff_vs_scipy": float(np.median(np.abs(ours - theirs)[inside])),
        "median_abs_diff_vs_simpleitk": float(np.median(np.abs(ours - itk)[inside])),
        "voxel_value_std": float(volume.voxels.std()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args(argv)
    n = 8 if args.quick else 30
    results: dict = {
        "benchmark": "scene",
        "view_size": [SIZE, SIZE],
        "volume_shape_kji": list(SHAPE),
        "budget_ms": BUDGET_MS,
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
        },
        "cases": {},
    }
    rows = []
    for oblique in (False, True):
        label = "oblique" if oblique else "axis-aligned"
        volume = make_volume(oblique)
        navapp_result = bench_navapp(volume, n)
        points = slice_points(n + 3)[3:]
        with Scene(view_size=(SIZE, SIZE)) as grid_scene:
            grid_scene.set_volume(volume)
            grids = [plane_grids(grid_scene, p) for p in points]
            scipy_result = bench_scipy(volume, grids)
            sitk_result = bench_simpleitk(volume, grid_scene, points)
        three = navapp_result["three_views"]["median_ms"]
        case = {
            "navapp": navapp_result,
            "scipy_map_coordinates": scipy_result,
            "simpleitk_resample": sitk_result,
            "ratio_three_views_vs_scipy": three / scipy_result["median_ms"],
            "ratio_three_views_vs_simpleitk": three / sitk_result["median_ms"],
            "ratio_reslice_vs_scipy": navapp_result["reslice_only"]["median_ms"]
            / scipy_result["median_ms"],
            "ratio_reslice_vs_simpleitk": navapp_result["reslice_only"]["median_ms"]
            / sitk_result["median_ms"],
            "meets_budget": three <= BUDGET_MS,
        }
        case["same_work_check"] = same_work_check(volume, points[0])
        results["cases"][label] = case
        rows.append((label, case))

    print(
        f"Three slice views at {SIZE}x{SIZE}, volume {SHAPE[2]}x{SHAPE[1]}x{SHAPE[0]} float32, "
        "OSMesa, medians (ms):\n"
    )
    print(
        "| volume | navapp reslice + render 3 views | navapp reslice only | "
        "scipy map_coordinates (3 planes) | SimpleITK Resample (3 planes) | "
        "ratio vs scipy | ratio vs SimpleITK | budget 100 ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for label, c in rows:
        nv = c["navapp"]
        print(
            f"| {label} | {nv['three_views']['median_ms']:.1f} | "
            f"{nv['reslice_only']['median_ms']:.1f} | "
            f"{c['scipy_map_coordinates']['median_ms']:.1f} | "
            f"{c['simpleitk_resample']['median_ms']:.1f} | "
            f"{c['ratio_three_views_vs_scipy']:.2f} | {c['ratio_three_views_vs_simpleitk']:.2f} | "
            f"{'met' if c['meets_budget'] else 'MISSED'} |"
        )
    print()
    for label, c in rows:
        nv = c["navapp"]
        print(
            f"- {label}: 3D view {nv['view_3d']['median_ms']:.1f} ms, Four-Up 1024x1024 "
            f"{nv['four_up_1024']['median_ms']:.1f} ms; reslice-only ratio vs scipy "
            f"{c['ratio_reslice_vs_scipy']:.2f}, vs SimpleITK {c['ratio_reslice_vs_simpleitk']:.2f}; "
            f"median |navapp - scipy| {c['same_work_check']['median_abs_diff_vs_scipy']:.3g}, "
            f"|navapp - SimpleITK| {c['same_work_check']['median_abs_diff_vs_simpleitk']:.3g} "
            f"(voxel std {c['same_work_check']['voxel_value_std']:.0f})"
        )
    write_results(ROOT / "benchmarks" / "results" / "scene.json", results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
