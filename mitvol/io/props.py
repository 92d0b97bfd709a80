"""Reading a volume file from a Mitsuba plugin's properties.

The ``datavolume`` volume and the ``volumebox`` shape take the same file
parameters; this module turns them into a call of :func:`mitvol.io.load`:

===========  ===============  ================================================================
name         type             meaning
===========  ===============  ================================================================
filename     |string|         the file (.raw, .nrrd, .nhdr, .vol, .npy, .nii, .nii.gz, .dcm,
                              a DICOMDIR, or a folder: a DICOM series or a Zarr store),
                              resolved like any Mitsuba file: relative to the scene's folder
dataset      |string|         instead of filename: a scan of :mod:`mitvol.datasets`
                              (e.g. ``mni152_t1``)
format       |string|         the format, when the extension does not say it
dims         |string|/vector  ``.raw``: ``"256x256x178"``, ``"256 256 178"`` or a vector
dtype        |string|         ``.raw``: uint8, int8, uint16, int16, uint32, int32, float32, float64
byte_order   |string|         ``.raw``: little (default) or big
channels     |int|            ``.raw``: values per voxel (default 1)
offset       |int|            ``.raw``: header bytes to skip (default 0)
spacing      vector/|float|   ``.raw``, ``.npy``: voxel size ``sx, sy, sz`` (default 1, 1, 1);
                              ``.tif``, ``.zarr``: when the file states none; the other
                              formats carry their own
channel      |int|            ``.tif``, ``.zarr``: the channel of a multi-channel image
time         |int|            ``.tif``, ``.zarr``: the time point of a time series
level        |int|            ``.zarr`` (OME-Zarr): the resolution level (default 0, the finest)
series       |string|         DICOM (a folder, a DICOMDIR): the SeriesInstanceUID or SeriesNumber
                              of one series, where the folder holds several
resample     |boolean|        DICOM: resample an irregular or tilted series onto a regular grid
===========  ===============  ================================================================

A parameter the file's format does not take (``dims`` for a ``.nrrd``) is an error.
"""

from __future__ import annotations

import os
import re

import mitsuba as mi
import numpy as np

from . import format_of, shipped

#: The read options a plugin may forward, and how each is parsed.
_STRING_OPTIONS = ("dtype", "byte_order", "series")
_BOOL_OPTIONS = ("resample",)
_INT_OPTIONS = ("channels", "offset", "channel", "time", "level")


def triple(value, parameter: str, plugin: str) -> tuple[float, float, float]:
    """A vector, a scalar (all three equal) or a string ``"a b c"``/``"a,b,c"``/``"axbxc"``."""
    if isinstance(value, str):
        parts = [p for p in re.split(r"[\s,x×]+", value.strip()) if p]
    elif isinstance(value, (int, float)):
        parts = [value] * 3
    else:
        parts = list(value)
    try:
        values = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 3:
        raise ValueError(f"{plugin}: {parameter} = {value!r} is invalid: expected three numbers, "
                         f'e.g. "256x256x178" or <vector name="{parameter}" value="1, 1, 2"/>')
    return values


def read_request(props: mi.Properties, plugin: str):
    """``(path, format, options)`` for :func:`mitvol.io.load` from ``props``."""
    if ("filename" in props) == ("dataset" in props):
        raise ValueError(f'{plugin}: exactly one of "filename" (a .raw, .nrrd, .nhdr, .vol, .npy, '
                         '.nii, .nii.gz, .tif or .tiff file, a .zarr store or a DICOM series) and '
                         '"dataset" (see mitvol.datasets) is required')
    if "dataset" in props:
        path = shipped.path(str(props["dataset"]))
    else:
        name = str(props["filename"])
        path = str(mi.file_resolver().resolve(name))
        if not os.path.exists(path):     # a directory too: a Zarr store is one
            raise FileNotFoundError(f'{plugin}: filename = "{name}" was not found (resolved to {path})')
    fmt = format_of(path, props["format"] if "format" in props else None)
    options = {}
    if "dims" in props:
        options["dims"] = triple(props["dims"], "dims", plugin)
    if "spacing" in props:
        options["spacing"] = triple(props["spacing"], "spacing", plugin)
    for key in _STRING_OPTIONS:
        if key in props:
            options[key] = str(props[key])
    for key in _BOOL_OPTIONS:
        if key in props:
            options[key] = props[key]       # as given: the reader refuses anything but a boolean
    for key in _INT_OPTIONS:
        if key in props:
            # as given: the reader refuses 8.5 (int() would silently read at byte 8)
            options[key] = props[key]
    return path, fmt, options


def matrix(props: mi.Properties, key: str = "to_world"):
    """The 4×4 numpy matrix of a transform property, or None when absent."""
    if key not in props:
        return None
    return np.array(props[key].matrix, np.float64)
