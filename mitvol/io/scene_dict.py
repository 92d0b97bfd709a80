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

import os

import mitsuba as mi
import numpy as np

from .finite import finite_voxels
from .placement import grid_to_world, volume_box_to_world
from .progress import bytes_bar

NORMALIZE = ("none", "dtype", "minmax")


def normalized(data: np.ndarray, normalize="none", source="<array>", copy=True) -> np.ndarray:
    """``data`` as float32 values per ``normalize`` (see the module's table), with
    non-finite voxels replaced as :mod:`mitvol.io.finite` states (after the
    conversion, so that float64 values beyond float32's range are caught too).
    ``copy=False``: finite float32 data with ``normalize = none`` is returned itself
    (for a caller that owns it: a grid made from it shares its memory)."""
    mode = str(normalize).strip().lower()
    if mode == "none":
        converted = data if not copy and data.dtype == np.float32 else _float32(data, lambda v: v, source)
        # Integers (up to uint64's 1.8e19) are finite in float32: no pass to check them
        return converted if data.dtype.kind in "uib" else finite_voxels(converted, source)
    if mode == "dtype":
        if data.dtype.kind != "u":
            raise ValueError(f"{source}: normalize = 'dtype' needs unsigned integer voxels, found "
                             f"{data.dtype}: use 'minmax' or 'none'")
        top = np.iinfo(data.dtype).max
        return _float32(data, lambda v: v.astype(np.float64) / top, source)
    if mode == "minmax":
        data = finite_voxels(data, source)
        lo, hi = float(data.min()), float(data.max())
        if not hi > lo:
            return np.zeros(data.shape, np.float32)
        return _float32(data, lambda v: (v.astype(np.float64) - lo) / (hi - lo), source)
    raise ValueError(f"normalize = {normalize!r} is invalid: expected one of {', '.join(NORMALIZE)}")


def _float32(data: np.ndarray, values, source: str, slab_bytes: int = 16 << 20) -> np.ndarray:
    """``values(data)`` as a new float32 array, slab by slab along the first axis: a
    float64 intermediate of the whole grid would take 8 bytes per voxel (8 GiB for a
    1024³ scan), and a large grid shows its progress (:mod:`mitvol.io.progress`)."""
    out = np.empty(data.shape, np.float32)
    if data.ndim == 0 or data.size == 0:
        out[...] = values(data)
        return out
    step = max(1, slab_bytes // max(1, out[0].nbytes))
    name = os.path.basename(str(source))
    with bytes_bar(out.nbytes, f"float32 grid of {name}") as update:
        for i in range(0, data.shape[0], step):
            out[i:i + step] = values(data[i:i + step])
            if update is not None:
                update(out[i:i + step].nbytes)
    return out


def transform(matrix) -> mi.ScalarTransform4f:
    """A 4×4 numpy matrix as a Mitsuba scalar transform."""
    return mi.ScalarTransform4f(np.ascontiguousarray(matrix, np.float32))


def _voxels(volume, normalize, copy=True) -> np.ndarray:
    """The voxels of ``volume``, normalised, as a contiguous float32 ``(Z, Y, X, C)`` array
    (``copy=False``: its own array where it already is one, see :func:`normalized`)."""
    data = normalized(volume.data, normalize, volume.source, copy)
    if data.ndim == 3:
        data = data[..., None]
    return np.ascontiguousarray(data)


def volume_grid(volume, normalize="none") -> mi.VolumeGrid:
    """The voxels of ``volume`` as a ``mi.VolumeGrid`` (float32, ``(Z, Y, X, C)``)."""
    return mi.VolumeGrid(_voxels(volume, normalize))


def volume_tensor(volume, normalize="none", copy=True) -> mi.TensorXf:
    """The voxels of ``volume`` as a ``mi.TensorXf`` (float32, ``(Z, Y, X, C)``; the
    tensor takes the numpy array's memory: ``copy=False`` shares ``volume.data``'s
    where it is already float32, for a caller that owns it)."""
    return mi.TensorXf(_voxels(volume, normalize, copy))


def gridvolume_dict(volume, normalize="none", anchor="center", to_world=None,
                    filter_type="trilinear", wrap_mode="clamp", copy=True) -> dict:
    """A ``gridvolume`` filling the volume's box (see :mod:`mitvol.io.placement`);
    ``copy`` as for :func:`volume_tensor`."""
    box = volume_box_to_world(volume, anchor, to_world)
    return {
        "type": "gridvolume",
        # A tensor, not a VolumeGrid: numpy's buffer is taken without a copy (a
        # VolumeGrid copies the voxels once more, 1.5 s and 512 MiB for a 512³ scan)
        "data": volume_tensor(volume, normalize, copy),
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


def classified_volume(data, transfer_function=None, to_world=None, value_range=None, scale=1.0,
                      classification="post") -> dict:
    """A box of classified intensity, as a dictionary for ``mi.load_dict`` (a scene entry).

    ``data``: numpy intensities indexed ``[z, y, x]`` (any real dtype; stored as
    float32), filling the box. ``transfer_function``: from :mod:`mitvol.transfer`
    (an object or its dictionary). ``to_world``: where the box goes, as for a Mitsuba
    ``cube`` (it maps ``[-1, 1]³``; default identity), an ``mi.ScalarTransform4f`` or
    a 4×4 array. ``value_range``: ``(min, max)``, ``"dtype"`` (the full range of an
    integer dtype, e.g. 0..255 for uint8) or None (the data's own min and max).
    Returns ``{"type": "cube", …, "interior": {"type": "classified", …}}``::

        scene = mi.load_dict({"type": "scene", "integrator": {"type": "raymarch"},
                              "sensor": ..., "volume": classified_volume(ct, tf)})
    """
    array = np.asarray(data)
    if array.ndim == 4 and array.shape[3] == 1:
        array = array[..., 0]
    if array.ndim != 3:
        raise ValueError(f"classified_volume: data has shape {array.shape}: expected (z, y, x)")
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise ValueError(f"classified_volume: data has dtype {array.dtype}: expected integers or floats")

    if to_world is None:
        box = np.eye(4)
    else:
        box = np.array(to_world.matrix if hasattr(to_world, "matrix") else to_world, np.float64)
        if box.shape != (4, 4):
            raise ValueError(f"classified_volume: to_world has shape {box.shape}: expected 4×4")
    unit_to_cube = np.diag([2.0, 2.0, 2.0, 1.0])
    unit_to_cube[:3, 3] = -1.0                              # [0, 1]³ of the grid onto [-1, 1]³

    medium = {"type": "classified",
              "volume": {"type": "gridvolume",
                         "data": mi.TensorXf(np.ascontiguousarray(array[..., None], np.float32)),
                         "to_world": mi.ScalarTransform4f(box @ unit_to_cube)},
              "scale": float(scale),
              "classification": classification}
    if transfer_function is not None:
        medium["transfer_function"] = transfer_function
    if isinstance(value_range, str):
        if value_range != "dtype" or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(f'classified_volume: value_range = "{value_range}" is invalid: expected '
                             '(min, max), None, or "dtype" for integer data')
        info = np.iinfo(array.dtype)
        value_range = (info.min, info.max)
    if value_range is not None:
        medium["range_min"], medium["range_max"] = (float(x) for x in value_range)
    return {"type": "cube", "to_world": mi.ScalarTransform4f(box), "bsdf": {"type": "null"},
            "interior": medium}
