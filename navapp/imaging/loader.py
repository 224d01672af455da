"""One entry point for every volume format: :func:`load_volume`."""

from __future__ import annotations

from pathlib import Path

from navapp.imaging.dicom import load_dicom_file, load_dicom_folder
from navapp.imaging.errors import UnsupportedFormatError, VolumeLoadError
from navapp.imaging.nrrd_nifti import load_nifti, load_nrrd
from navapp.imaging.progress import CancelCallback, ProgressCallback
from navapp.imaging.volume import Volume

__all__ = ["load_volume", "volume_format"]


def _has_dicom_preamble(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            head = fh.read(132)
    except OSError as exc:
        raise VolumeLoadError(f"{path}: cannot open ({exc.strerror or exc})") from exc
    return len(head) == 132 and head[128:132] == b"DICM"


def volume_format(path) -> str:
    """ "dicom-folder", "dicom", "nrrd" or "nifti" for ``path``; raises for anything else."""
    p = Path(path)
    if not p.exists():
        raise VolumeLoadError(f"{p}: no such file or folder")
    if p.is_dir():
        return "dicom-folder"
    name = p.name.lower()
    if name.endswith((".nrrd", ".nhdr")):
        return "nrrd"
    if name.endswith((".nii", ".nii.gz")):
        return "nifti"
    if name.endswith(".dcm") or _has_dicom_preamble(p):
        return "dicom"
    raise UnsupportedFormatError(
        f"{p}: unknown volume format (expected a DICOM folder or file, .nrrd/.nhdr, .nii/.nii.gz)"
    )


def load_volume(
    path,
    *,
    series_uid: str | None = None,
    irregular: str = "refuse",
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> Volume:
    """Load a volume in patient space (LPS mm) from any supported source.

    Args:
        path: a folder (DICOM series, searched recursively), a DICOM file (an Enhanced
            MR multi-frame volume or one slice), a .nrrd/.nhdr or a .nii/.nii.gz file.
        series_uid: for a folder, the SeriesInstanceUID to load (default: the largest
            MR series, see :func:`navapp.imaging.dicom.list_dicom_series`).
        irregular: DICOM only; "refuse" (default) raises on a gap or non-uniform slice
            spacing, "resample" interpolates onto a uniform grid (noted in the warnings).
        progress: ``progress(fraction, message)``, fractions non-decreasing, last 1.0.
        cancel: ``cancel() -> bool`` polled while loading; True raises LoadCancelled.

    Returns:
        A :class:`Volume`; non-fatal notes are in ``volume.metadata.warnings``.

    Raises:
        navapp.imaging.errors.VolumeLoadError (an InputError) or a subclass, naming the
        file and the problem; LoadCancelled when cancelled.
    """
    kind = volume_format(path)
    if kind == "dicom-folder":
        return load_dicom_folder(
            path, series_uid=series_uid, irregular=irregular, progress=progress, cancel=cancel
        )
    if series_uid is not None and kind != "dicom":
        raise VolumeLoadError(f"{path}: series_uid applies to DICOM folders only")
    if kind == "dicom":
        volume = load_dicom_file(path, irregular=irregular, progress=progress, cancel=cancel)
        if series_uid is not None and volume.metadata.series_uid != str(series_uid):
            raise VolumeLoadError(
                f"{path}: belongs to series {volume.metadata.series_uid}, not {series_uid}"
            )
        return volume
    if kind == "nrrd":
        return load_nrrd(path, progress=progress, cancel=cancel)
    return load_nifti(path, progress=progress, cancel=cancel)
