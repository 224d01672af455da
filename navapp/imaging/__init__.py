"""navapp.imaging: volumes in patient space (LPS mm) from DICOM, NRRD and NIfTI.

Pure numpy/pydicom/nibabel/pynrrd; imports neither Qt nor VTK.

- :class:`Volume` (voxels (k, j, i) float32 + ``ijk_to_lps`` 4x4 + :class:`VolumeMetadata`).
- :func:`load_volume` (folder -> DICOM series; DICOM file; .nrrd/.nhdr; .nii/.nii.gz),
  :func:`list_dicom_series` / :func:`scan_dicom_folder` (:class:`SeriesInfo`).
- :func:`write_dicom_series`, :func:`write_enhanced_mr` (tests, benchmarks, demo).
- :func:`demo_volume_path`, :func:`load_demo_volume`, :func:`make_phantom`.
"""

from navapp.imaging.dicom import (
    DicomFolderScan,
    SeriesInfo,
    list_dicom_series,
    load_dicom_file,
    load_dicom_folder,
    scan_dicom_folder,
)
from navapp.imaging.dicom_write import (
    DicomWriteOptions,
    rotated_about_center,
    write_dicom_series,
    write_enhanced_mr,
)
from navapp.imaging.errors import (
    DicomSeriesError,
    LoadCancelled,
    UnreadableFileError,
    UnsupportedFormatError,
    VolumeLoadError,
)
from navapp.imaging.loader import load_volume, volume_format
from navapp.imaging.nrrd_nifti import load_nifti, load_nrrd
from navapp.imaging.phantom import PhantomSpec, demo_volume_path, load_demo_volume, make_phantom
from navapp.imaging.progress import ProgressReporter
from navapp.imaging.volume import Volume, VolumeError, VolumeMetadata

__all__ = [
    "DicomFolderScan",
    "DicomSeriesError",
    "DicomWriteOptions",
    "LoadCancelled",
    "PhantomSpec",
    "ProgressReporter",
    "SeriesInfo",
    "UnreadableFileError",
    "UnsupportedFormatError",
    "Volume",
    "VolumeError",
    "VolumeLoadError",
    "VolumeMetadata",
    "demo_volume_path",
    "list_dicom_series",
    "load_demo_volume",
    "load_dicom_file",
    "load_dicom_folder",
    "load_nifti",
    "load_nrrd",
    "load_volume",
    "make_phantom",
    "rotated_about_center",
    "scan_dicom_folder",
    "volume_format",
    "write_dicom_series",
    "write_enhanced_mr",
]
