"""A loaded volume as Mitsuba scene objects: grids, transforms, ``mi.load_dict`` fragments.

Typical use::

    vol = mitvol.io.load("bonsai_256x256x256_uint8.raw")
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raymarch"},
        "sensor": {...},
        "volume": mitvol.io.shape_dict(vol, scale=0.05),
    })

On the device a grid is float32: 4 bytes per voxel and channel, whatever the file's
type (a uint8 scan takes four times its file size).

``normalize`` chooses the values the grid holds:

=========  ===============================================================================
value      grid values
=========  ===============================================================================
none       (default) the file's values, converted to float32 (exact up to 16-bit integers)
dtype      unsigned integers divided by the type's maximum (uint8 / 255, uint16 / 65535):
           [0, 1] in the classic 8-bit convention; refused for other types
minmax     ``(v - min) / (max - min)`` over the volume: [0, 1]; a constant volume gives 0
=========  ===============================================================================
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np

from .finite import finite_voxels
from .placement import grid_to_world, volume_box_to_world

NORMALIZE = ("none", "dtype", "minmax")


def normalized(data: np.ndarray, normalize="none", source="<array>") -> np.ndarray:
    """``data`` as float32 values per ``normalize`` (see the module's table), with
    non-finite voxels replaced as :mod:`mitvol.io.finite` states (after the
    conversion, so that float64 values beyond float32's range are caught too)."""
    mode = str(normalize).strip().lower()
    if mode == "none":
        return finite_voxels(data.astype(np.float32), source)
    if mode == "dtype":
        if data.dtype.kind != "u":
            raise ValueError(f"{source}: normalize = 'dtype' needs unsigned integer voxels, found "
                             f"{data.dtype}: use 'minmax' or 'none'")
        return (data.astype(np.float64) / np.iinfo(data.dtype).max).astype(np.float32)
    if mode == "minmax":
        data = finite_voxels(data, source)
        lo, hi = float(data.min()), float(data.max())
        if not hi > lo:
            return np.zeros(data.shape, np.float32)
        return ((data.astype(np.float64) - lo) / (hi - lo)).astype(np.float32)
    raise ValueError(f"normalize = {normalize!r} is invalid: expected one of {', '.join(NORMALIZE)}")


def transform(matrix) -> mi.ScalarTransform4f:
    """A 4×4 numpy matrix as a Mitsuba scalar transform."""
    return mi.ScalarTransform4f(np.ascontiguousarray(matrix, np.float32))


def volume_grid(volume, normalize="none") -> mi.VolumeGrid:
    """The voxels of ``volume`` as a ``mi.VolumeGrid`` (float32, ``(Z, Y, X, C)``)."""
    data = normalized(volume.data, normalize, volume.source)
    if data.ndim == 3:
        data = data[..., None]
    return mi.VolumeGrid(np.ascontiguousarray(data))


def gridvolume_dict(volume, normalize="none", anchor="center", to_world=None,
                    filter_type="trilinear", wrap_mode="clamp") -> dict:
    """A ``gridvolume`` filling the volume's box (see :mod:`mitvol.io.placement`)."""
    box = volume_box_to_world(volume, anchor, to_world)
    return {
        "type": "gridvolume",
        "grid": volume_grid(volume, normalize),
        "to_world": transform(grid_to_world(box)),
        "filter_type": filter_type,
        "wrap_mode": wrap_mode,
    }


def medium_dict(volume, scale=1.0, albedo=0.0, normalize="none", anchor="center", to_world=None,
                filter_type="trilinear") -> dict:
    """A ``heterogeneous`` medium whose extinction is the volume times ``scale``.

    ``albedo`` 0 (the default) makes it purely absorbing, which is what the
    ``raymarch`` integrator renders and what ``volpath`` then agrees with.
    """
    return {
        "type": "heterogeneous",
        "sigma_t": gridvolume_dict(volume, normalize, anchor, to_world, filter_type),
        "scale": float(scale),
        "albedo": albedo,
    }


def shape_dict(volume, scale=1.0, albedo=0.0, normalize="none", anchor="center", to_world=None,
               filter_type="trilinear", medium=None) -> dict:
    """A ``cube`` with a ``null`` BSDF around the volume's box, filled by
    :func:`medium_dict` or by ``medium`` (a dict or a loaded ``mi.Medium``)."""
    box = volume_box_to_world(volume, anchor, to_world)
    interior = medium if medium is not None else medium_dict(
        volume, scale, albedo, normalize, anchor, to_world, filter_type)
    return {
        "type": "cube",
        "to_world": transform(box),
        "bsdf": {"type": "null"},
        "interior": interior,
    }
