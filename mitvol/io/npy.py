"""numpy ``.npy`` arrays.

The array is the volume in mitvol's own order: shape ``(Z, Y, X)`` or
``(Z, Y, X, C)``; a Fortran-ordered file is read into C order with the same
indices. An ``.npy`` file has no spacing: give it as the ``spacing`` option
(default ``(1, 1, 1)``). Object arrays (pickles) are refused, never executed.

=============  ==============  ==============================================
option         default         meaning
=============  ==============  ==============================================
spacing        ``(1, 1, 1)``   ``(sx, sy, sz)``, voxel size in world units
=============  ==============  ==============================================
"""

from __future__ import annotations

import os
import tokenize

import numpy as np

from .files import atomic_write, check_size, in_file, read_array, require_file, write_array
from .volume_data import VolumeData, VolumeInfo, dtype_name

EXTENSIONS = (".npy",)


def _header(path: str):
    """``(shape, dtype, fortran_order, data_offset)`` of the ``.npy`` file at ``path``."""
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            raise ValueError(f"{path}: the file is empty: expected a .npy array")
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"format version {version} is not supported: expected 1.0 or 2.0")
        except ValueError as e:
            text = str(e)
            if "<ast." in text or "Cannot parse header" in text:
                text = _NOT_A_HEADER      # numpy's words name Python's parser, not the file
            raise ValueError(f"{path}: not a readable .npy file: {text}") from None
        except (SyntaxError, tokenize.TokenError):
            # numpy tokenizes the header before it evaluates it; a cut or garbled
            # header fails there, with the tokenizer's own exceptions
            raise ValueError(f"{path}: not a readable .npy file: {_NOT_A_HEADER}") from None
        return shape, dtype, fortran, f.tell()


#: What a .npy header is, for the message about one that is not.
_NOT_A_HEADER = ("the header is not a dictionary of 'descr', 'fortran_order' and 'shape' "
                 "as numpy writes it")


def read_info(path, spacing=(1.0, 1.0, 1.0)) -> VolumeInfo:
    path = require_file(path)
    shape, dtype, _, offset = _header(path)
    if dtype.hasobject:
        raise ValueError(f"{path}: holds Python objects (dtype {dtype}): expected a numeric array")
    if len(shape) not in (3, 4):
        raise ValueError(f"{path}: array of shape {shape}: expected (Z, Y, X) or (Z, Y, X, C)")
    try:
        name = dtype_name(dtype)
        z, y, x = shape[:3]
        channels = shape[3] if len(shape) == 4 else 1
        info = VolumeInfo((x, y, z), name, channels, spacing, source=path)
    except ValueError as e:
        raise in_file(path, e) from None
    check_size(path, os.path.getsize(path), offset + info.voxel_count * dtype.itemsize,
               f"the header (shape {shape}, {dtype_name(dtype)}, {offset} header bytes)")
    return info


def read(path, spacing=(1.0, 1.0, 1.0), progress=None, float32=False) -> VolumeData:
    """Read a ``.npy`` array; ``float32``: its values as float32, widened in place
    (:func:`~mitvol.io.files.read_array`)."""
    info = read_info(path, spacing)
    shape, dtype, fortran, offset = _header(info.source)
    data = read_array(info.source, offset, dtype, info.voxel_count, progress, float32)
    data = data.reshape(shape, order="F" if fortran else "C")
    return VolumeData(np.ascontiguousarray(data), info.spacing, source=info.source)


def write(path, volume: VolumeData, progress=None) -> None:
    """Write ``volume.data`` as a C-ordered ``.npy`` (the spacing is not stored)."""
    data = np.ascontiguousarray(volume.data)
    with atomic_write(path) as tmp, open(tmp, "wb") as f:
        np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(data))
        write_array(f, data, progress)
