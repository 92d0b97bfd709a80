"""Headerless ``.raw`` volumes.

A ``.raw`` file is nothing but the voxels, x fastest, then y, then z (and, with
several channels, the channels of a voxel next to each other before it). What the
bytes mean comes from the caller or from the file name, in the convention of the
Open SciVis datasets: ``NAME_XxYxZ_DTYPE.raw``, e.g. ``bonsai_256x256x256_uint8.raw``
or ``carp_256x256x512_uint16.raw`` (little endian, as those files are).

Options (keyword arguments of :func:`read` and :func:`read_info`):

=============  ==========================  ==============================================
name           default                     meaning
=============  ==========================  ==============================================
dims           from the file name          ``(X, Y, Z)``, voxels along x, y, z
dtype          from the file name          one of :data:`~mitvol.io.volume_data.DTYPES`
byte_order     ``"little"``                ``"little"`` or ``"big"`` (ignored for 8 bit)
spacing        ``(1, 1, 1)``               ``(sx, sy, sz)``, voxel size in world units
channels       1                           values per voxel, interleaved
offset         0                           bytes to skip before the voxels (a header)
=============  ==========================  ==============================================

Given dims or dtype that contradict the file name are refused rather than silently
preferred, and so is a file whose size is not ``offset + X·Y·Z·channels·itemsize``
(the message names both byte counts).
"""

from __future__ import annotations

import os
import re


from .files import (atomic_write, check_count, check_size, in_file, read_array, require_file,
                    write_array)
from .volume_data import (DTYPES, VolumeData, VolumeInfo, check_dims, dtype_name, parse_dtype,
                          with_byte_order)

EXTENSIONS = (".raw",)

_NAME = re.compile(r"_(\d+)x(\d+)x(\d+)_([a-z0-9]+)\.raw$", re.IGNORECASE)


def parse_name(path: str):
    """``((X, Y, Z), dtype)`` from an Open SciVis file name, or None if it has none.

    A name with the ``_XxYxZ_TYPE.raw`` pattern but an unknown type is an error: it
    states a layout that mitvol cannot honour.
    """
    m = _NAME.search(os.path.basename(os.fspath(path)))
    if m is None:
        return None
    dims = tuple(int(g) for g in m.groups()[:3])
    if m.group(4).lower() not in DTYPES:
        raise ValueError(f"{path}: the file name gives the voxel type {m.group(4)!r}, which is not "
                         f"supported: expected one of {', '.join(DTYPES)}")
    return dims, parse_dtype(m.group(4))


def scivis_name(stem: str, dims, dtype) -> str:
    """The Open SciVis file name ``STEM_XxYxZ_DTYPE.raw``."""
    x, y, z = check_dims(dims)
    return f"{stem}_{x}x{y}x{z}_{dtype_name(dtype)}.raw"


def _layout(path, dims, dtype):
    """The dims and dtype to use: the caller's, the name's, and refusal if they differ."""
    named = parse_name(path)
    if dims is not None:
        dims = check_dims(dims)
    if dtype is not None:
        dtype = parse_dtype(dtype)
    if named is not None:
        if dims is not None and dims != named[0]:
            raise ValueError(f"{path}: dims = {dims} contradicts the file name, which says "
                             f"{'x'.join(map(str, named[0]))}")
        if dtype is not None and dtype != named[1]:
            raise ValueError(f"{path}: dtype = {dtype_name(dtype)!r} contradicts the file name, "
                             f"which says {dtype_name(named[1])!r}")
        dims, dtype = dims or named[0], dtype or named[1]
    if dims is None or dtype is None:
        missing = " and ".join(n for n, v in (("dims", dims), ("dtype", dtype)) if v is None)
        raise ValueError(f"{path}: a .raw file has no header: give {missing}, or name the file "
                         f"NAME_XxYxZ_TYPE.raw (e.g. bonsai_256x256x256_uint8.raw) with TYPE one of "
                         f"{', '.join(DTYPES)}")
    return dims, dtype


def read_info(path, dims=None, dtype=None, byte_order="little", spacing=(1.0, 1.0, 1.0),
              channels=1, offset=0) -> VolumeInfo:
    """What ``path`` holds, checked against its size, without reading the voxels."""
    path = require_file(path)
    try:
        dims, dt = _layout(path, dims, dtype)
        with_byte_order(dt, byte_order)
        offset = check_count(offset, "offset", 0, path)
        channels = check_count(channels, "channels", 1, path)
        info = VolumeInfo(dims, dtype_name(dt), channels, spacing, source=path)
    except ValueError as e:
        raise in_file(path, e) from None
    x, y, z = dims
    ch = f" × {info.channels} channels" if info.channels > 1 else ""
    head = f" + {offset} header bytes" if offset else ""
    check_size(path, os.path.getsize(path), offset + info.voxel_count * dt.itemsize,
               f"{x}×{y}×{z}{ch} {dtype_name(dt)} voxels{head}")
    return info


def read(path, dims=None, dtype=None, byte_order="little", spacing=(1.0, 1.0, 1.0),
         channels=1, offset=0, progress=None, float32=False) -> VolumeData:
    """Read a ``.raw`` volume (see the module's option table).

    ``progress(n)``, if given, is called with the number of bytes of each chunk read;
    ``float32``: the voxels as float32, widened in place (:func:`~mitvol.io.files.read_array`).
    """
    info = read_info(path, dims, dtype, byte_order, spacing, channels, offset)
    dt = with_byte_order(parse_dtype(info.dtype_name), byte_order)
    data = read_array(info.source, int(offset), dt, info.voxel_count, progress, float32)
    return VolumeData(data.reshape(info.shape), info.spacing, source=info.source)


def write(path, volume: VolumeData, byte_order="little", progress=None) -> None:
    """Write ``volume``'s voxels, as they are, to a headerless ``.raw`` file.

    The file keeps neither dims, dtype nor spacing: name it with :func:`scivis_name`
    so that :func:`read` finds the first two again.
    """
    dt = with_byte_order(volume.data.dtype, byte_order)
    with atomic_write(path) as tmp, open(tmp, "wb") as f:
        write_array(f, volume.data.astype(dt, copy=False), progress)
