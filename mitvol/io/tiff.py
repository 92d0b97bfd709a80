"""TIFF stacks and ImageJ hyperstacks (``.tif``, ``.tiff``), through tifffile (an optional
dependency: ``pip install 'mitvol[tiff]'``).

A stack's pages are its z slices: page ``k`` is ``data[k]``, its rows ``y`` (row 0 the
first stored, the top of the image as a viewer shows it) and its columns ``x``. The
file's first image series is read (tifffile's ``series[0]``). Its axes (tifffile's
letters) decide what is what:

======================  ==================================================================
axes                    read as
======================  ==================================================================
``Y``, ``X``            the rows and columns of every slice (required)
``Z``                   the slices; without a ``Z``, a single unnamed stack axis (``Q``
                        or ``I``: a plain multi-page file) is the slices; neither: one slice
``C`` or ``S``          channels (``S``: samples of an RGB page): pick one with
                        ``channel=`` (0-based); two channel axes are refused
``T``                   time points: pick one with ``time=`` (0-based)
anything else           refused, naming the axes, unless it has length 1
======================  ==================================================================

A file with several channels or time points and no choice is refused in one line that
names its axes and their lengths: reading all of them as one volume would be a guess.
Only the pages of the chosen channel and time point are decoded (ImageJ stores a
hyperstack as one page per z, c, t).

Spacing ``(sx, sy, sz)``, in this order of preference:

1. the ``spacing`` option, when given (it overrides what the file says);
2. ImageJ metadata: ``sx = 1/XResolution``, ``sy = 1/YResolution``, ``sz`` its
   ``spacing``, all in its ``unit``;
3. OME-XML (an OME-TIFF): ``PhysicalSizeX/Y/Z`` (in their units, µm by default);
4. ``XResolution``/``YResolution`` with ``ResolutionUnit`` (inch or centimetre: converted
   to millimetres; none: as is) for x and y, and the ``spacing`` of tifffile's own JSON
   description (what :func:`write` stores for types ImageJ cannot hold) for z.

An axis none of these states gets 1, with a warning that names it. The info's
``spacing_from`` says which source was used, ``unit`` the unit when the file names one.
TIFF has no anatomy and no origin: ``origin`` and ``axes`` are None (the grid as stored).

Types: 8-, 16- and 32-bit integers, 32- and 64-bit floats (float16 is read as float32,
exactly). Every page's data must lie inside the file, and the file must hold as many
pages as its metadata describes, before anything is decoded (a truncated file is refused,
never read as a shorter stack or as zeros); the decoded array is checked against the
machine's memory before it is allocated.

=============  ==========  ======================================================
option         default     meaning
=============  ==========  ======================================================
spacing        None        ``(sx, sy, sz)``: overrides the file's spacing
channel        None        the channel to read (0-based), required for several
time           None        the time point to read (0-based), required for several
=============  ==========  ======================================================
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import warnings
import xml.etree.ElementTree as ET

import numpy as np

from .files import CHUNK_BYTES, atomic_write, check_index, describe_bytes, in_file, require_file, to_native
from .limits import check_allocation
from .volume_data import VolumeData, VolumeInfo, check_spacing, dtype_name

EXTENSIONS = (".tif", ".tiff")

#: Types ImageJ's hyperstacks hold; others are written as a plain TIFF (see :func:`write`).
IMAGEJ_DTYPES = ("uint8", "uint16", "int16", "float32")

#: TIFF ResolutionUnit codes → millimetres per unit (None: no unit, taken as is).
_RESOLUTION_UNITS = {1: None, 2: 25.4, 3: 10.0}

#: OME length units (the schema's symbols) → millimetres.
_OME_UNITS_MM = {"m": 1e3, "cm": 10.0, "mm": 1.0, "µm": 1e-3, "um": 1e-3, "nm": 1e-6, "pm": 1e-9,
                 "Å": 1e-7, "in": 25.4}


@dataclasses.dataclass(frozen=True)
class TiffInfo(VolumeInfo):
    """:class:`VolumeInfo`, with the ``unit`` of the spacing (None: not named) and where
    the spacing came from (``spacing_from``), for ``mitvol info``."""

    unit: str | None = None
    spacing_from: str = ""


def _tifffile():
    try:
        import tifffile
    except ImportError:
        raise ImportError("reading TIFF files needs tifffile: pip install 'mitvol[tiff]' "
                          "(or pip install tifffile)") from None
    return tifffile


class _LogRecords(logging.Handler):
    """tifffile reports a broken chain of pages on its logger and carries on with the
    pages it found; kept here, it becomes a refusal instead of a shorter stack."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def _captured_log():
    logger = logging.getLogger("tifffile")
    handler = _LogRecords()
    logger.addHandler(handler)
    propagate, logger.propagate = logger.propagate, False
    try:
        yield handler.messages
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


@dataclasses.dataclass
class _Layout:
    """How the series' axes map to the volume: the unsqueezed axes and shape, the
    index chosen on each, and which pages to decode."""

    axes: str
    shape: tuple
    select: tuple                 # per axis: slice(None) (z, y, x) or an int (the choice)
    page_axes: int                # leading axes that enumerate pages (-1: decode whole)
    pages: np.ndarray | None      # page numbers to decode, in z order
    dims: tuple                   # (X, Y, Z)
    dtype: np.dtype


@contextlib.contextmanager
def _open(path: str):
    tifffile = _tifffile()
    with _captured_log() as log:
        try:
            tif = tifffile.TiffFile(path)
        except Exception as e:      # TiffFileError, struct.error, IndexError on cut headers
            raise ValueError(f"{path}: not a readable TIFF file: {e}") from None
        with tif:
            try:
                series = tif.series[0] if tif.series else None
            except Exception as e:
                raise ValueError(f"{path}: not a readable TIFF file: {e}") from None
            if series is None:
                raise ValueError(f"{path}: TIFF file holds no image: expected at least one page")
            broken = [m for m in log if "invalid page offset" in m or "invalid offset to first page" in m]
            if broken:
                raise ValueError(f"{path}: TIFF chain of pages points past the end of the file "
                                 f"({os.path.getsize(path)} bytes) after {len(tif.pages)} page(s): "
                                 "the file is truncated")
            yield tif, series
        # What tifffile noted and read past (a corrupt tag, say): said once, not lost
        for message in dict.fromkeys(log):
            warnings.warn(f"{path}: tifffile: {message}", stacklevel=3)


def _check_data_inside(path: str, series) -> None:
    """Refuse a series whose pages' data (compressed or not) reach past the file's end."""
    size = os.path.getsize(path)
    for k, page in enumerate(series.pages):
        if page is None:
            raise ValueError(f"{path}: TIFF page {k} of the series is missing: the file is truncated or corrupt")
        ends = [o + c for o, c in zip(page.dataoffsets, page.databytecounts) if c]
        if ends and max(ends) > size:
            raise ValueError(f"{path}: TIFF page {k}'s data ends at byte {max(ends)}, but the file holds "
                             f"{describe_bytes(size)}: the file is truncated")


def _axes_text(axes: str, shape) -> str:
    return f"axes {axes} (shape {'×'.join(str(n) for n in shape)})"


def _layout(path: str, series, channel, time) -> _Layout:
    axes = series.get_axes(False)
    shape = tuple(int(n) for n in series.get_shape(False))
    described = _axes_text(series.axes, series.shape)
    # Axes of length 1 say nothing; Y and X are kept whatever their length
    live = [i for i, (a, n) in enumerate(zip(axes, shape)) if n > 1 or a in "YX"]
    role = {}
    for letter in "YX":
        found = [i for i in live if axes[i] == letter]
        if len(found) != 1:
            raise ValueError(f"{path}: TIFF {described}: expected one Y and one X axis")
        role[found[0]] = letter.lower()
    zs = [i for i in live if axes[i] == "Z"]
    generic = [i for i in live if axes[i] in "QI"]
    if len(zs) > 1 or (not zs and len(generic) > 1) or (zs and generic):
        raise ValueError(f"{path}: TIFF {described}: which axis holds the slices is ambiguous: "
                         "expected one Z axis, or one unnamed stack axis (Q or I)")
    for i in zs or generic:
        role[i] = "z"
    channels = [i for i in live if axes[i] in "CS"]
    if len(channels) > 1:
        raise ValueError(f"{path}: TIFF {described} has two channel axes ({', '.join(axes[i] for i in channels)}): "
                         "which one channel= picks is ambiguous: expected at most one C or S axis")
    times = [i for i in live if axes[i] == "T"]
    other = [i for i in live if i not in role and i not in channels and i not in times]
    if other:
        raise ValueError(f"{path}: TIFF {described}: axis {', '.join(axes[i] for i in other)} is not one "
                         "mitvol reads: expected Z (slices), C or S (channels), T (time) besides Y and X")
    select = [0] * len(axes)
    for i in role:
        select[i] = slice(None)
    data = f"TIFF {described}"
    if channels:
        select[channels[0]] = check_index(channel, "channel", shape[channels[0]], path, data, axes[channels[0]])
    else:
        check_index(channel, "channel", 1, path, data, missing="C or S")
    if times:
        select[times[0]] = check_index(time, "time", shape[times[0]], path, data, "T")
    else:
        check_index(time, "time", 1, path, data, missing="T")

    # The leading axes that enumerate the pages: those whose product is the page count,
    # the rest making up one page. Only the pages of the choice are then decoded.
    npages, page_size = len(series.pages), int(series.keyframe.size)
    # The first such split: axes of length 1 between the page count and the page (a
    # one-row or one-column slice) belong to the page, where Y and X are
    split = next((k for k in range(len(shape) + 1) if math.prod(shape[k:]) == page_size), None)
    if split is None or math.prod(shape[:split]) != npages:
        if math.prod(shape) > npages * page_size:
            raise ValueError(f"{path}: TIFF {described} needs {math.prod(shape) // page_size} pages, "
                             f"but the file holds {npages}: the file is truncated or its metadata is wrong")
        split, pages = -1, None
    else:
        ranges = [np.arange(n) if isinstance(s, slice) else np.array([s])
                  for n, s in zip(shape[:split], select[:split])]
        pages = np.ravel_multi_index(np.meshgrid(*ranges, indexing="ij"), shape[:split] or (1,)).ravel() \
            if split else np.zeros(1, np.int64)
    z = shape[role_index(role, "z")] if "z" in role.values() else 1
    dims = (shape[role_index(role, "x")], shape[role_index(role, "y")], z)
    dtype = np.dtype(series.dtype)
    if dtype == np.float16:
        dtype = np.dtype(np.float32)        # exact: every float16 is a float32
    try:
        dtype_name(dtype)
    except ValueError as e:
        raise in_file(path, e) from None
    return _Layout(axes, shape, tuple(select), split, pages, dims, dtype)


def role_index(role: dict, name: str) -> int:
    return next(i for i, r in role.items() if r == name)


# ----------------------------------------------------------------- spacing

def _rational(tag) -> float | None:
    value = tag.value
    try:
        num, den = (value if isinstance(value, tuple) else (value, 1))[:2]
        v = float(num) / float(den)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def _resolution(page):
    """``(sx, sy, mm_per_unit)`` from XResolution/YResolution, or None."""
    tags = page.tags
    if "XResolution" not in tags or "YResolution" not in tags:
        return None
    xr, yr = _rational(tags["XResolution"]), _rational(tags["YResolution"])
    if xr is None or yr is None:
        return None
    unit = int(tags["ResolutionUnit"].value) if "ResolutionUnit" in tags else 2   # TIFF's default: inch
    return 1.0 / xr, 1.0 / yr, _RESOLUTION_UNITS.get(unit)


def _positive(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def _ome_spacing(tif):
    """``PhysicalSizeX/Y/Z`` of the first OME image, in millimetres, or None."""
    try:
        root = ET.fromstring(tif.ome_metadata)
    except (ET.ParseError, TypeError, ValueError):
        return None
    pixels = next((e for e in root.iter() if e.tag.rsplit("}", 1)[-1] == "Pixels"), None)
    if pixels is None:
        return None
    sizes = []
    for a in "XYZ":
        v = _positive(pixels.get(f"PhysicalSize{a}"))
        scale = _OME_UNITS_MM.get(pixels.get(f"PhysicalSize{a}Unit", "µm"))
        sizes.append(None if v is None or scale is None else v * scale)
    return sizes


def _spacing(path: str, tif, series, option, dims):
    """``(spacing, unit, spacing_from)``; warns about the axes the file does not state."""
    if option is not None:
        try:
            return check_spacing(option), None, "the spacing option"
        except ValueError as e:
            raise in_file(path, e) from None
    page = series.keyframe
    sizes, unit, source = [None, None, None], None, "nothing in the file"
    res = _resolution(page)
    if tif.is_imagej:
        md = tif.imagej_metadata or {}
        if res is not None:
            sizes[:2] = res[:2]
        sizes[2] = _positive(md.get("spacing"))
        unit = md.get("unit")
        unit = str(unit).replace("\\u00B5", "µ").strip() if unit else None
        source = "ImageJ metadata"
    elif tif.is_ome and _ome_spacing(tif) is not None and any(s is not None for s in _ome_spacing(tif)):
        sizes, unit, source = _ome_spacing(tif), "mm", "OME-XML PhysicalSize"
    else:
        if res is not None:
            sx, sy, mm = res
            sizes[:2] = (sx * mm, sy * mm) if mm is not None else (sx, sy)
            unit = "mm" if mm is not None else None
            source = "resolution tags"
        shaped = tif.shaped_metadata[0] if tif.is_shaped and tif.shaped_metadata else {}
        if isinstance(shaped, dict) and _positive(shaped.get("spacing")) is not None:
            sizes[2] = _positive(shaped.get("spacing"))
            source += " and tifffile's description" if res is not None else ""
            source = "tifffile's description" if res is None else source
    missing = [a for a, s in zip("xyz", sizes) if s is None]
    if any(n > 1 for a, n in zip("xyz", dims) if a in missing):     # one slice has no z step to state
        warnings.warn(f"{path}: the TIFF file states no {', '.join(missing)} spacing "
                      f"({source if source != 'nothing in the file' else 'no ImageJ, OME or resolution tags'}): "
                      f"1 is used for {', '.join(missing)}; pass spacing=(sx, sy, sz) to give it", stacklevel=3)
    if missing:
        source += f" ({', '.join(missing)}: not stated, 1)" if source != "nothing in the file" else \
            " (1 for every axis)"
    return tuple(1.0 if s is None else float(s) for s in sizes), unit, source


# ----------------------------------------------------------------- reader

def _info(path, tif, series, layout, spacing) -> TiffInfo:
    values, unit, source = _spacing(path, tif, series, spacing, layout.dims)
    return TiffInfo(layout.dims, dtype_name(layout.dtype), 1, values, source=path, unit=unit,
                    spacing_from=source)


def read_info(path, spacing=None, channel=None, time=None) -> TiffInfo:
    path = require_file(path)
    with _open(path) as (tif, series):
        layout = _layout(path, series, channel, time)
        _check_data_inside(path, series)
        return _info(path, tif, series, layout, spacing)


def read(path, spacing=None, channel=None, time=None, progress=None) -> VolumeData:
    path = require_file(path)
    with _open(path) as (tif, series):
        layout = _layout(path, series, channel, time)
        _check_data_inside(path, series)
        info = _info(path, tif, series, layout, spacing)
        x, y, z = layout.dims
        check_allocation(path, (z, y, x), layout.dtype)
        try:
            data = _decode(path, tif, series, layout, progress)
        except ValueError as e:
            raise in_file(path, e) from None
        except Exception as e:      # tifffile's and the codecs' own errors on corrupt data
            raise ValueError(f"{path}: TIFF data could not be decoded (truncated or corrupt): {e}") from None
    return VolumeData(data, info.spacing, source=path)


def _decode(path, tif, series, layout: _Layout, progress) -> np.ndarray:
    select, shape, split = layout.select, layout.shape, layout.page_axes
    if split < 0:
        # The pages do not enumerate the leading axes (tiles, volumetric pages): decode all
        check_allocation(path, shape, series.dtype, axes=" × ".join(layout.axes))
        kept = np.asarray(series.asarray()).reshape(shape)[select]
        letters = [a for a, s in zip(layout.axes, select) if isinstance(s, slice)]
        if progress is not None:
            progress(kept.nbytes)
    else:
        page_shape = shape[split:]
        page_select = (slice(None),) + select[split:]
        letters = ["Z" if any(isinstance(s, slice) and layout.axes[i] in "ZQI" for i, s in enumerate(select[:split]))
                   else "_"] + [a for a, s in zip(layout.axes[split:], select[split:]) if isinstance(s, slice)]
        per_page = math.prod(page_shape) * np.dtype(series.dtype).itemsize
        batch = max(1, CHUNK_BYTES // max(per_page, 1))
        pages = layout.pages
        kept = None
        for start in range(0, len(pages), batch):
            keys = pages[start:start + batch].tolist()
            part = np.asarray(tif.asarray(key=keys, series=0)).reshape((len(keys),) + page_shape)
            part = part[page_select]
            if kept is None:
                kept = np.empty((len(pages),) + part.shape[1:], part.dtype)
            kept[start:start + len(keys)] = part
            if progress is not None:
                progress(part.nbytes)
    # Axes now in file order among Z (or a length-1 placeholder), Y, X, S/C picked out:
    # bring them to (Z, Y, X)
    letters = ["Z" if a in "QI" else a for a in letters]
    if "_" in letters:
        kept = kept.reshape([n for a, n in zip(letters, kept.shape) if a != "_"])
        letters = [a for a in letters if a != "_"]
    if "Z" not in letters:
        kept, letters = kept[np.newaxis], ["Z"] + letters
    kept = np.ascontiguousarray(kept.transpose([letters.index(a) for a in "ZYX"]))
    kept = to_native(kept)
    if kept.dtype == np.float16:
        kept = kept.astype(np.float32)
    return kept


# ----------------------------------------------------------------- writer

def write(path, volume: VolumeData, progress=None) -> None:
    """Write a single-channel ``volume`` as a TIFF stack, one page per z slice.

    uint8, uint16, int16 and float32 volumes become an ImageJ hyperstack (axes ZYX):
    ``1/sx``, ``1/sy`` in XResolution/YResolution and ``sz`` as ImageJ's ``spacing``, so
    ImageJ/Fiji and this reader get the spacing back. Other types (int8, uint32, int32,
    float64), which ImageJ cannot hold, become a plain multi-page TIFF with the same
    resolution tags and ``sz`` in tifffile's JSON description. TIFF has no origin or
    axes: they are not written. A plain stack one voxel wide (x = 1) is written by
    tifffile as one page, read back right through tifffile's shaped description (other
    tools may see one page of z × y).
    """
    tifffile = _tifffile()
    if volume.channels != 1:
        raise ValueError(f"{path}: mitvol writes single-channel TIFF stacks only, got {volume.channels} channels")
    sx, sy, sz = volume.spacing
    data = np.ascontiguousarray(volume.data)
    with atomic_write(path) as tmp:
        if volume.dtype_name in IMAGEJ_DTYPES:
            # The samples axis said outright (S = 1): tifffile would take a trailing X of
            # length 1 for it and write the z slices as one page
            tifffile.imwrite(tmp, data[..., None], imagej=True, resolution=(1.0 / sx, 1.0 / sy),
                             metadata={"axes": "ZYXS", "spacing": sz})
        else:
            tifffile.imwrite(tmp, data, photometric="minisblack", resolution=(1.0 / sx, 1.0 / sy),
                             resolutionunit="NONE", metadata={"axes": "ZYX", "spacing": sz})
    if progress is not None:
        progress(data.nbytes)
