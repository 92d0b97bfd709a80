"""The ``volumebox`` plugin: the box of a volume file, filled with it, in one shape."""

from __future__ import annotations

import mitsuba as mi

from .. import io
from ..io.placement import check_anchor, volume_box_to_world
from ..io.props import matrix, read_request
from ..io.scene_dict import NORMALIZE, transform
from ..properties import refuse_unread

#: Properties ``volumebox`` takes (the file's, then the box's and its default medium's).
PROPERTIES = ("filename", "dataset", "format", "dims", "dtype", "byte_order", "channels", "offset",
              "spacing", "series", "resample", "anchor", "to_world", "scale", "albedo", "normalize", "filter_type",
              "(a nested interior medium)", "(a nested bsdf)")


def _nested(props: mi.Properties, kind, names, plugin):
    """The nested object of type ``kind`` named one of ``names`` (or unnamed), or None."""
    found = None
    for key in props.keys():
        if props.type(key) != mi.Properties.Type.Object:   # reading a value marks it as read
            continue
        value = props[key]
        if isinstance(value, kind) and (key in names or key.startswith("_arg_")):
            if found is not None:
                raise ValueError(f"{plugin}: at most one nested {kind.__name__} is allowed")
            found = value
    return found


def _albedo(props: mi.Properties):
    if "albedo" not in props:
        return 0.0
    value = props["albedo"]
    if isinstance(value, (int, float)):
        return float(value)
    return {"type": "rgb", "value": [float(c) for c in value]}


def create(props: mi.Properties):
    r"""
    .. _shape-volumebox:

    Volume box (:monosp:`volumebox`)
    --------------------------------

    .. pluginparameters::

     * - filename, format, dims, dtype, byte_order, channels, offset, spacing, series, resample
       - |string|, ...
       - The file and how to read it, as for ``datavolume`` (see :mod:`mitvol.io.props`).
     * - anchor
       - |string|
       - ``center``, ``corner`` or ``file``, as for ``datavolume``. (Default: center)
     * - to_world
       - |transform|
       - Moves the placed box in the world. (Default: none)
     * - scale
       - |float|
       - Extinction per unit of voxel value, the ``heterogeneous`` medium's ``scale``.
         (Default: 1)
     * - albedo
       - |float| or |rgb|
       - The medium's single-scattering albedo. (Default: 0, absorbing only)
     * - normalize, filter_type
       - |string|
       - How voxel values become the grid, as for ``datavolume``. (Default: none, trilinear)
     * - interior
       - |medium|
       - A medium of your own to fill the box instead (e.g. one of mitvol's media
         holding a ``datavolume`` with the same file parameters): the file's header
         is then read for the box only, not its voxels. (Default: a
         ``heterogeneous`` medium of the file's voxels)
     * - (nested)
       - |bsdf|
       - The box's surface. (Default: ``null``, an invisible boundary)

    Gives Mitsuba's own ``cube`` whose ``to_world`` is ``to_world · box``: the box of
    ``dims × spacing`` (each voxel a cell of ``spacing``) placed per ``anchor``, see
    :mod:`mitvol.io.placement`. Without ``interior`` the cube holds a
    ``heterogeneous`` medium whose ``sigma_t`` is a ``gridvolume`` of exactly that
    box, so the shape and the grid can never disagree, and ``volpath`` and
    ``raymarch`` both render it. A 1×1×2 spacing gives a box twice as deep.

    .. tabs::

        .. code-tab:: xml

            <shape type="volumebox">
                <string name="filename" value="data/lobster_301x324x56_uint8.raw"/>
                <vector name="spacing" value="1, 1, 1.4"/>
                <float name="scale" value="0.0002"/>
                <transform name="to_world"><scale value="0.005"/></transform>
            </shape>
    """
    plugin = "volumebox"
    path, fmt, options = read_request(props, plugin)
    anchor = check_anchor(props.get("anchor", "center"), f"{plugin}: anchor")
    to_world = matrix(props)
    medium = _nested(props, mi.Medium, ("interior",), plugin)
    bsdf = _nested(props, mi.BSDF, ("bsdf",), plugin)
    if "exterior" in props:
        raise ValueError(f"{plugin}: an exterior medium is not supported (the box is a volume's boundary)")
    if medium is None:
        normalize = str(props.get("normalize", "none")).strip().lower()
        if normalize not in NORMALIZE:
            raise ValueError(f'{plugin}: normalize = "{normalize}" is invalid: expected one of '
                             f'{", ".join(NORMALIZE)}')
        volume = io.load(path, format=fmt, **options)
        medium = io.medium_dict(volume, float(props.get("scale", 1.0)), _albedo(props), normalize,
                                anchor, to_world, str(props.get("filter_type", "trilinear")))
        placed = volume
    else:
        for key in ("scale", "albedo", "normalize", "filter_type"):
            if key in props:
                raise ValueError(f"{plugin}: {key} is a parameter of the default medium: set it on "
                                 "the nested interior medium instead")
        placed = io.load_info(path, format=fmt, **options)
    refuse_unread(props, plugin, PROPERTIES)
    shape = mi.load_dict({
        "type": "cube",
        "to_world": transform(volume_box_to_world(placed, anchor, to_world)),
        "bsdf": bsdf if bsdf is not None else {"type": "null"},
        "interior": medium,
    })
    shape.set_id(props.id())
    return shape


mi.register_shape("volumebox", create)
