"""Mitsuba's binary grid format ``.vol``, read and written.

Layout (Mitsuba 3 ``src/volumes/grid.cpp``), all little endian:

======  =====================================================================
bytes   content
======  =====================================================================
0–2     ``b"VOL"``
3       version, ``3``
4–7     int32 encoding: ``1`` = float32 (the only one Mitsuba 3 reads)
8–19    int32 ``X``, ``Y``, ``Z``
20–23   int32 channels
24–47   float32 bounding box: ``xmin, ymin, zmin, xmax, ymax, zmax``
48–     float32 voxels ``[z][y][x][c]``
======  =====================================================================

The bounding box is where the file says the grid's outer faces lie (Mitsuba uses it
only with ``use_grid_bbox=true``). mitvol reads it as the placement: spacing =
box size / dims, origin = the centre of voxel (0, 0, 0). Files written by
``mi.VolumeGrid.write`` hold the unit box ``[0, 1]³``, so they read as a volume one
unit wide, as Mitsuba renders them. mitvol writes the box of the volume's own
spacing, centred at the origin unless the volume has an origin.

A ``.vol`` holds float32 only: writing other types converts them, exactly for
8- and 16-bit integers and float32, with rounding for larger ones (a warning says
so). Axes (rotations) cannot be stored and are dropped, with a warning.
"""

from __future__ import annotations

import os
import struct
import warnings

import numpy as np

from .files import atomic_write, check_size, read_array, require_file, write_array
from .volume_data import VolumeData, VolumeInfo

EXTENSIONS = (".vol",)

HEADER_BYTES = 48
_HEAD = struct.Struct("<3sBi3ii6f")


def _parse_header(path: str, head: bytes):
    if not head:
        raise ValueError(f"{path}: the file is empty: expected a .vol header of {HEADER_BYTES} bytes")
    if not head.startswith(b"VOL"[:len(head)]):
        # a short file that is not a .vol at all is named as such, not as truncated
        raise ValueError(f"{path}: not a Mitsuba .vol file: expected the bytes b'VOL' first, "
                         f"found {head[:3]!r}")
    if len(head) < HEADER_BYTES:
        raise ValueError(f"{path}: file holds {len(head)} bytes, but a .vol header needs {HEADER_BYTES}: "
                         "the file is truncated")
    magic, version, encoding, x, y, z, channels, *bbox = _HEAD.unpack(head[:HEADER_BYTES])
    if magic != b"VOL":
        raise ValueError(f"{path}: not a Mitsuba .vol file: expected the bytes b'VOL' first, found {magic!r}")
    if version != 3:
        raise ValueError(f"{path}: .vol version is {version}: expected 3")
    if encoding != 1:
        raise ValueError(f"{path}: .vol encoding is {encoding}: expected 1 (float32), the only one "
                         "Mitsuba 3 reads")
    if min(x, y, z) < 1 or channels < 1:
        raise ValueError(f"{path}: .vol header gives {x}x{y}x{z} voxels and {channels} channels: "
                         "expected positive sizes")
    return (x, y, z), channels, np.array(bbox, np.float64).reshape(2, 3)


def read_info(path) -> VolumeInfo:
    path = require_file(path)
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES)
    dims, channels, bbox = _parse_header(path, head)
    x, y, z = dims
    ch = f" × {channels} channels" if channels > 1 else ""
    check_size(path, os.path.getsize(path), HEADER_BYTES + 4 * x * y * z * channels,
               f"the header ({x}×{y}×{z}{ch} float32 voxels + {HEADER_BYTES} header bytes)")
    size = bbox[1] - bbox[0]
    if not np.all(np.isfinite(bbox)) or np.any(size <= 0.0):
        raise ValueError(f"{path}: .vol bounding box {bbox.tolist()} is empty or not finite: "
                         "expected min < max on every axis")
    spacing = size / np.array(dims)
    origin = bbox[0] + 0.5 * spacing
    return VolumeInfo(dims, "float32", channels, tuple(spacing), tuple(origin), source=path)


def read(path, progress=None) -> VolumeData:
    info = read_info(path)
    data = read_array(info.source, HEADER_BYTES, np.dtype("<f4"), info.voxel_count, progress)
    return VolumeData(data.reshape(info.shape), info.spacing, info.origin, source=info.source)


def bounding_box(volume) -> np.ndarray:
    """``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``: the volume's own box, from its
    origin (centre of the first voxel) or centred at the world origin without one."""
    extent = np.asarray(volume.extent, np.float64)
    if volume.origin is None:
        lo = -0.5 * extent
    else:
        lo = np.asarray(volume.origin) - 0.5 * np.asarray(volume.spacing)
    return np.stack([lo, lo + extent])


def as_float32(volume: VolumeData) -> np.ndarray:
    """The voxels as float32, warning when that changes a value."""
    data = volume.data
    out = data.astype(np.float32)
    if data.dtype.itemsize > 2 and data.dtype != np.float32:
        back = out.astype(data.dtype)
        if not np.array_equal(back, data):
            n = int(np.count_nonzero(back != data))
            warnings.warn(f"{volume.source}: {n} of {data.size} {data.dtype} voxels are not exactly "
                          "representable in float32 (.vol's only type) and were rounded", stacklevel=3)
    return out


def write(path, volume: VolumeData, progress=None) -> None:
    """Write ``volume`` as a ``.vol`` file (float32), atomically."""
    if volume.axes is not None and not np.allclose(volume.axes, np.eye(3)):
        warnings.warn(f"{volume.source}: a .vol file cannot store the axis directions "
                      f"{volume.axes.tolist()}; they are dropped", stacklevel=2)
    data = as_float32(volume)
    x, y, z = volume.dims
    bbox = bounding_box(volume).astype(np.float32)
    head = _HEAD.pack(b"VOL", 3, 1, x, y, z, volume.channels, *bbox.ravel())
    with atomic_write(path) as tmp, open(tmp, "wb") as f:
        f.write(head)
        write_array(f, data.astype("<f4", copy=False), progress)
