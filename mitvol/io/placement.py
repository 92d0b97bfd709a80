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

**World convention.** mitvol's world frame is RAS+: +x towards the subject's right,
+y anterior, +z superior, in the file's units (mm for medical scans), the frame of
NIfTI's affine. Every reader converts the file's own frame into it before it
returns (``origin`` and ``axes`` of a volume are always RAS): a NRRD in
``left-posterior-superior`` (what ITK and 3D Slicer write) has its x and y
coordinates negated (:func:`space_to_ras`). The anchors ``center`` and ``corner``
ignore ``axes`` and ``origin`` (the voxel grid as stored, index x along world +x),
so they too give the same image for the same voxels whatever frame the file named.

All functions here are pure float64 numpy; :mod:`mitvol.io.scene_dict` turns them
into Mitsuba transforms.
"""

from __future__ import annotations

import numpy as np

from .volume_data import check_dims, check_spacing

ANCHORS = ("center", "corner", "file")

#: Named coordinate frames → (the sign of each axis against RAS, the space's dimension).
#: Keys are lower case with separators removed (NRRD and teem accept "RAS",
#: "right-anterior-superior", "right_anterior_superior", any case). A frame's
#: coordinate c is the world (RAS) coordinate ``sign · c``: the map is a diagonal
#: of ±1, its own inverse. DICOM's patient frame is LPS. ``scanner-xyz`` and
#: ``3D-right-handed`` name no anatomy: their coordinates are taken as world
#: coordinates unchanged. A left-handed frame has no defined relation to RAS
#: (which axis to mirror is a guess), so it is refused. ``-time`` variants have a
#: fourth (time) coordinate after the three spatial ones.
_SPACE_NAMES = {
    "right-anterior-superior": ("ras", (1.0, 1.0, 1.0)),
    "left-anterior-superior": ("las", (-1.0, 1.0, 1.0)),
    "left-posterior-superior": ("lps", (-1.0, -1.0, 1.0)),
    "scanner-xyz": (None, (1.0, 1.0, 1.0)),
    "3D-right-handed": ("3drh", (1.0, 1.0, 1.0)),
}
SPACES: dict[str, tuple[tuple[float, float, float], int]] = {}
for _name, (_short, _signs) in _SPACE_NAMES.items():
    for _key, _dim in ((_name, 3), (_name + "-time", 4)):
        SPACES[_key.replace("-", "").lower()] = (_signs, _dim)
    if _short is not None:
        SPACES[_short] = (_signs, 3)
        SPACES[_short + "t"] = (_signs, 4)
_LEFT_HANDED = {"3dlefthanded", "3dlh", "3dlefthandedtime", "3dlht"}


def _space_key(space) -> str:
    return "".join(c for c in str(space).lower() if c not in "-_ \t")


def space_dimension(space, source: str = "<header>", field: str = "space") -> int:
    """3 for a spatial frame, 4 for its ``-time`` variant; refuses unknown names."""
    return _space_entry(space, source, field)[1]


def space_to_ras(space, source: str = "<header>", field: str = "space") -> np.ndarray:
    """The 3×3 diagonal of ±1 that takes coordinates in the named frame ``space``
    (``"LPS"``, ``"left-posterior-superior"``, ``"RAS"``, ...; see :data:`SPACES`) to
    mitvol's RAS world, and back (it is its own inverse). A refusal starts with
    ``source`` (the file) and names ``field``."""
    return np.diag(_space_entry(space, source, field)[0])


def _space_entry(space, source, field):
    key = _space_key(space)
    if key in _LEFT_HANDED:
        raise ValueError(f"{source}: {field} is {space!r}, a left-handed frame with no defined relation to "
                         "mitvol's RAS world: expected an anatomical space (right-anterior-superior, "
                         "left-anterior-superior, left-posterior-superior), scanner-xyz or 3D-right-handed")
    if key not in SPACES:
        raise ValueError(f"{source}: {field} is {space!r}, which is not a space mitvol knows: expected "
                         "right-anterior-superior (RAS), left-anterior-superior (LAS), "
                         "left-posterior-superior (LPS), scanner-xyz or 3D-right-handed "
                         "(or one of them with -time)")
    return SPACES[key]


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
                             "(a .raw or .npy file, a NRRD without space origin, a NIfTI with neither "
                             "sform nor qform code set): use anchor "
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
