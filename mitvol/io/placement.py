"""Where a volume sits in the world: its box from dims × spacing.

A volume of ``(X, Y, Z)`` voxels of size ``(sx, sy, sz)`` fills a box with edges
``(X·sx, Y·sy, Z·sz)``: every voxel is a cell of ``spacing`` with its sample at the
cell's centre, as in Mitsuba's ``gridvolume`` (texel centres at ``(i + ½)/n``). So a
64³ volume with spacing 1×1×2 is a box 64 × 64 × 128, twice as deep as wide.

The box is Mitsuba's ``cube`` shape, ``[-1, 1]³`` in its local frame, placed by a
4×4 affine ``to_world`` (:func:`box_to_world`). Three anchors:

==========  ==========================================================================
anchor      the box
==========  ==========================================================================
center      (default) axis aligned, its centre at the world origin: a scan of any size
            is where a default camera looks, whatever the file's origin says
corner      axis aligned, its min corner at the world origin: voxel ``(i, j, k)``'s
            centre is at ``((i + ½)·sx, (j + ½)·sy, (k + ½)·sz)``
file        the file's own ``origin`` (centre of voxel (0, 0, 0)) and ``axes``
            (directions of the index axes), e.g. a NRRD's space origin and directions
==========  ==========================================================================

A grid volume fills the box when its ``[0, 1]³`` maps onto the box's ``[-1, 1]³``:
:func:`grid_to_world` = ``box_to_world · translate(-1) · scale(2)``.

All functions here are pure float64 numpy; :mod:`mitvol.io.scene_dict` turns them
into Mitsuba transforms.
"""

from __future__ import annotations

import numpy as np

from .volume_data import check_dims, check_spacing

ANCHORS = ("center", "corner", "file")


def check_anchor(anchor: str, parameter: str = "anchor") -> str:
    key = str(anchor).strip().lower()
    if key not in ANCHORS:
        raise ValueError(f"{parameter} = {anchor!r} is invalid: expected one of {', '.join(ANCHORS)}")
    return key


def box_to_world(dims, spacing=(1.0, 1.0, 1.0), anchor="center", origin=None, axes=None) -> np.ndarray:
    """The 4×4 matrix mapping the cube ``[-1, 1]³`` onto the volume's box.

    ``origin`` and ``axes`` are used by ``anchor="file"`` only (``axes`` default:
    the world axes); that anchor refuses a volume without an origin.
    """
    dims = np.asarray(check_dims(dims), np.float64)
    spacing = np.asarray(check_spacing(spacing), np.float64)
    anchor = check_anchor(anchor)
    half = 0.5 * dims * spacing
    m = np.eye(4)
    if anchor == "file":
        if origin is None:
            raise ValueError("anchor = 'file' needs the file's origin, and this volume has none "
                             "(a .raw or .npy file, or a NRRD without space origin): use anchor "
                             "'center' or 'corner'")
        rot = np.eye(3) if axes is None else np.asarray(axes, np.float64)
        first = np.asarray(origin, np.float64)
        # From the centre of voxel 0 to the box centre: (n - 1)/2 voxels along each axis.
        m[:3, :3] = rot * half
        m[:3, 3] = first + rot @ ((dims - 1.0) * 0.5 * spacing)
    else:
        m[:3, :3] = np.diag(half)
        if anchor == "corner":
            m[:3, 3] = half
    return m


def volume_box_to_world(volume, anchor="center", to_world=None) -> np.ndarray:
    """:func:`box_to_world` of a :class:`~mitvol.io.VolumeData` or ``VolumeInfo``,
    then the extra world transform ``to_world`` (4×4, default identity)."""
    m = box_to_world(volume.dims, volume.spacing, anchor, volume.origin, volume.axes)
    return m if to_world is None else np.asarray(to_world, np.float64) @ m


def grid_to_world(box: np.ndarray) -> np.ndarray:
    """The ``to_world`` of a grid volume that fills the box ``box`` (a :func:`box_to_world`):
    ``box · translate(-1, -1, -1) · scale(2)``, so the grid's ``[0, 1]³`` lands on ``[-1, 1]³``."""
    unit_to_cube = np.diag([2.0, 2.0, 2.0, 1.0])
    unit_to_cube[:3, 3] = -1.0
    return np.asarray(box, np.float64) @ unit_to_cube


def voxel_center(box: np.ndarray, dims, index) -> np.ndarray:
    """World position of the centre of voxel ``index = (i, j, k)`` of a volume of
    ``dims`` voxels placed by ``box``."""
    dims = np.asarray(check_dims(dims), np.float64)
    local = 2.0 * (np.asarray(index, np.float64) + 0.5) / dims - 1.0
    return (np.asarray(box, np.float64) @ np.append(local, 1.0))[:3]
