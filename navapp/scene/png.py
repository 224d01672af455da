"""PNG files to and from (H, W, 3) uint8 arrays, row 0 at the top, through VTK."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkIOImage import vtkPNGReader, vtkPNGWriter

from navapp.errors import InputError

__all__ = ["read_png", "write_png"]


def write_png(path, image: np.ndarray) -> Path:
    """Write an (H, W, 3) or (H, W, 4) uint8 array as a PNG; returns the path."""
    array = np.asarray(image)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3|4) uint8 image, got {array.dtype} {array.shape}")
    height, width, channels = array.shape
    data = vtkImageData()
    data.SetDimensions(width, height, 1)
    flat = np.ascontiguousarray(array[::-1]).reshape(-1, channels)
    data.GetPointData().SetScalars(numpy_to_vtk(flat, deep=True))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = vtkPNGWriter()
    writer.SetFileName(str(out))
    writer.SetInputData(data)
    writer.Write()
    if writer.GetErrorCode() != 0 or not out.exists():
        raise OSError(f"could not write PNG {out}")
    return out


def read_png(path) -> np.ndarray:
    """Read a PNG as an (H, W, 3) uint8 array (alpha dropped, grey expanded)."""
    src = Path(path)
    reader = vtkPNGReader()
    if not src.is_file() or not reader.CanReadFile(str(src)):
        raise InputError(f"{src}: not a readable PNG file")
    reader.SetFileName(str(src))
    reader.Update()
    data = reader.GetOutput()
    width, height, _ = data.GetDimensions()
    scalars = vtk_to_numpy(data.GetPointData().GetScalars())
    channels = 1 if scalars.ndim == 1 else scalars.shape[1]
    image = scalars.reshape(height, width, channels)[::-1]
    if channels == 1:
        image = np.repeat(image, 3, axis=2)
    elif channels == 2:
        image = np.repeat(image[:, :, :1], 3, axis=2)
    image = image[:, :, :3]
    if image.dtype != np.uint8:
        image = (
            (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image.astype(np.uint8)
        )
    return np.ascontiguousarray(image)
