"""Volume files in and out: ``.raw``, ``.nrrd``/``.nhdr``, Mitsuba ``.vol``, ``.npy``, and
NIfTI ``.nii``/``.nii.gz`` when nibabel is installed (the ``datasets`` extra), and DICOM
series (a folder, a list of files, a DICOMDIR: :mod:`.dicom`) when pydicom is (``dicom``),
TIFF stacks and ImageJ hyperstacks (:mod:`.tiff`, the ``tiff`` extra) and Zarr/OME-Zarr
stores, read lazily brick by brick (:mod:`.zarr_store`, the ``zarr`` extra).

::

    vol = mitvol.io.load("bonsai_256x256x256_uint8.raw")        # dims and type from the name
    vol = mitvol.io.load("scan.raw", dims=(512, 512, 300), dtype="int16",
                         byte_order="big", spacing=(0.4, 0.4, 1.25))
    vol = mitvol.io.load("ct.nrrd")                             # spacing from the header
    vol.data            # numpy (Z, Y, X), the file's own values and type
    vol.spacing         # (sx, sy, sz)
    mitvol.io.save("ct.vol", vol)                               # for any Mitsuba scene

:func:`load` and :func:`save` choose the format by the file's extension (or
``format=``); the other keyword arguments are the format's options, listed in
each module's docstring (:mod:`.raw`, :mod:`.nrrd`, :mod:`.vol`, :mod:`.npy`,
:mod:`.nifti`). An
option the format does not have is an error. Every reader checks the file against
what its header or the caller promises before it returns; every writer replaces
its target atomically.

Placement in a scene: :mod:`.placement` (pure numpy) and :mod:`.scene_dict`
(Mitsuba objects and ``mi.load_dict`` fragments).
"""

from __future__ import annotations

import dataclasses
import inspect
import os

import numpy as np

from . import dicom, nifti, npy, nrrd, raw, tiff, vol, zarr_store
from .placement import box_to_world, grid_to_world, volume_box_to_world, voxel_center
from .scene_dict import gridvolume_dict, medium_dict, normalized, shape_dict, volume_grid
from .volume_data import DTYPES, VolumeData, VolumeInfo

#: Format name → module with ``read``, ``read_info``, ``write`` and ``EXTENSIONS``.
FORMATS = {"raw": raw, "nrrd": nrrd, "vol": vol, "npy": npy, "nifti": nifti, "dicom": dicom,
           "tiff": tiff, "zarr": zarr_store}

__all__ = ["DTYPES", "FORMATS", "VolumeData", "VolumeInfo", "box_to_world", "format_of",
           "grid_to_world", "gridvolume_dict", "load", "load_info", "medium_dict", "save",
           "normalized", "shape_dict", "volume_box_to_world", "volume_grid", "voxel_center"]


def format_of(path, format=None) -> str:
    """The format name of ``path``: ``format`` if given, else from the extension."""
    if format is not None:
        key = str(format).strip().lower().lstrip(".")
        key = {"nhdr": "nrrd", "nii": "nifti", "nii.gz": "nifti", "dcm": "dicom", "dicomdir": "dicom",
               "tif": "tiff", "ome.zarr": "zarr"}.get(key, key)
        if key not in FORMATS:
            raise ValueError(f"format = {format!r} is invalid: expected one of {', '.join(FORMATS)}")
        return key
    if isinstance(path, (list, tuple)):         # a list of files: a DICOM series
        return "dicom"
    name = os.path.basename(os.fspath(path)).lower()
    for key, module in FORMATS.items():
        if any(name.endswith(e) for e in module.EXTENSIONS):
            return key
    if os.path.isdir(path) and any(os.path.exists(os.path.join(path, m))
                                   for m in ("zarr.json", ".zgroup", ".zarray")):
        return "zarr"             # a Zarr store named without .zarr (or given as "store/")
    if os.path.isdir(path) or dicom.is_dicom_file(path):    # a folder: a DICOM series; a file
        return "dicom"                                      # named IM0001: DICOM's own marker says
    ext = os.path.splitext(name)[1]
    known = ", ".join(e for m in FORMATS.values() for e in m.EXTENSIONS)
    raise ValueError(f"{path}: extension {ext or '(none)'!r} is not a volume format mitvol knows: "
                     f"expected one of {known} (or pass format=...)")


def _call(function, path, what, options, *args):
    """``function(path, *args, **options)``, refusing options it does not take by name."""
    accepted = [p for p in inspect.signature(function).parameters if p not in ("path", "volume")]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        fmt = function.__module__.rsplit(".", 1)[-1]
        raise TypeError(f"{path}: option(s) {', '.join(unknown)} not understood by the .{fmt} "
                        f"{what}: expected {', '.join(accepted) or 'none'}")
    return function(path, *args, **options)


def load(path, format=None, float32=False, **options) -> VolumeData:
    """Read the volume at ``path`` (see the format modules for ``options``).

    ``float32``: the voxels as float32 (their values converted as ``astype`` does),
    widened in place by the readers that can (.raw, .npy: a uint8 scan then takes 4
    bytes per voxel at its peak instead of 5), converted after reading by the others."""
    read = FORMATS[format_of(path, format)].read
    if float32 and "float32" in inspect.signature(read).parameters:
        return _call(read, path, "reader", {**options, "float32": True})
    volume = _call(read, path, "reader", options)
    if float32 and volume.data.dtype != np.float32:
        volume = dataclasses.replace(volume, data=volume.data.astype(np.float32))
    return volume


def load_info(path, format=None, **options) -> VolumeInfo:
    """What ``path`` holds (dims, type, channels, spacing, origin), without its voxels."""
    options.pop("progress", None)
    return _call(FORMATS[format_of(path, format)].read_info, path, "reader", options)


def save(path, volume: VolumeData, format=None, **options) -> None:
    """Write ``volume`` to ``path``, atomically (see the format modules for ``options``)."""
    _call(FORMATS[format_of(path, format)].write, path, "writer", options, volume)
