"""The common result of every reader: the voxels, and where they sit in space.

Axis order, once for all of mitvol:

* On disk (``.raw``, ``.nrrd``, ``.vol``) the voxel at index ``(x, y, z)`` is stored
  at position ``x + X·(y + Y·z)``: x varies fastest.
* In memory that is the C-ordered numpy array ``data[z, y, x]`` (shape ``(Z, Y, X)``,
  or ``(Z, Y, X, C)`` with ``C`` channels, channels fastest), exactly what
  ``np.fromfile(...).reshape(Z, Y, X)`` gives and what ``mi.VolumeGrid`` takes.
* In Mitsuba the grid coordinate ``(u, v, w) ∈ [0, 1]³`` of a ``gridvolume`` is
  ``((x + ½)/X, (y + ½)/Y, (z + ½)/Z)`` at the centre of voxel ``(x, y, z)``: file x
  is the grid's local x axis, and so on.

``spacing`` is ``(sx, sy, sz)``, in x, y, z order like the file indices (not in the
array's z, y, x order), in world units per voxel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

#: Voxel types mitvol reads and writes, by the name used on the command line, in
#: ``.raw`` file names and in the ``dtype`` parameter of the plugins.
DTYPES = {
    "uint8": np.uint8,
    "int8": np.int8,
    "uint16": np.uint16,
    "int16": np.int16,
    "uint32": np.uint32,
    "int32": np.int32,
    "float32": np.float32,
    "float64": np.float64,
}

#: Byte orders, by name, as numpy spells them.
BYTE_ORDERS = {"little": "<", "big": ">"}


def parse_dtype(name, parameter: str = "dtype") -> np.dtype:
    """The numpy dtype called ``name`` (a key of :data:`DTYPES`), or a clear error."""
    key = str(name).strip().lower()
    if key not in DTYPES:
        raise ValueError(f"{parameter} = {name!r} is not a supported voxel type: "
                         f"expected one of {', '.join(DTYPES)}")
    return np.dtype(DTYPES[key])


def dtype_name(dtype) -> str:
    """The :data:`DTYPES` name of a numpy dtype (byte order ignored), or a clear error."""
    dt = np.dtype(dtype).newbyteorder("=")
    for name, t in DTYPES.items():
        if np.dtype(t) == dt:
            return name
    raise ValueError(f"voxel type {np.dtype(dtype)} is not supported: expected one of {', '.join(DTYPES)}")


def with_byte_order(dtype: np.dtype, byte_order: str, parameter: str = "byte_order") -> np.dtype:
    """``dtype`` in the byte order called ``byte_order`` ("little" or "big")."""
    key = str(byte_order).strip().lower()
    if key not in BYTE_ORDERS:
        raise ValueError(f"{parameter} = {byte_order!r} is invalid: expected 'little' or 'big'")
    return np.dtype(dtype).newbyteorder(BYTE_ORDERS[key])


def check_spacing(spacing, parameter: str = "spacing") -> tuple[float, float, float]:
    """``spacing`` as three finite positive floats ``(sx, sy, sz)``, or a clear error."""
    try:
        values = tuple(float(s) for s in spacing)
    except (TypeError, ValueError):
        raise ValueError(f"{parameter} = {spacing!r} is invalid: expected three numbers (sx, sy, sz)") from None
    if len(values) != 3 or not all(math.isfinite(s) and s > 0.0 for s in values):
        raise ValueError(f"{parameter} = {spacing!r} is invalid: expected three finite values > 0 (sx, sy, sz)")
    return values


def check_dims(dims, parameter: str = "dims") -> tuple[int, int, int]:
    """``dims`` as three positive ints ``(X, Y, Z)``, or a clear error."""
    try:
        values = tuple(int(d) for d in dims)
        exact = all(float(d) == int(d) for d in dims)
    except (TypeError, ValueError):
        raise ValueError(f"{parameter} = {dims!r} is invalid: expected three integers (X, Y, Z)") from None
    if len(values) != 3 or not exact or min(values) < 1:
        raise ValueError(f"{parameter} = {dims!r} is invalid: expected three integers >= 1 (X, Y, Z)")
    return values


def check_origin(origin, source: str):
    """``origin`` as three finite floats, or None."""
    if origin is None:
        return None
    try:
        values = tuple(float(o) for o in origin)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 3 or not all(math.isfinite(o) for o in values):
        raise ValueError(f"{source}: origin = {origin!r} is invalid: expected three finite numbers")
    return values


def check_axes(axes, source: str):
    """``axes`` as an invertible float64 3×3 matrix with unit columns, or None."""
    if axes is None:
        return None
    m = np.asarray(axes, np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-9:
        raise ValueError(f"{source}: axes = {axes!r} is invalid: expected an invertible 3×3 matrix "
                         "whose columns are the world directions of the x, y and z index axes")
    return m / np.linalg.norm(m, axis=0)


class _Placed:
    """What :class:`VolumeInfo` and :class:`VolumeData` share: size and placement."""

    @property
    def extent(self) -> tuple[float, float, float]:
        """The box's edge lengths ``dims × spacing`` (each voxel a cell of ``spacing``)."""
        return tuple(n * s for n, s in zip(self.dims, self.spacing))

    def describe(self) -> str:
        """One line for messages and the command line."""
        x, y, z = self.dims
        ch = "" if self.channels == 1 else f", {self.channels} channels"
        sp = "×".join(f"{s:g}" for s in self.spacing)
        return f"{x}x{y}x{z} {self.dtype_name}{ch}, spacing {sp}"


@dataclasses.dataclass(frozen=True)
class VolumeInfo(_Placed):
    """What a file's header (or name) says, before any voxel is read.

    ``dims``: ``(X, Y, Z)``; ``dtype_name``: a key of :data:`DTYPES`; ``channels``;
    ``spacing``, ``origin``, ``axes``, ``source`` as in :class:`VolumeData`.
    """

    dims: tuple[int, int, int]
    dtype_name: str
    channels: int = 1
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    origin: tuple[float, float, float] | None = None
    axes: np.ndarray | None = None
    source: str = "<header>"

    def __post_init__(self):
        object.__setattr__(self, "dims", check_dims(self.dims))
        parse_dtype(self.dtype_name)
        if int(self.channels) < 1:
            raise ValueError(f"{self.source}: channels = {self.channels} is invalid: expected a value >= 1")
        object.__setattr__(self, "channels", int(self.channels))
        object.__setattr__(self, "spacing", check_spacing(self.spacing))
        object.__setattr__(self, "origin", check_origin(self.origin, self.source))
        object.__setattr__(self, "axes", check_axes(self.axes, self.source))

    @property
    def voxel_count(self) -> int:
        x, y, z = self.dims
        return x * y * z * self.channels

    @property
    def shape(self) -> tuple[int, ...]:
        """The numpy shape of the data: ``(Z, Y, X)`` or ``(Z, Y, X, C)``."""
        x, y, z = self.dims
        return (z, y, x) if self.channels == 1 else (z, y, x, self.channels)


@dataclasses.dataclass(frozen=True)
class VolumeData(_Placed):
    """A volume as read from a file.

    ``data``: the voxels, a numpy array of shape ``(Z, Y, X)`` or ``(Z, Y, X, C)`` in
    native byte order and one of the :data:`DTYPES`, exactly the values the file
    holds (never normalised or converted).
    ``spacing``: ``(sx, sy, sz)``, the voxel size in world units.
    ``origin``: the world position of the *centre* of voxel ``(0, 0, 0)`` as the file
    states it (NRRD's ``space origin``, the NIfTI affine, the ``.vol`` bounding box),
    or None. World positions and directions are in mitvol's RAS+ frame (NIfTI's):
    readers convert the file's frame (an NRRD's ``space``, e.g. LPS) into it, see
    :func:`mitvol.io.placement.space_to_ras`.
    ``axes``: a 3×3 matrix whose columns are the unit world directions of the file's
    x, y and z index axes (NRRD's ``space directions`` normalised), or None for the
    world axes.
    ``source``: where it was read from, for messages.
    ``metadata``: what else the file states that mitvol keeps, by the file's own tag
    names (a DICOM series: ``WindowCenter``, ``WindowWidth``); empty for most formats.

    Placement in a scene (:mod:`mitvol.io.placement`) centres the box at the world
    origin by default and uses ``origin``/``axes`` only when asked to.
    """

    data: np.ndarray
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    origin: tuple[float, float, float] | None = None
    axes: np.ndarray | None = None
    source: str = "<array>"
    metadata: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "metadata", dict(self.metadata))    # the caller's dict stays theirs
        data = self.data
        if not isinstance(data, np.ndarray) or data.ndim not in (3, 4):
            raise ValueError(f"{self.source}: volume data must be a numpy array of shape (Z, Y, X) "
                             f"or (Z, Y, X, C), got {getattr(data, 'shape', type(data).__name__)}")
        dtype_name(data.dtype)
        if min(data.shape) < 1:
            raise ValueError(f"{self.source}: volume data shape {data.shape} has an empty axis")
        object.__setattr__(self, "spacing", check_spacing(self.spacing))
        object.__setattr__(self, "origin", check_origin(self.origin, self.source))
        object.__setattr__(self, "axes", check_axes(self.axes, self.source))

    @property
    def dims(self) -> tuple[int, int, int]:
        """``(X, Y, Z)``: the number of voxels along the file's x, y and z axes."""
        z, y, x = self.data.shape[:3]
        return x, y, z

    @property
    def channels(self) -> int:
        return 1 if self.data.ndim == 3 else self.data.shape[3]

    @property
    def dtype_name(self) -> str:
        return dtype_name(self.data.dtype)

    @property
    def info(self) -> VolumeInfo:
        return VolumeInfo(self.dims, self.dtype_name, self.channels, self.spacing,
                          self.origin, self.axes, self.source)
