"""NRRD volumes (``.nrrd``, and ``.nhdr`` with detached data), through pynrrd.

The header is parsed by the `pynrrd <https://pypi.org/project/pynrrd/>`_ library
(raw, gzip, bzip2 and ASCII encodings, either byte order, attached or detached
data); mitvol maps it onto :class:`~mitvol.io.volume_data.VolumeData`:

===================  ======================================================================
NRRD field           becomes
===================  ======================================================================
``sizes``            dims ``(X, Y, Z)``: NRRD lists the fastest axis first, like mitvol
``type``, ``endian``  the dtype (one of :data:`~mitvol.io.volume_data.DTYPES`), native order
``space directions``  spacing = the length of each axis' vector, axes = their directions
``spacings``          spacing, when there are no space directions
``space origin``      origin: the world position of the centre of voxel (0, 0, 0)
===================  ======================================================================

A 4-D file is read when its first (fastest) axis is not spatial (its space
direction is ``none`` or its kind is not a domain kind): that axis becomes the
channels, ``data[z, y, x, c]``. Without spacing information the spacing is 1.

The reader refuses a header whose sizes and type promise more or fewer bytes than
the data holds, naming both counts. The writer writes attached ``.nrrd`` files
(gzip by default), atomically.

Options: none for reading. For writing, ``encoding`` (``"gzip"`` or ``"raw"``).
"""

from __future__ import annotations

import re

import nrrd as pynrrd
import numpy as np

from .files import atomic_write, describe_bytes, require_file
from .volume_data import VolumeData, VolumeInfo, dtype_name, parse_dtype

EXTENSIONS = (".nrrd", ".nhdr")

#: Axis kinds that are a spatial (domain) axis, from the NRRD specification.
_DOMAIN_KINDS = {"domain", "space", "time"}


def _read_header(path: str) -> dict:
    try:
        return pynrrd.read_header(path)
    except (pynrrd.NRRDError, ValueError, KeyError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a readable NRRD header: {e}") from None


def _spatial_axes(path: str, header: dict) -> tuple[int, ...]:
    """Indices (in the header's order, fastest first) of the three spatial axes."""
    n = int(header["dimension"])
    if n == 3:
        return 0, 1, 2
    if n == 4:
        kinds = header.get("kinds")
        directions = header.get("space directions")
        first_not_spatial = ((kinds is not None and str(kinds[0]).lower() not in _DOMAIN_KINDS)
                             or (directions is not None and np.all(np.isnan(np.asarray(directions[0], float)))))
        if first_not_spatial:
            return 1, 2, 3
        raise ValueError(f"{path}: a 4-D NRRD is read only when its first axis holds channels "
                         f"(kind not a domain, or space direction 'none'); found kinds {kinds}")
    raise ValueError(f"{path}: NRRD dimension is {n}: expected 3 (a volume) or 4 (a volume with "
                     "channels on the first axis)")


def _placement(path: str, header: dict, spatial: tuple[int, ...]):
    """``(spacing, origin, axes)`` from the header's space fields."""
    spacing, axes, origin = (1.0, 1.0, 1.0), None, None
    directions = header.get("space directions")
    if directions is not None:
        vectors = np.asarray(directions, np.float64)[list(spatial)]
        if vectors.shape != (3, 3) or not np.all(np.isfinite(vectors)):
            raise ValueError(f"{path}: space directions {directions.tolist()} are invalid: expected "
                             "three 3-D vectors for the spatial axes")
        lengths = np.linalg.norm(vectors, axis=1)
        if np.any(lengths <= 0.0):
            raise ValueError(f"{path}: space directions {directions.tolist()} contain a zero vector")
        spacing = tuple(float(v) for v in lengths)
        axes = (vectors / lengths[:, None]).T          # columns: the directions of x, y, z
    elif header.get("spacings") is not None:
        spacing = tuple(float(s) for s in np.asarray(header["spacings"], np.float64)[list(spatial)])
    if header.get("space origin") is not None:
        origin = tuple(float(o) for o in header["space origin"])
    return spacing, origin, axes


def read_info(path) -> VolumeInfo:
    """What the header of ``path`` says (dims, dtype, channels, placement)."""
    path = require_file(path)
    header = _read_header(path)
    spatial = _spatial_axes(path, header)
    sizes = [int(s) for s in header["sizes"]]
    supported = "expected uchar, signed char, ushort, short, uint, int, float or double"
    try:
        dtype = pynrrd.reader._determine_datatype(header)
    except KeyError:
        raise ValueError(f"{path}: NRRD type {header.get('type')!r} is not supported: {supported}") from None
    except pynrrd.NRRDError as e:
        raise ValueError(f"{path}: NRRD header is invalid: {e}") from None
    try:
        name = dtype_name(dtype)
    except ValueError:
        raise ValueError(f"{path}: NRRD type {header['type']!r} ({dtype.newbyteorder('=')}) is not "
                         f"supported: {supported}") from None
    spacing, origin, axes = _placement(path, header, spatial)
    channels = sizes[0] if len(sizes) == 4 else 1
    dims = tuple(sizes[i] for i in spatial)
    return VolumeInfo(dims, name, channels, spacing, origin, axes, source=path)


def _size_error(path, header, dtype, message):
    """pynrrd's element-count mismatch, restated in bytes with both counts."""
    m = re.search(r"(-?\d+)-(-?\d+)=", message)
    if m is None:
        return ValueError(f"{path}: NRRD data does not match the header: {message}")
    expected, found = int(m.group(1)) * dtype.itemsize, int(m.group(2)) * dtype.itemsize
    sizes = "×".join(str(int(s)) for s in header["sizes"])
    verdict = "truncated" if found < expected else "too long"
    return ValueError(f"{path}: NRRD data holds {describe_bytes(found)}, but the header (sizes {sizes}, "
                      f"type {header['type']}) needs {describe_bytes(expected)}: the data is {verdict}")


def read(path, progress=None) -> VolumeData:
    """Read an NRRD volume. ``progress(n)``, if given, is called once with the
    byte count of the voxels (pynrrd reads in one go)."""
    info = read_info(path)
    header = _read_header(info.source)
    dtype = parse_dtype(info.dtype_name)
    try:
        data = pynrrd.read(info.source, index_order="C")[0]
    except pynrrd.NRRDError as e:
        raise _size_error(info.source, header, dtype, str(e)) from None
    except (OSError, EOFError, ValueError) as e:
        raise ValueError(f"{info.source}: NRRD data could not be read: {e}") from None
    # C index order gives (Z, Y, X) or (Z, Y, X, C): the sizes reversed.
    data = np.ascontiguousarray(data).astype(data.dtype.newbyteorder("="), copy=False)
    if progress is not None:
        progress(data.nbytes)
    return VolumeData(data, info.spacing, info.origin, info.axes, source=info.source)


def write(path, volume: VolumeData, encoding="gzip", progress=None) -> None:
    """Write ``volume`` as an attached NRRD file with its spacing (as space directions
    when it has axes or an origin, else as ``spacings``)."""
    if str(path).endswith(".nhdr"):
        raise ValueError(f"{path}: mitvol writes attached .nrrd files only (it reads .nhdr)")
    if encoding not in ("gzip", "raw"):
        raise ValueError(f"encoding = {encoding!r} is invalid: expected 'gzip' or 'raw'")
    channels = volume.data.ndim == 4
    header = {"encoding": encoding}
    if volume.axes is not None or volume.origin is not None:
        axes = np.eye(3) if volume.axes is None else volume.axes
        vectors = (axes * np.asarray(volume.spacing)).T          # rows: x, y, z axis vectors
        rows = ([np.full(3, np.nan)] if channels else []) + list(vectors)
        header["space dimension"] = 3
        header["space directions"] = np.array(rows)
        if volume.origin is not None:
            header["space origin"] = np.array(volume.origin, np.float64)
    else:
        header["spacings"] = np.array(([np.nan] if channels else []) + list(volume.spacing))
    header["kinds"] = (["vector"] if channels else []) + ["domain"] * 3
    with atomic_write(path) as tmp, open(tmp, "wb") as f:
        pynrrd.write(f, np.ascontiguousarray(volume.data), header, index_order="C")
    if progress is not None:
        progress(volume.data.nbytes)
