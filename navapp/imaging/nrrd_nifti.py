"""NRRD (pynrrd) and NIfTI (nibabel) volumes mapped to LPS.

NRRD: the header's ``space`` names the patient frame of ``space directions`` and
``space origin``; they are converted to LPS by flipping the axes that point the other
way (RAS -> negate x and y; LAS -> negate y; LPS as is). NRRD lists axes fastest
first, so ``space directions`` rows are the i, j, k axes and pynrrd's C-order array is
already (k, j, i). A header without ``space`` (only ``spacings``) has no orientation:
it is read as LPS-aligned with a warning. ``scanner-xyz`` and ``3D-right-handed``
spaces are read as LPS with a warning (their relation to the patient is unknown).

NIfTI: nibabel's ``affine`` (the sform when its code is set, else the qform, else the
voxel-size fallback, with a warning) maps (i, j, k) to RAS+ mm; ``ijk_to_lps`` is
``diag(-1, -1, 1, 1) @ affine``. nibabel's array is (i, j, k), transposed here to
(k, j, i). ``scl_slope`` / ``scl_inter`` are applied by nibabel. 4D images load their
first volume, with a warning.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navapp.geometry import LPS_RAS_FLIP
from navapp.imaging.errors import UnreadableFileError, UnsupportedFormatError
from navapp.imaging.progress import CancelCallback, ProgressCallback, ProgressReporter
from navapp.imaging.volume import Volume, VolumeMetadata

__all__ = ["load_nifti", "load_nrrd", "lps_flip_for_space"]

# Sign of each axis of a named NRRD space relative to LPS (x: +L, y: +P, z: +S).
_SPACE_SIGNS = {
    "left-posterior-superior": (1.0, 1.0, 1.0),
    "lps": (1.0, 1.0, 1.0),
    "right-anterior-superior": (-1.0, -1.0, 1.0),
    "ras": (-1.0, -1.0, 1.0),
    "left-anterior-superior": (1.0, -1.0, 1.0),
    "las": (1.0, -1.0, 1.0),
    "left-posterior-superior-time": (1.0, 1.0, 1.0),
    "lpst": (1.0, 1.0, 1.0),
    "right-anterior-superior-time": (-1.0, -1.0, 1.0),
    "rast": (-1.0, -1.0, 1.0),
    "left-anterior-superior-time": (1.0, -1.0, 1.0),
    "last": (1.0, -1.0, 1.0),
}
_UNKNOWN_SPACES = {
    "scanner-xyz",
    "scanner-xyz-time",
    "3d-right-handed",
    "3d-right-handed-time",
    "3d-left-handed",
    "3d-left-handed-time",
}


def lps_flip_for_space(space: str) -> np.ndarray | None:
    """(3,) signs that turn vectors of NRRD ``space`` into LPS; None when not patient-based."""
    key = str(space).strip().lower()
    signs = _SPACE_SIGNS.get(key)
    return None if signs is None else np.asarray(signs)


def load_nrrd(
    path,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> Volume:
    """Load a 3D NRRD (.nrrd or detached .nhdr) as a :class:`Volume` in LPS."""
    import nrrd

    file_path, reporter = _start(path, progress, cancel)
    try:
        data, header = nrrd.read(str(file_path), index_order="C")
    except Exception as exc:  # pynrrd raises NRRDError, ValueError, OSError, zlib errors
        raise UnreadableFileError(f"{file_path}: unreadable NRRD file ({exc})") from exc
    reporter.report(0.7, "placing the volume in patient space")
    warnings: list[str] = []
    arr = np.asarray(data)
    directions = header.get("space directions")
    if directions is not None:
        directions = np.array(directions, dtype=np.float64)
        spatial = ~np.all(np.isnan(directions), axis=1)
    else:
        spatial = np.ones(arr.ndim, dtype=bool)
    # Drop non-spatial axes of size 1 (file order is fastest first; the array is reversed).
    file_sizes = list(arr.shape[::-1])
    keep = [n for n in range(arr.ndim) if spatial[n] or file_sizes[n] != 1]
    if len(keep) != arr.ndim:
        arr = arr.reshape([file_sizes[n] for n in keep][::-1])
        if directions is not None:
            directions = directions[keep]
        spatial = spatial[keep]
    if arr.ndim != 3 or not np.all(spatial):
        raise UnsupportedFormatError(
            f"{file_path}: NRRD with sizes {file_sizes} and "
            f"{int(np.sum(spatial))} spatial axes; only 3D scalar volumes are supported"
        )
    space = header.get("space")
    if space is None and "space dimension" in header:
        space = "scanner-xyz"
    if directions is None:
        spacings = np.asarray(header.get("spacings", [1.0, 1.0, 1.0]), dtype=np.float64)
        spacings = np.where(np.isfinite(spacings) & (spacings > 0), spacings, 1.0)
        directions = np.diag(spacings)
        warnings.append(
            f"{file_path}: NRRD without 'space directions': orientation unknown, "
            "axes taken along L, P, S"
        )
    if directions.shape != (3, 3):
        raise UnsupportedFormatError(
            f"{file_path}: 'space directions' has shape {directions.shape}, "
            "expected three 3-vectors"
        )
    origin = np.asarray(header.get("space origin", [0.0, 0.0, 0.0]), dtype=np.float64)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise UnsupportedFormatError(f"{file_path}: invalid 'space origin' {origin.tolist()}")
    if space is None:
        signs = np.ones(3)
    else:
        signs = lps_flip_for_space(space)
        if signs is None:
            if str(space).strip().lower() not in _UNKNOWN_SPACES:
                raise UnsupportedFormatError(f"{file_path}: unknown NRRD space {space!r}")
            signs = np.ones(3)
            warnings.append(
                f"{file_path}: NRRD space {space!r} is not a patient frame; read as LPS"
            )
    affine = np.eye(4)
    # Rows of 'space directions' are the i, j, k axis vectors: they become columns.
    affine[:3, :3] = (directions * signs).T
    affine[:3, 3] = origin * signs
    if arr.dtype.kind not in "uif" and arr.dtype != np.bool_:
        raise UnsupportedFormatError(f"{file_path}: NRRD type {arr.dtype} is not a scalar number")
    return _finish(reporter, file_path, arr, affine, str(header.get("content", "")), warnings)


def load_nifti(
    path,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> Volume:
    """Load a NIfTI-1/2 (.nii, .nii.gz) as a :class:`Volume` in LPS (first volume of 4D)."""
    import nibabel

    file_path, reporter = _start(path, progress, cancel)
    try:
        image = nibabel.load(str(file_path))
    except Exception as exc:  # nibabel raises ImageFileError, OSError, EOFError...
        raise UnreadableFileError(f"{file_path}: unreadable NIfTI file ({exc})") from exc
    if not hasattr(image, "header") or not hasattr(image.header, "get_sform"):
        raise UnsupportedFormatError(f"{file_path}: not a NIfTI image ({type(image).__name__})")
    warnings: list[str] = []
    shape = tuple(int(n) for n in image.shape)
    if len(shape) < 3:
        shape = shape + (1,) * (3 - len(shape))
    extra = shape[3:]
    try:
        if extra and int(np.prod(extra)) > 1:
            warnings.append(
                f"{file_path}: {len(shape)}D image {shape}; loaded the first 3D volume only"
            )
            index = (slice(None),) * 3 + (0,) * len(extra)
            data = np.asanyarray(image.dataobj[index])
        else:
            data = np.asanyarray(image.dataobj).reshape(shape[:3])
    except Exception as exc:  # truncated data, bad compression
        raise UnreadableFileError(f"{file_path}: cannot read the voxel data ({exc})") from exc
    reporter.report(0.7, "placing the volume in patient space")
    header = image.header
    _, sform_code = header.get_sform(coded=True)
    _, qform_code = header.get_qform(coded=True)
    if not sform_code and not qform_code:
        warnings.append(
            f"{file_path}: NIfTI without sform or qform; orientation unknown "
            "(nibabel's voxel-size fallback used)"
        )
    ras_affine = np.asarray(image.affine, dtype=np.float64)
    if data.dtype.kind == "c":
        raise UnsupportedFormatError(f"{file_path}: complex NIfTI data is not supported")
    return _finish(
        reporter,
        file_path,
        np.ascontiguousarray(np.transpose(data, (2, 1, 0)), dtype=np.float32),
        LPS_RAS_FLIP @ ras_affine,
        _nifti_description(header),
        warnings,
    )


def _start(
    path, progress: ProgressCallback | None, cancel: CancelCallback | None
) -> tuple[Path, ProgressReporter]:
    """The file's path and a progress reporter at 0; UnreadableFileError when it is missing."""
    file_path = Path(path)
    reporter = ProgressReporter(progress, cancel)
    reporter.report(0.0, f"reading {file_path.name}")
    if not file_path.is_file():
        raise UnreadableFileError(f"{file_path}: no such file")
    return file_path, reporter


def _finish(
    reporter: ProgressReporter,
    file_path: Path,
    voxels: np.ndarray,
    ijk_to_lps: np.ndarray,
    description: str,
    warnings: list[str],
) -> Volume:
    """The loaded :class:`Volume` (voxels (k, j, i), 4x4 affine), progress reported at 1."""
    volume = Volume(
        voxels,
        ijk_to_lps,
        VolumeMetadata(
            series_description=description, source=str(file_path), warnings=tuple(warnings)
        ),
    )
    reporter.report(1.0, f"loaded {file_path.name}")
    return volume


def _nifti_description(header) -> str:
    try:
        raw = header["descrip"].item()
    except (KeyError, ValueError, AttributeError):
        return ""
    if isinstance(raw, bytes):
        raw = raw.split(b"\x00", 1)[0].decode("latin-1", errors="replace")
    return str(raw).strip()
