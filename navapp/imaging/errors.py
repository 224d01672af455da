"""Errors raised while loading volumes.

Every loader failure is an :class:`navapp.errors.InputError` subclass whose message
names the file (or folder) and the problem, so the CLI prints one line and the GUI a
message box. :class:`LoadCancelled` is not an input error: the user asked to stop.
"""

from __future__ import annotations

from navapp.errors import InputError, NavappError

__all__ = [
    "DicomSeriesError",
    "LoadCancelled",
    "UnreadableFileError",
    "UnsupportedFormatError",
    "VolumeLoadError",
]


class VolumeLoadError(InputError):
    """A file or folder that does not give a volume."""


class UnreadableFileError(VolumeLoadError):
    """A file that cannot be read or decoded (truncated, corrupt, missing pixel data)."""


class UnsupportedFormatError(VolumeLoadError):
    """A path whose format navapp does not read (or a NRRD/NIfTI layout it does not support)."""


class DicomSeriesError(VolumeLoadError):
    """An inconsistent DICOM series: gap, duplicated position, mixed orientations or sizes."""


class LoadCancelled(NavappError):
    """Loading stopped because the ``cancel()`` callable returned True."""
