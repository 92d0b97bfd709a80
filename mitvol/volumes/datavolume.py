"""The ``datavolume`` plugin: a volume file (.raw, .nrrd, .vol, .npy) as a grid volume."""

from __future__ import annotations

import mitsuba as mi

from .. import io
from ..io.placement import check_anchor
from ..io.props import matrix, read_request
from ..io.scene_dict import NORMALIZE


def _choice(props, key, default, allowed, plugin):
    value = str(props.get(key, default)).strip().lower()
    if value not in allowed:
        raise ValueError(f'{plugin}: {key} = "{value}" is invalid: expected one of {", ".join(allowed)}')
    return value


def create(props: mi.Properties):
    r"""
    .. _volume-datavolume:

    Volume file (:monosp:`datavolume`)
    ----------------------------------

    .. pluginparameters::

     * - filename, format, dims, dtype, byte_order, channels, offset, spacing, series, resample
       - |string|, ...
       - The file and how to read it: see :mod:`mitvol.io.props` (``.raw`` needs
         dims and dtype unless its name says them, e.g. ``bonsai_256x256x256_uint8.raw``;
         a DICOM series is a folder or a DICOMDIR, ``series`` picks one of several and
         ``resample`` regularises gaps and tilts, see :mod:`mitvol.io.dicom`).
     * - normalize
       - |string|
       - ``none`` (the file's values), ``dtype`` (unsigned integers / type maximum) or
         ``minmax`` (to [0, 1] over the volume). (Default: none)
     * - anchor
       - |string|
       - Where the box of ``dims × spacing`` sits before ``to_world``: ``center``
         (centred at the origin), ``corner`` (min corner at the origin) or ``file``
         (the file's origin and axes). (Default: center)
     * - to_world
       - |transform|
       - Moves the placed box in the world. (Default: none)
     * - filter_type, wrap_mode
       - |string|
       - As for ``gridvolume``. (Default: trilinear, clamp)

    Reads the file when the scene loads and gives Mitsuba's own ``gridvolume`` with
    the voxels (float32, 4 bytes per voxel and channel) and a ``to_world`` that puts
    the grid's ``[0, 1]³`` onto the volume's box: ``to_world · box · translate(-1) ·
    scale(2)``, with ``box`` from :func:`mitvol.io.box_to_world`. So it works wherever
    a ``gridvolume`` does (``heterogeneous`` under ``volpath`` and ``raymarch``, mitvol's
    media), at native speed, and ``mi.traverse`` shows its ``data`` as usual.

    The enclosing shape must be the same box: a ``volumebox`` shape with the same
    file parameters, or a ``cube`` whose ``to_world`` is ``to_world · box``, i.e. for
    the centred anchor ``scale(X·sx/2, Y·sy/2, Z·sz/2)`` then ``to_world``.

    .. tabs::

        .. code-tab:: xml

            <volume type="datavolume" name="sigma_t">
                <string name="filename" value="data/bonsai_256x256x256_uint8.raw"/>
                <string name="normalize" value="dtype"/>
            </volume>

    Why a factory rather than a ``mi.Volume`` subclass: Mitsuba 3.9 has no
    ``register_volume``; a factory registered through ``register_texture`` is found
    by the XML parser for a ``<volume>`` tag and by ``mi.load_dict``, and returning
    the native ``gridvolume`` keeps the C++ lookups, the ``sigma_t.data`` parameter
    and ``volpath``'s majorant exactly as they are for a ``.vol`` file.
    """
    plugin = "datavolume"
    path, fmt, options = read_request(props, plugin)
    normalize = _choice(props, "normalize", "none", NORMALIZE, plugin)
    anchor = check_anchor(props.get("anchor", "center"), f"{plugin}: anchor")
    filter_type = _choice(props, "filter_type", "trilinear", ("trilinear", "nearest"), plugin)
    wrap_mode = _choice(props, "wrap_mode", "clamp", ("clamp", "repeat", "mirror"), plugin)
    # Read as float32 where the grid takes the file's values (widened in place: a
    # uint8 scan peaks at 4 bytes per voxel, not 5), and handed to the grid uncopied
    volume = io.load(path, format=fmt, float32=(normalize == "none"), **options)
    grid = mi.load_dict(io.gridvolume_dict(volume, normalize, anchor, matrix(props),
                                           filter_type, wrap_mode, copy=False))
    grid.set_id(props.id())
    return grid


mi.register_texture("datavolume", create)
