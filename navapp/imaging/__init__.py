"""navapp.imaging: volumes in patient space (LPS mm) from DICOM, NRRD and NIfTI.

Pure numpy/pydicom/nibabel/pynrrd; imports neither Qt nor VTK.
"""

from navapp.imaging.errors import (
    DicomSeriesError,
    LoadCancelled,
    UnreadableFileError,
    UnsupportedFormatError,
    VolumeLoadError,
)
from navapp.imaging.volume import Volume, VolumeError, VolumeMetadata

__all__ = [
    "DicomSeriesError",
    "LoadCancelled",
    "UnreadableFileError",
    "UnsupportedFormatError",
    "Volume",
    "VolumeError",
    "VolumeLoadError",
    "VolumeMetadata",
]
