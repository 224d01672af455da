"""DICOM series loading benchmark: navapp.imaging against SimpleITK, same files, same run.

A synthetic MR phantom of 256 x 256 x 200 voxels (0.75 mm in-plane, 1 mm slices) is
written as a classic MR series (one file per slice, 16-bit allocated, 12 stored) into a
temporary folder, twice: with a fitted RescaleSlope/Intercept (both readers produce
floating point) and as plain integers (slope 1, intercept 0: SimpleITK keeps the
integers, navapp still makes float32). Each round then loads the folder, in
alternating order:

- navapp: ``navapp.imaging.load_volume(folder)`` (lists the folder, reads every file
  once, groups by series, sorts along the normal, checks, decodes and rescales into a
  float32 (k, j, i) array with its LPS affine);
- SimpleITK: ``ImageSeriesReader.GetGDCMSeriesFileNames(folder)`` (GDCM's series
  scan and sort) + ``ImageSeriesReader.Execute()`` + ``GetArrayViewFromImage`` (no copy).

Both read from the page cache (one warm-up load each first). The two results are
compared (voxel values, origin, spacing, direction) so the race is for the same
answer. The table gives medians, min and max, and the ratio navapp / SimpleITK
(below 1.0 means navapp is faster).

Usage: ``python benchmarks/bench_imaging.py [--quick] [--rounds N]``; prints a
markdown table and writes ``benchmarks/results/imaging.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import write_results  # noqa: E402

from navapp.imaging import (  # noqa: E402
    DicomWriteOptions,
    PhantomSpec,
    Volume,
    load_volume,
    make_phantom,
    write_dicom_series,
)

SHAPE = (200, 256, 256)  # (k, j, i)
TARGET_SECONDS = 1.5


def write_series(folder: Path, *, integer: bool) -> None:
    """The phantom at 256 x 256 x 200 as a DICOM series.

    ``integer`` False: values quantised with a fitted RescaleSlope/Intercept (so both
    readers must rescale to floating point). True: the 12-bit integers stored as they
    are (slope 1, intercept 0), the case where a reader can keep the integers.
    """
    spec = PhantomSpec(shape=SHAPE, spacing_mm=0.75, gel_half_size=(80.0, 80.0, 70.0))
    phantom = make_phantom(spec)
    # 1 mm slices (anisotropic, as a T2 axial).
    affine = phantom.ijk_to_lps.copy()
    affine[:3, 2] *= 1.0 / 0.75
    voxels = np.rint(phantom.voxels) if integer else phantom.voxels
    volume = Volume(voxels, affine, phantom.metadata)
    write_dicom_series(
        volume,
        folder,
        DicomWriteOptions(
            series_description="bench T2 256x256x200",
            uid_seed="bench-imaging",
            rescale=(1.0, 0.0) if integer else None,
        ),
    )


def load_navapp(folder: Path):
    return load_volume(folder)


def load_sitk(folder: Path):
    import SimpleITK as sitk

    reader = sitk.ImageSeriesReader()
    names = reader.GetGDCMSeriesFileNames(str(folder))
    reader.SetFileNames(names)
    image = reader.Execute()
    return image, sitk.GetArrayViewFromImage(image)


def check_same(volume, sitk_result) -> dict:
    image, array = sitk_result
    direction = np.array(image.GetDirection()).reshape(3, 3)
    report = {
        "max_abs_voxel_difference": float(np.max(np.abs(volume.voxels - array))),
        "origin_difference_mm": float(np.max(np.abs(volume.origin - np.array(image.GetOrigin())))),
        "spacing_difference_mm": float(
            np.max(np.abs(volume.spacing - np.array(image.GetSpacing())))
        ),
        "direction_difference": float(np.max(np.abs(volume.direction - direction))),
    }
    if (
        array.shape != volume.shape
        or report["max_abs_voxel_difference"] > 1e-3
        or report["origin_difference_mm"] > 1e-3
        or report["spacing_difference_mm"] > 1e-3
        or report["direction_difference"] > 1e-6
    ):
        raise SystemExit(
            f"navapp and SimpleITK disagree: {report}, shapes {array.shape} {volume.shape}"
        )
    return report


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 rounds instead of 9")
    parser.add_argument("--rounds", type=int, default=None)
    args = parser.parse_args(argv)
    rounds = args.rounds or (3 if args.quick else 9)

    k, j, i = SHAPE
    cases = {}
    print(f"DICOM series {i}x{j}x{k} ({k} files), {rounds} rounds, alternating order\n")
    print("| series | loader | median (s) | min (s) | max (s) | ratio vs SimpleITK |")
    print("|---|---|---:|---:|---:|---:|")
    for case, integer in (("rescaled (RescaleSlope != 1)", False), ("integer (slope 1)", True)):
        times: dict[str, list[float]] = {"navapp": [], "SimpleITK": []}
        with tempfile.TemporaryDirectory(prefix="navapp-bench-imaging-") as tmp:
            folder = Path(tmp) / "series"
            t0 = time.perf_counter()
            write_series(folder, integer=integer)
            write_s = time.perf_counter() - t0
            size_mb = sum(f.stat().st_size for f in folder.iterdir()) / 1e6
            volume = load_navapp(folder)  # warm-up (page cache, imports)
            agreement = check_same(volume, load_sitk(folder))
            del volume
            loaders = [("navapp", load_navapp), ("SimpleITK", load_sitk)]
            for r in range(rounds):
                order = loaders if r % 2 == 0 else loaders[::-1]
                for name, loader in order:
                    t = time.perf_counter()
                    result = loader(folder)
                    times[name].append(time.perf_counter() - t)
                    del result
        med = {name: statistics.median(v) for name, v in times.items()}
        ratio = med["navapp"] / med["SimpleITK"]
        per_round = [a / b for a, b in zip(times["navapp"], times["SimpleITK"], strict=True)]
        for name in ("navapp", "SimpleITK"):
            v = times[name]
            print(
                f"| {case} | {name} | {med[name]:.3f} | {min(v):.3f} | {max(v):.3f} | "
                f"{med[name] / med['SimpleITK']:.2f} |"
            )
        cases[case] = {
            "size_mb": round(size_mb, 2),
            "write_seconds": write_s,
            "seconds": times,
            "median_seconds": med,
            "ratio_navapp_over_simpleitk": ratio,
            "per_round_ratio": per_round,
            "target_met": bool(med["navapp"] <= TARGET_SECONDS and ratio <= 1.0),
            "agreement": agreement,
        }
    for case, result in cases.items():
        med = result["median_seconds"]
        print(
            f"\n{case}: navapp median {med['navapp']:.3f} s <= {TARGET_SECONDS} s "
            f"({'met' if med['navapp'] <= TARGET_SECONDS else 'NOT met'}), ratio "
            f"{result['ratio_navapp_over_simpleitk']:.2f} <= 1.0 "
            f"({'met' if result['ratio_navapp_over_simpleitk'] <= 1.0 else 'NOT met'}); "
            f"per-round ratios {min(result['per_round_ratio']):.2f}.."
            f"{max(result['per_round_ratio']):.2f}"
        )

    import SimpleITK as sitk

    write_results(
        ROOT / "benchmarks" / "results" / "imaging.json",
        {
            "benchmark": "DICOM series load, navapp.imaging.load_volume vs SimpleITK ImageSeriesReader",
            "shape_kji": list(SHAPE),
            "files": k,
            "rounds": rounds,
            "target_seconds": TARGET_SECONDS,
            "cases": cases,
            "target_met": all(c["target_met"] for c in cases.values()),
            "simpleitk_version": sitk.Version.VersionString(),
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
