"""Zarr v2 and v3 stores and OME-Zarr images (``.zarr``), through zarr 3 (an optional
dependency: ``pip install 'mitvol[zarr]'``), read lazily, brick by brick.

::

    vol = zarr_store.open_volume("cells.ome.zarr", level=1, channel=0)
    vol.shape, vol.chunks, vol.spacing, vol.origin     # (Z, Y, X); (cz, cy, cx); x, y, z order
    brick = vol.read_brick((2, 0, 1), halo=1)          # chunk (2, 0, 1) and one voxel around it
    whole = vol.read()                                 # a VolumeData (refused if it cannot fit)

A store is opened without reading any voxel: :func:`open_volume` returns a
:class:`ZarrVolume` that reads only the chunks a request touches. ``read_brick(index,
brick, halo)`` returns brick ``index = (bz, by, bx)`` of a grid of ``brick``-sized bricks
(by default the array's own chunks, so a brick is exactly the chunks it decodes) with
``halo`` voxels on every side, clamped at the array's edges, as
:func:`mitvol.skipping.brick_slices` cuts an in-memory grid: what the distributed
renderer asks of a data source. ``read()`` materialises the whole array (with a progress
bar on a terminal past 64 MiB), after checking that it fits in this machine's memory: a
``zarr.json`` claiming 10¹² voxels is refused at once, while its ``read_info`` and
``read_brick`` stay lazy.

What a path may be:

* an **OME-Zarr image** (a group with OME-NGFF ``multiscales`` metadata: version 0.4 in
  the group's ``.zattrs``, Zarr v2; version 0.5 under ``"ome"`` in its ``zarr.json``,
  Zarr v3). ``level`` picks the resolution level (``datasets[level]``, 0 the finest).
  The level's ``coordinateTransformations`` (a ``scale``, then an optional
  ``translation``; then those of the multiscale itself, when present) give the spacing
  (the scale of the z, y, x axes, reordered to x, y, z) and the origin (the translation:
  the position of voxel (0, 0, 0)'s centre, OME-NGFF mapping pixel centres). The axes'
  ``unit`` is the spacing's unit (``unit`` of the info); axes in different length units
  are converted to the x axis' unit. OME-NGFF coordinates have no anatomy: they are
  taken as mitvol's world coordinates as they are (``axes`` None; x along world +x).
* a plain **Zarr array** (v2 ``.zarray`` or v3 ``zarr.json``) of three dimensions
  ``(z, y, x)`` (or two, one slice), or with dimension names (v3 ``dimension_names``, v2
  xarray's ``_ARRAY_DIMENSIONS``) among ``t``, ``c``, ``z``, ``y``, ``x``. It has no
  spacing: give ``spacing`` (default 1, 1, 1) and it has no origin.

Axes of type (or name) ``time`` and ``channel``, of more than one entry, need a choice
(``time=``, ``channel=``, 0-based); the refusal names the axes. Space axes named x, y and
z are read by name (an array stored ``(x, y, z)`` is transposed brick by brick), others
by position (the last is x).

Refusals, each one line naming the store: no ``.zarray``/``.zgroup``/``zarr.json``; a
group without multiscales; a multiscales that contradicts itself or its arrays (axes that
do not match an array's dimensions, a scale or translation of the wrong length, a
missing or non-positive scale, a dataset path with no array, an unknown version); a level
out of range; an unsupported voxel type. A chunk that is absent is the array's fill value
(Zarr's rule: sparse arrays store no empty chunk); a chunk that cannot be decoded is refused.

=============  ==========  ======================================================
option         default     meaning
=============  ==========  ======================================================
level          0           OME-Zarr: the resolution level (0: the finest)
channel        None        the channel (0-based), required for several
time           None        the time point (0-based), required for several
spacing        None        ``(sx, sy, sz)``: a plain array's spacing (default
                           1, 1, 1); for OME-Zarr it overrides the metadata's
=============  ==========  ======================================================

Writing (:func:`write`): a Zarr v3 store with OME-NGFF 0.5 metadata: one level, the
array at path ``"0"`` (chunks of ``chunks`` voxels, 64 by default; zstd), axes z, y, x of
type space, the spacing as its ``scale`` and the origin as its ``translation``. OME-NGFF
has no rotation: a volume whose ``axes`` are not the world axes is written without them,
with a warning. The store is built beside the target and renamed into place; an existing
store of that name is replaced only when it is a Zarr store.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import tempfile
import warnings

import numpy as np

from . import chunk_stats
from .files import CHUNK_BYTES, check_count, check_file_name, check_index, in_file, to_native
from .limits import check_allocation
from .progress import bytes_bar
from .volume_data import VolumeData, VolumeInfo, check_spacing, dtype_name

EXTENSIONS = (".zarr",)

#: OME-NGFF versions read.
VERSIONS = ("0.4", "0.5")

#: OME-NGFF's length units (its list of UDUNITS-2 names) in metres, to bring axes in
#: different units to one.
_LENGTH_UNITS = {
    "angstrom": 1e-10, "attometer": 1e-18, "centimeter": 1e-2, "decimeter": 1e-1, "exameter": 1e18,
    "femtometer": 1e-15, "foot": 0.3048, "gigameter": 1e9, "hectometer": 1e2, "inch": 0.0254,
    "kilometer": 1e3, "megameter": 1e6, "meter": 1.0, "micrometer": 1e-6, "mile": 1609.344,
    "millimeter": 1e-3, "nanometer": 1e-9, "parsec": 3.0856775814913673e16, "petameter": 1e15,
    "picometer": 1e-12, "terameter": 1e12, "yard": 0.9144, "yoctometer": 1e-24, "yottameter": 1e24,
    "zeptometer": 1e-21, "zettameter": 1e21,
}


@dataclasses.dataclass(frozen=True)
class ZarrInfo(VolumeInfo):
    """:class:`VolumeInfo`, with the spacing's ``unit`` (None: not named), where the
    spacing came from, the resolution ``level`` read and the number of ``levels``, and
    the ``chunks`` ``(cz, cy, cx)``."""

    unit: str | None = None
    spacing_from: str = ""
    level: int = 0
    levels: int = 1
    chunks: tuple = ()


def _zarr():
    try:
        import zarr
    except ImportError:
        raise ImportError("reading Zarr stores needs zarr: pip install 'mitvol[zarr]' "
                          "(or pip install zarr)") from None
    return zarr


def _open_node(path: str, where: str = ""):
    """The zarr Array or Group at ``path`` (``where`` inside it), or a one-line refusal."""
    zarr = _zarr()
    from zarr.errors import ArrayNotFoundError, GroupNotFoundError, NodeTypeValidationError
    full = os.path.join(path, where) if where else path
    try:
        return zarr.open(store=full, mode="r")
    except (GroupNotFoundError, ArrayNotFoundError, FileNotFoundError, NodeTypeValidationError):
        if where:
            raise ValueError(f"{path}: OME-Zarr multiscales names the dataset path {where!r}, but the store "
                             f"has no array there: expected a .zarray (Zarr v2) or zarr.json (Zarr v3) "
                             f"in {full}") from None
        raise ValueError(f"{path}: not a Zarr store: no .zarray or .zgroup (Zarr v2) and no zarr.json "
                         "(Zarr v3) metadata found") from None
    except Exception as e:      # malformed JSON, unknown codecs, bad metadata fields
        raise ValueError(f"{path}: Zarr metadata{f' of {where!r}' if where else ''} could not be read: "
                         f"{' '.join(str(e).split())}") from None


# ----------------------------------------------------------------- axes and metadata

@dataclasses.dataclass(frozen=True)
class _Axis:
    name: str
    kind: str                 # "space", "time", "channel" or another OME type ("" unnamed)
    unit: str | None = None


def _roles(path: str, axes: list[_Axis], shape: tuple) -> tuple[list, str]:
    """Per array axis: "z", "y", "x", "t", "c" or None (an axis of length 1 otherwise
    unread); refuses what cannot be read as one scalar volume."""
    described = "axes " + ", ".join(f"{a.name or '?'} ({n})" for a, n in zip(axes, shape))
    space = [i for i, a in enumerate(axes) if a.kind == "space"]
    if len(space) not in (2, 3):
        raise ValueError(f"{path}: Zarr {described}: expected 3 space axes (z, y, x), or 2 (y, x)")
    names = [axes[i].name.lower() for i in space]
    letters = "zyx"[3 - len(space):]
    if sorted(names) == sorted(letters):
        role = {i: axes[i].name.lower() for i in space}          # by name: (x, y, z) order too
    else:
        role = dict(zip(space, letters))                          # by position: the last is x
    roles = []
    for i, (a, n) in enumerate(zip(axes, shape)):
        if i in role:
            roles.append(role[i])
        elif a.kind in ("time", "channel"):
            roles.append(a.kind[0])
        elif n == 1:
            roles.append(None)
        else:
            raise ValueError(f"{path}: Zarr {described}: axis {a.name!r} of type {a.kind or 'unknown'!r} "
                             f"has {n} entries: expected space, time or channel axes (others of length 1)")
    for r in "tc":
        if roles.count(r) > 1:
            what = "time" if r == "t" else "channel"
            raise ValueError(f"{path}: Zarr {described}: more than one {what} axis: which one {what}= "
                             "picks is ambiguous")
    return roles, described


def _ome_metadata(path: str, attrs: dict):
    """``(version, multiscale)`` of an OME-Zarr group's attributes, or None."""
    ome = attrs.get("ome")
    if isinstance(ome, dict) and "multiscales" in ome:
        version, multiscales = str(ome.get("version", "")), ome["multiscales"]
    elif "multiscales" in attrs:
        multiscales = attrs["multiscales"]
        first = multiscales[0] if isinstance(multiscales, list) and multiscales else {}
        version = str(first.get("version", "")) if isinstance(first, dict) else ""
    else:
        return None
    if version not in VERSIONS:
        raise ValueError(f"{path}: OME-Zarr version {version or '(none)'!r} is not read: expected one of "
                         f"{', '.join(VERSIONS)}")
    if not isinstance(multiscales, list) or not multiscales or not isinstance(multiscales[0], dict):
        raise ValueError(f"{path}: OME-Zarr multiscales = {multiscales!r}: expected a list of at least one "
                         "multiscale (the first is read)")
    return version, multiscales[0]


def _ome_axes(path: str, ms: dict) -> list[_Axis]:
    axes = ms.get("axes")
    if not isinstance(axes, list) or not axes:
        raise ValueError(f"{path}: OME-Zarr multiscales axes = {axes!r}: expected a list of axes "
                         "(name, type, unit)")
    out = []
    for a in axes:
        if not isinstance(a, dict) or not isinstance(a.get("name"), str):
            raise ValueError(f"{path}: OME-Zarr axis {a!r} is invalid: expected an object with a name")
        unit = a.get("unit")
        out.append(_Axis(a["name"], str(a.get("type", "")), str(unit) if unit else None))
    if len({a.name for a in out}) != len(out):
        raise ValueError(f"{path}: OME-Zarr axes {[a.name for a in out]} repeat a name: expected unique names")
    return out


def _transform(path: str, transforms, n: int, where: str, required: bool):
    """``(scale, translation)`` of a list of OME coordinate transformations for ``n`` axes."""
    if transforms is None and not required:
        return np.ones(n), np.zeros(n)
    if not isinstance(transforms, list) or not transforms:
        raise ValueError(f"{path}: OME-Zarr {where} coordinateTransformations = {transforms!r}: "
                         "expected a list of a scale and an optional translation")
    kinds = [t.get("type") if isinstance(t, dict) else None for t in transforms]
    if kinds not in (["scale"], ["scale", "translation"]) and not (kinds == ["identity"] and not required):
        raise ValueError(f"{path}: OME-Zarr {where} coordinateTransformations of types {kinds}: expected "
                         "['scale'] or ['scale', 'translation'] (a scale first, given inline)")
    if kinds == ["identity"]:
        return np.ones(n), np.zeros(n)
    values = []
    for t, kind in zip(transforms, kinds):
        v = t.get(kind)
        try:
            v = np.array(v, np.float64)
        except (TypeError, ValueError):
            v = np.zeros(0)
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: OME-Zarr {where} {kind} = {t.get(kind)!r}: expected {n} finite "
                             f"numbers, one per axis")
        values.append(v)
    scale = values[0]
    translation = values[1] if len(values) > 1 else np.zeros(n)
    return scale, translation


def _common_unit(path: str, units: list) -> tuple[str | None, list[float]]:
    """The unit of the spacing (the x axis'), and the factor that brings each axis to it."""
    named = [u for u in units if u]
    if len(set(named)) <= 1:
        return (named[0] if named else None), [1.0] * len(units)
    unknown = [u for u in named if u not in _LENGTH_UNITS]
    if unknown:
        raise ValueError(f"{path}: OME-Zarr space axes have units {units}, and {unknown[0]!r} is not an "
                         "OME-NGFF length unit: expected one unit, or known length units to convert")
    target = units[0] or named[0]           # units are in x, y, z order
    return target, [(_LENGTH_UNITS[u] / _LENGTH_UNITS[target]) if u else 1.0 for u in units]


# ----------------------------------------------------------------- the lazy volume

class ZarrVolume:
    """One scalar volume in a Zarr store, read lazily (see the module's docstring).

    ``shape`` ``(Z, Y, X)``, ``dims`` ``(X, Y, Z)``, ``dtype``, ``chunks`` ``(cz, cy, cx)``,
    ``spacing`` and ``origin`` in x, y, z order (``origin`` None for a plain array),
    ``unit``, ``level`` and ``levels``, ``source``. ``axes`` is always None: OME-NGFF
    has no rotation.
    """

    axes = None

    def __init__(self, path, array, roles, select, spacing, origin, unit, spacing_from, level, levels):
        self.source = path
        self._array = array
        self._roles = roles            # per array axis: "z", "y", "x", "t", "c" or None
        self._select = select          # per array axis: the index of a chosen/unread axis
        self.spacing = spacing
        self.origin = origin
        self.unit = unit
        self.spacing_from = spacing_from
        self.level = level
        self.levels = levels
        shape = dict(zip(roles, array.shape))
        chunks = dict(zip(roles, array.chunks))
        self.shape = tuple(int(shape.get(r, 1)) for r in "zyx")
        self.chunks = tuple(int(chunks.get(r, 1)) for r in "zyx")
        dtype = np.dtype(array.dtype)
        try:
            dtype_name(dtype)
        except ValueError as e:
            raise in_file(path, e) from None
        self.dtype = dtype.newbyteorder("=")

    @property
    def dims(self) -> tuple[int, int, int]:
        z, y, x = self.shape
        return x, y, z

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize

    @property
    def info(self) -> ZarrInfo:
        return ZarrInfo(self.dims, dtype_name(self.dtype), 1, self.spacing, self.origin, None, self.source,
                        unit=self.unit, spacing_from=self.spacing_from, level=self.level,
                        levels=self.levels, chunks=self.chunks)

    # -- attributes: mitvol's per-chunk statistics (mitvol.io.chunk_stats)

    @property
    def spatial(self) -> bool:
        """Whether the array is exactly (z, y, x): the arrays chunk statistics describe."""
        return list(self._roles) == ["z", "y", "x"]

    @property
    def axis_roles(self) -> tuple:
        return tuple(self._roles)

    @property
    def attrs(self) -> dict:
        """The array's own attributes (not the OME-Zarr group's)."""
        return dict(self._array.attrs)

    def writable_attrs(self):
        """The array's attributes, opened for writing (the store is otherwise opened read-only)."""
        root = getattr(self._array.store, "root", None)
        if root is None:
            raise ValueError(f"{self.source}: attributes can be written into a store on a local disk only")
        return _zarr().open_array(store=str(root), path=self._array.path, mode="r+").attrs

    # -- bricks

    def _brick(self, brick) -> tuple[int, int, int]:
        if brick is None:
            return self.chunks
        values = (brick,) * 3 if np.isscalar(brick) else tuple(brick)
        if len(values) != 3:
            raise ValueError(f"{self.source}: brick = {brick!r} is invalid: expected an integer or three "
                             "(bz, by, bx)")
        return tuple(check_count(b, "brick", 1, self.source) for b in values)

    def brick_count(self, brick=None) -> tuple[int, int, int]:
        """Bricks along z, y, x: ``ceil(shape / brick)`` (the last may be partial)."""
        return tuple(-(-n // b) for n, b in zip(self.shape, self._brick(brick)))

    def brick_slices(self, index, brick=None, halo: int = 1) -> tuple[slice, slice, slice]:
        """Slices ``(z, y, x)`` of brick ``index = (bz, by, bx)`` with ``halo`` voxels around
        it, clamped to the array (as :func:`mitvol.skipping.brick_slices`)."""
        size = self._brick(brick)
        halo = check_count(halo, "halo", 0, self.source)
        count = self.brick_count(size)
        try:
            values = tuple(index)
            exact = len(values) == 3 and all(float(v) == int(v) for v in values)
        except (TypeError, ValueError, OverflowError):
            exact = False
        if not exact or not all(0 <= int(i) < n for i, n in zip(values, count)):
            raise ValueError(f"{self.source}: brick index = {index!r} is invalid: expected (bz, by, bx) with "
                             f"0 <= b < {count} (bricks of {'×'.join(map(str, size))} voxels)")
        return tuple(slice(max(int(i) * b - halo, 0), min((int(i) + 1) * b + halo, n))
                     for i, b, n in zip(values, size, self.shape))

    def read_brick(self, index, brick=None, halo: int = 1) -> np.ndarray:
        """The voxels ``(z, y, x)`` of brick ``index`` with its halo (numpy, native byte
        order); decodes only the chunks it touches."""
        return self.read_region(self.brick_slices(index, brick, halo))

    def read_region(self, zyx) -> np.ndarray:
        """The voxels of the slices ``zyx = (z, y, x)`` (steps of 1), as numpy ``(z, y, x)``."""
        region = dict(zip("zyx", zyx))
        key, kept = [], []
        for r, s in zip(self._roles, self._select):
            if r in region:
                key.append(region[r])
                kept.append(r)
            else:
                key.append(s)
        try:
            data = np.asarray(self._array[tuple(key)])
        except Exception as e:      # a codec's error on a corrupt chunk
            raise ValueError(f"{self.source}: Zarr chunk data could not be decoded (truncated or corrupt): "
                             f"{' '.join(str(e).split())}") from None
        missing = [r for r in "zyx" if r not in kept]
        data = data.reshape(data.shape + (1,) * len(missing))
        kept += missing
        return to_native(np.ascontiguousarray(data.transpose([kept.index(r) for r in "zyx"])))

    # -- everything

    def read(self, progress=None) -> VolumeData:
        """The whole volume as a :class:`VolumeData`, slab by slab of whole chunks;
        refused before any allocation when it cannot fit in memory."""
        check_allocation(self.source, self.shape, self.dtype,
                         ": read it brick by brick (ZarrVolume.read_brick) or pick a coarser level=")
        out = np.empty(self.shape, self.dtype)
        z, y, x = self.shape
        slab = self.chunks[0] * max(1, CHUNK_BYTES // max(1, self.chunks[0] * y * x * self.dtype.itemsize))
        with bytes_bar(self.nbytes, "reading Zarr", progress) as update:
            for z0 in range(0, z, slab):
                part = self.read_region((slice(z0, min(z0 + slab, z)), slice(0, y), slice(0, x)))
                out[z0:z0 + part.shape[0]] = part
                if update is not None:
                    update(part.nbytes)
        return VolumeData(out, self.spacing, self.origin, None, source=self.source)


def open_volume(path, level=None, channel=None, time=None, spacing=None) -> ZarrVolume:
    """The volume at ``path`` (see the module's docstring), without reading a voxel."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file or folder")
    node = _open_node(path)
    attrs = dict(node.attrs)
    if hasattr(node, "shape"):
        return _plain(path, node, attrs, level, channel, time, spacing)
    ome = _ome_metadata(path, attrs)
    if ome is None:
        arrays = sorted(name for name, _ in node.arrays())[:8]
        raise ValueError(f"{path}: Zarr group has no OME-Zarr 'multiscales' metadata: expected an OME-Zarr "
                         f"image or a Zarr array (arrays in the group: {', '.join(arrays) or 'none'}; "
                         "open one by its path)")
    return _ome(path, node, *ome, level, channel, time, spacing)


def _plain(path, array, attrs, level, channel, time, spacing) -> ZarrVolume:
    if level not in (None, 0):
        raise ValueError(f"{path}: level = {level!r} is invalid: a plain Zarr array has one level: expected 0")
    names = getattr(array.metadata, "dimension_names", None) or attrs.get("_ARRAY_DIMENSIONS")
    shape = tuple(array.shape)
    known = {"z": "space", "y": "space", "x": "space", "t": "time", "time": "time", "c": "channel",
             "channel": "channel"}
    if names and len(names) == len(shape) and all(str(n).lower() in known for n in names):
        axes = [_Axis(str(n).lower(), known[str(n).lower()]) for n in names]
    elif len(shape) in (2, 3):
        axes = [_Axis(n, "space") for n in "zyx"[3 - len(shape):]]
    else:
        raise ValueError(f"{path}: Zarr array of shape {shape}: expected 3 dimensions (z, y, x), or dimension "
                         "names among t, c, z, y, x")
    values = (1.0, 1.0, 1.0) if spacing is None else spacing
    try:
        values = check_spacing(values)
    except ValueError as e:
        raise in_file(path, e) from None
    source = "not in a plain Zarr array (1, 1, 1)" if spacing is None else "the spacing option"
    return _volume(path, array, axes, channel, time, values, None, None, source, 0, 1)


def _volume(path, array, axes, channel, time, spacing, origin, unit, source, level, levels) -> ZarrVolume:
    roles, described = _roles(path, axes, tuple(array.shape))
    data = f"Zarr {described}"
    select = []
    for r, n in zip(roles, array.shape):
        if r == "c":
            select.append(check_index(channel, "channel", n, path, data))
        elif r == "t":
            select.append(check_index(time, "time", n, path, data))
        else:
            select.append(0 if r is None else slice(None))
    if "c" not in roles:
        check_index(channel, "channel", 1, path, data, missing="channel")
    if "t" not in roles:
        check_index(time, "time", 1, path, data, missing="time")
    return ZarrVolume(path, array, roles, select, spacing, origin, unit, source, level, levels)


def _ome(path, group, version, ms, level, channel, time, spacing) -> ZarrVolume:
    axes = _ome_axes(path, ms)
    datasets = ms.get("datasets")
    if not isinstance(datasets, list) or not datasets:
        raise ValueError(f"{path}: OME-Zarr multiscales datasets = {datasets!r}: expected a list of at least "
                         "one level (path and coordinateTransformations)")
    level = 0 if level is None else check_count(level, "level", 0, path)
    if level >= len(datasets):
        raise ValueError(f"{path}: level = {level} is invalid: the OME-Zarr image has {len(datasets)} "
                         f"level(s): expected 0 to {len(datasets) - 1}")
    n = len(axes)
    transforms = []
    for k, ds in enumerate(datasets):       # every level's metadata, checked: cheap, and a contradiction anywhere is the file's
        if not isinstance(ds, dict) or not isinstance(ds.get("path"), str):
            raise ValueError(f"{path}: OME-Zarr dataset {k} = {ds!r}: expected an object with a 'path'")
        transforms.append(_transform(path, ds.get("coordinateTransformations"), n, f"level {k}", True))
    outer = _transform(path, ms.get("coordinateTransformations"), n, "multiscale", False)
    array = _open_node(path, datasets[level]["path"])
    if not hasattr(array, "shape"):
        raise ValueError(f"{path}: OME-Zarr dataset path {datasets[level]['path']!r} is a group: expected an array")
    if array.ndim != n:
        raise ValueError(f"{path}: OME-Zarr level {level} ({datasets[level]['path']!r}) has {array.ndim} "
                         f"dimensions {tuple(array.shape)}, but the multiscales axes are {n} "
                         f"({', '.join(a.name for a in axes)}): expected one axis per dimension")
    scale, translation = transforms[level]
    # The multiscale's own transformations apply after the level's
    scale, translation = scale * outer[0], translation * outer[0] + outer[1]
    if np.any(scale <= 0):
        raise ValueError(f"{path}: OME-Zarr level {level} scale = {scale.tolist()}: expected values > 0")
    roles, _ = _roles(path, axes, tuple(array.shape))
    space = {r: i for i, r in enumerate(roles) if r in ("x", "y", "z")}
    units = [axes[space[r]].unit if r in space else None for r in "xyz"]
    unit, factors = _common_unit(path, units)
    file_spacing = tuple(float(scale[space[r]]) * f if r in space else 1.0 for r, f in zip("xyz", factors))
    origin = tuple(float(translation[space[r]]) * f if r in space else 0.0 for r, f in zip("xyz", factors))
    source = f"OME-Zarr {version} coordinateTransformations of level {level}"
    if spacing is not None:
        try:
            file_spacing = check_spacing(spacing)
        except ValueError as e:
            raise in_file(path, e) from None
        source, unit = "the spacing option", None
    return _volume(path, array, axes, channel, time, file_spacing, origin, unit, source, level, len(datasets))


# ----------------------------------------------------------------- reader interface

def read_info(path, level=None, channel=None, time=None, spacing=None) -> ZarrInfo:
    return open_volume(path, level, channel, time, spacing).info


def read(path, level=None, channel=None, time=None, spacing=None, progress=None) -> VolumeData:
    return open_volume(path, level, channel, time, spacing).read(progress)


# ----------------------------------------------------------------- writer

_MARKERS = ("zarr.json", ".zgroup", ".zarray")


@contextlib.contextmanager
def _atomic_store(path: str):
    """A temporary folder beside ``path``, renamed onto it on success. An existing
    ``path`` is replaced only when it is a Zarr store (never a folder of other files)."""
    path = check_file_name(os.fspath(path).rstrip("/\\") or os.fspath(path))
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"{path}: cannot be written: the folder {folder} does not exist")
    if os.path.lexists(path):
        if not os.path.isdir(path):
            raise ValueError(f"{path}: exists and is not a folder: expected a Zarr store to replace or a new name")
        if not any(os.path.exists(os.path.join(path, m)) for m in _MARKERS):
            raise ValueError(f"{path}: exists and is not a Zarr store (no zarr.json, .zgroup or .zarray): "
                             "expected a Zarr store to replace or a new name")
    try:
        tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(path)[:32]}.", dir=folder)
    except OSError as e:
        raise type(e)(f"{path}: cannot be written: {e.strerror or e}") from e
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)        # mkdtemp's folder is private; a store is not
        old = None
        if os.path.lexists(path):
            # a folder cannot be renamed onto a full one: move the old store aside first
            old = tempfile.mkdtemp(prefix=f".{os.path.basename(path)[:32]}.old.", dir=folder)
            os.replace(path, os.path.join(old, "store"))
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write(path, volume: VolumeData, progress=None, chunks=64) -> None:
    """Write a single-channel ``volume`` as a Zarr v3 store with OME-NGFF 0.5 metadata
    (see the module's docstring); ``chunks``: the chunk edge in voxels. The array's
    attributes get its chunks' statistics (:mod:`mitvol.io.chunk_stats`)."""
    zarr = _zarr()
    if volume.channels != 1:
        raise ValueError(f"{path}: mitvol writes single-channel Zarr stores only, got {volume.channels} channels")
    edge = check_count(chunks, "chunks", 1, os.fspath(path))
    if volume.axes is not None and not np.allclose(volume.axes, np.eye(3), atol=1e-9):
        warnings.warn(f"{path}: OME-Zarr holds a scale and a translation only: the volume's axes "
                      f"{np.round(volume.axes, 6).tolist()} (not the world axes) are not written; the grid "
                      "is written along the world axes from its origin", stacklevel=2)
    data = volume.data
    sx, sy, sz = volume.spacing
    origin = volume.origin
    transforms = [{"type": "scale", "scale": [sz, sy, sx]}]
    if origin is not None:
        transforms.append({"type": "translation", "translation": [origin[2], origin[1], origin[0]]})
    with _atomic_store(path) as tmp:
        root = zarr.open_group(tmp, mode="w", zarr_format=3)
        array = root.create_array("0", shape=data.shape, dtype=data.dtype.newbyteorder("<"),
                                  chunks=tuple(min(edge, n) for n in data.shape),
                                  dimension_names=["z", "y", "x"], fill_value=0)
        z = data.shape[0]
        slab = max(1, edge * max(1, CHUNK_BYTES // max(1, edge * data[0].nbytes)))
        counts = {}
        for z0 in range(0, z, slab):
            part = data[z0:z0 + slab]
            array[z0:z0 + slab] = part
            # Each chunk's statistics, and its haloed ones, while its slab is at hand
            # (mitvol.io.chunk_stats): sort-last rendering skips the bricks a transfer
            # function empties unread
            for i, y, x in chunk_stats.chunk_indices(part.shape, array.chunks):
                index = (z0 // array.chunks[0] + i, y, x)       # the slab: whole chunks along z
                counts[index] = chunk_stats.chunk_counts(data.__getitem__, index, data.shape, array.chunks)
            if progress is not None:
                progress(part.nbytes)
        array.attrs[chunk_stats.KEY] = chunk_stats.encode(data.shape, array.chunks, counts)
        root.attrs["ome"] = {"version": "0.5", "multiscales": [{
            "name": os.path.basename(os.fspath(path).rstrip("/\\")),
            "axes": [{"name": a, "type": "space"} for a in "zyx"],
            "datasets": [{"path": "0", "coordinateTransformations": transforms}],
        }]}


def write_chunk_stats(path, counts: dict | None = None, level=None) -> dict:
    """Write the statistics into the array of the Zarr store at ``path`` (an OME-Zarr
    image's ``level``): ``counts`` as found elsewhere (:func:`mitvol.dask.stats.compute`),
    or computed here chunk by chunk (:mod:`mitvol.io.chunk_stats`). Returns the counts."""
    volume = open_volume(path, level=level)
    chunk_stats.check_spatial(volume, path)
    if counts is None:
        counts = chunk_stats.compute(volume)
    value = chunk_stats.encode(volume.shape, volume.chunks, counts)
    volume.writable_attrs()[chunk_stats.KEY] = value
    return counts
