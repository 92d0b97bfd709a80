"""NRRD volumes (``.nrrd``, and ``.nhdr`` with detached data).

The header's fields are parsed by the `pynrrd <https://pypi.org/project/pynrrd/>`_
library; mitvol reads the header lines itself (bounded in length) and the data
itself, as a stream, so that no file can make it read or inflate more than the
header promises. Encodings: raw, gzip, bzip2 and ASCII, either byte order, attached
or detached (one data file), with ``line skip`` and ``byte skip``. The header
becomes a :class:`~mitvol.io.volume_data.VolumeData`:

===================  ======================================================================
NRRD field           becomes
===================  ======================================================================
``sizes``            dims ``(X, Y, Z)``: NRRD lists the fastest axis first, like mitvol
``type``, ``endian``  the dtype (one of :data:`~mitvol.io.volume_data.DTYPES`), native order
``space``            the frame of the two fields below, converted to mitvol's RAS world
                     (:func:`~mitvol.io.placement.space_to_ras`: LPS negates x and y);
                     none (``space dimension: 3``): the numbers are taken as they are
``space directions``  spacing = the length of each axis' vector, axes = their directions
``spacings``          spacing, when there are no space directions
``space origin``      origin: the world position of the centre of voxel (0, 0, 0)
===================  ======================================================================

A 4-D file is read when its first (fastest) axis is not spatial (its space
direction is ``none`` or its kind is not a domain kind): that axis becomes the
channels, ``data[z, y, x, c]``. Without spacing information the spacing is 1.

The reader refuses, in one line naming the file, the field, its value and what was
expected: an empty file, a missing or unreadable field, sizes that do not match
the dimension, an encoding or space it does not know, corrupt or truncated
compressed data, and data that holds more or fewer bytes than the sizes and type
need (it stops decompressing a little past the expected size). The writer writes
attached ``.nrrd`` files (gzip by default), atomically, in
``space: left-posterior-superior`` as ITK and 3D Slicer do.

Options: none for reading. For writing, ``encoding`` (``"gzip"`` or ``"raw"``).
"""

from __future__ import annotations

import bz2
import os
import re
import zlib

import nrrd as pynrrd
import numpy as np

from .files import atomic_write, describe_bytes, require_file, to_native
from .placement import space_dimension, space_to_ras
from .progress import bytes_bar
from .volume_data import VolumeData, VolumeInfo, dtype_name

EXTENSIONS = (".nrrd", ".nhdr")

#: Axis kinds that are a spatial (domain) axis, from the NRRD specification.
_DOMAIN_KINDS = {"domain", "space", "time"}

#: Encoding names of the NRRD specification → the decoder mitvol uses.
_ENCODINGS = {"raw": "raw", "gzip": "gzip", "gz": "gzip", "bzip2": "bzip2", "bz2": "bzip2",
              "ascii": "ascii", "text": "ascii", "txt": "ascii"}
_ENCODINGS_EXPECTED = "raw, gzip (gz), bzip2 (bz2) or ascii (text, txt)"

#: NRRD type names (and their synonyms in the specification) → numpy type codes.
_TYPES = {}
for _names, _code in ((("uchar", "unsigned char", "uint8", "uint8_t"), "u1"),
                      (("signed char", "int8", "int8_t"), "i1"),
                      (("ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"), "u2"),
                      (("short", "short int", "signed short", "signed short int", "int16", "int16_t"), "i2"),
                      (("uint", "unsigned int", "uint32", "uint32_t"), "u4"),
                      (("int", "signed int", "int32", "int32_t"), "i4"),
                      (("longlong", "long long", "long long int", "signed long long",
                        "signed long long int", "int64", "int64_t"), "i8"),
                      (("ulonglong", "unsigned long long", "unsigned long long int", "uint64",
                        "uint64_t"), "u8"),
                      (("float",), "f4"), (("double",), "f8"), (("block",), None)):
    for _n in _names:
        _TYPES[_n] = _code
_TYPE_NAMES = "uchar, signed char, ushort, short, uint, int, float or double"
_TYPES_EXPECTED = f"expected {_TYPE_NAMES}"

#: A header line longer than this is not a header (a binary file named .nrrd).
_MAX_LINE = 1 << 16
#: At most this many header lines (a real header has a few dozen).
_MAX_LINES = 4096
#: Compressed data is decompressed at most this far past the expected size, so
#: that a small excess is reported exactly and a bomb costs no memory.
_MARGIN = 64 << 10
#: Bytes read or produced per decompression step.
_CHUNK = 1 << 20

#: What a readable value of a field looks like, for refusals.
_FIELD_EXPECTED = {
    "dimension": "an integer, 3 (a volume) or 4 (a volume with channels on the first axis)",
    "sizes": "one positive integer per axis, e.g. 256 256 178",
    "spacings": "one number per axis, e.g. 0.5 0.5 1",
    "space dimension": "an integer, 3",
    "space origin": "a vector, e.g. (0,0,0)",
    "space directions": "one vector or none per axis, e.g. (1,0,0) (0,1,0) (0,0,1)",
    "line skip": "an integer >= 0", "lineskip": "an integer >= 0",
    "byte skip": "an integer >= -1", "byteskip": "an integer >= -1",
}


def _fail(path, field, value, expected, what="is"):
    return ValueError(f"{path}: NRRD field {field!r} {what} {value!r}: expected {expected}")


def _header_lines(path: str, f) -> list[bytes]:
    """The header's lines (the magic line first, the blank line that ends it last
    when there is one), read with bounded line lengths."""
    first = f.readline(_MAX_LINE)
    if not first:
        raise ValueError(f"{path}: the file is empty: expected an NRRD header (a first line "
                         "NRRD0001 to NRRD0005)")
    magic = first.rstrip(b"\r\n")
    if re.fullmatch(rb"NRRD000[1-5]", magic) is None:
        shown = magic[:40].decode("ascii", "replace")
        raise ValueError(f"{path}: first line {shown!r} is not an NRRD magic line: expected "
                         "NRRD0001 to NRRD0005")
    lines = [first]
    while True:
        line = f.readline(_MAX_LINE)
        if not line:
            break                                   # a detached header may end without a blank line
        if len(line) == _MAX_LINE and not line.endswith(b"\n"):
            raise ValueError(f"{path}: NRRD header line {len(lines) + 1} is longer than {_MAX_LINE} "
                             "bytes: expected 'field: value' lines ending with a blank line")
        lines.append(line)
        if not line.strip():
            break
        if len(lines) > _MAX_LINES:
            raise ValueError(f"{path}: NRRD header has more than {_MAX_LINES} lines: expected "
                             "'field: value' lines ending with a blank line")
    return lines


def _parse(path: str, lines: list[bytes]) -> dict:
    """pynrrd's parse of the header lines, or a refusal naming the line it cannot read."""
    try:
        return pynrrd.read_header(lines)
    except Exception:
        pass
    # Parse line by line to name the field: pynrrd's own messages do not.
    seen = set()
    for line in lines[1:]:
        text = line.decode("ascii", "replace").rstrip()
        if not text or text.startswith("#"):
            continue
        if re.search(r":=?", text) is None:
            raise ValueError(f"{path}: NRRD header line {text[:60]!r} is not 'field: value' "
                             "(or 'key:=value'): expected fields up to a blank line")
        field, value = (t.strip() for t in re.split(r":=?", text, maxsplit=1))
        if field in seen:
            raise _fail(path, field, value, "each field once", what="appears again, as")
        seen.add(field)
        try:
            pynrrd.read_header([lines[0], line, b"\n"])
        except Exception as e:
            reason = _FIELD_EXPECTED.get(field, f"a value pynrrd can parse ({e})")
            raise _fail(path, field, value, reason) from None
    raise ValueError(f"{path}: NRRD header could not be read: expected 'field: value' lines")


def _read_header(path: str) -> tuple[dict, int]:
    """The parsed header and the byte offset where attached data starts."""
    with open(path, "rb") as f:
        lines = _header_lines(path, f)
    return _parse(path, lines), sum(len(line) for line in lines)


def _check_header(path: str, header: dict) -> np.dtype:
    """Refuse a header that lacks a field or whose fields disagree; return the
    data's dtype (in the file's byte order)."""
    for field, expected in (("dimension", _FIELD_EXPECTED["dimension"]),
                            ("sizes", _FIELD_EXPECTED["sizes"]),
                            ("type", _TYPE_NAMES),
                            ("encoding", _ENCODINGS_EXPECTED)):
        if field not in header:
            raise ValueError(f"{path}: NRRD header has no {field!r} field: expected {expected}")
    n, sizes = int(header["dimension"]), np.asarray(header["sizes"]).ravel()
    if len(sizes) != n:
        raise ValueError(f"{path}: NRRD field 'sizes' is {' '.join(map(str, sizes))!r}, "
                         f"{len(sizes)} value(s), but 'dimension' is {n}: expected {n} sizes")
    if np.any(sizes < 1):
        raise _fail(path, "sizes", " ".join(map(str, sizes)), "positive integers")
    encoding = str(header["encoding"]).strip().lower()
    if encoding not in _ENCODINGS:
        raise _fail(path, "encoding", header["encoding"], _ENCODINGS_EXPECTED)
    type_ = " ".join(str(header["type"]).split()).lower()
    if type_ not in _TYPES:
        raise ValueError(f"{path}: NRRD type {header['type']!r} is not supported: {_TYPES_EXPECTED}")
    if _TYPES[type_] is None:
        raise ValueError(f"{path}: NRRD type {header['type']!r} is not supported: {_TYPES_EXPECTED}")
    dtype = np.dtype(_TYPES[type_])
    try:
        dtype_name(dtype)
    except ValueError:
        raise ValueError(f"{path}: NRRD type {header['type']!r} ({dtype}) is not supported: "
                         f"{_TYPES_EXPECTED}") from None
    if dtype.itemsize > 1 and _ENCODINGS[encoding] != "ascii":
        endian = str(header.get("endian", "")).strip().lower()
        if "endian" not in header:
            raise ValueError(f"{path}: NRRD header has no 'endian' field, which type "
                             f"{header['type']!r} needs: expected little or big")
        if endian not in ("little", "big"):
            raise _fail(path, "endian", header["endian"], "little or big")
        dtype = dtype.newbyteorder("<" if endian == "little" else ">")
    return dtype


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


def _frame(path: str, header: dict) -> np.ndarray:
    """The map from the header's space coordinates to mitvol's RAS world (3×3)."""
    if "space" in header:
        field = "NRRD field 'space'"
        if space_dimension(header["space"], path, field) != 3:
            raise _fail(path, "space", header["space"], "a 3-D space (without -time)")
        return space_to_ras(header["space"], path, field)
    if "space dimension" in header and int(header["space dimension"]) != 3:
        raise _fail(path, "space dimension", header["space dimension"], "3")
    return np.eye(3)                    # an unnamed space: its numbers are world numbers


def _placement(path: str, header: dict, spatial: tuple[int, ...]):
    """``(spacing, origin, axes)`` from the header's space fields, in the RAS world."""
    spacing, axes, origin = (1.0, 1.0, 1.0), None, None
    directions = header.get("space directions")
    named = "space" in header or "space dimension" in header
    frame = _frame(path, header) if named or directions is not None else np.eye(3)
    if directions is not None:
        shown = " ".join("none" if np.all(np.isnan(v)) else "(" + ",".join(f"{c:g}" for c in v) + ")"
                         for v in np.atleast_2d(np.asarray(directions, np.float64)))
        rows = np.atleast_2d(np.asarray(directions, np.float64))
        if rows.shape[0] != int(header["dimension"]):
            raise _fail(path, "space directions", shown,
                        f"one vector (or none) for each of the {header['dimension']} axes")
        vectors = rows[list(spatial)]
        if vectors.shape != (3, 3) or not np.all(np.isfinite(vectors)):
            raise _fail(path, "space directions", shown, "three 3-D vectors for the spatial axes")
        lengths = np.linalg.norm(vectors, axis=1)
        if np.any(lengths <= 0.0):
            raise _fail(path, "space directions", shown, "no zero vector")
        spacing = tuple(float(v) for v in lengths)
        axes = frame @ (vectors / lengths[:, None]).T     # columns: the world directions of x, y, z
    elif header.get("spacings") is not None:
        values = np.asarray(header["spacings"], np.float64).ravel()
        shown = " ".join(f"{v:g}" for v in values)
        if len(values) != int(header["dimension"]):
            raise _fail(path, "spacings", shown, f"one number for each of the {header['dimension']} axes")
        spacing = values[list(spatial)]
        if not np.all(np.isfinite(spacing) & (spacing > 0)):
            raise _fail(path, "spacings", shown, "finite numbers > 0 for the spatial axes")
        spacing = tuple(float(v) for v in spacing)
        if named:
            axes = frame                # index axes along the named space's axes
    if header.get("space origin") is not None:
        o = np.asarray(header["space origin"], np.float64).ravel()
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise _fail(path, "space origin", "(" + ",".join(f"{c:g}" for c in o) + ")",
                        "three finite numbers, e.g. (0,0,0)")
        origin = tuple(float(c) for c in frame @ o)
    return spacing, origin, axes


def _info(path: str):
    header, offset = _read_header(path)
    dtype = _check_header(path, header)
    spatial = _spatial_axes(path, header)
    sizes = [int(s) for s in header["sizes"]]
    spacing, origin, axes = _placement(path, header, spatial)
    channels = sizes[0] if len(sizes) == 4 else 1
    dims = tuple(sizes[i] for i in spatial)
    info = VolumeInfo(dims, dtype_name(dtype), channels, spacing, origin, axes, source=path)
    return info, header, offset, dtype


def read_info(path) -> VolumeInfo:
    """What the header of ``path`` says (dims, dtype, channels, placement)."""
    return _info(require_file(path))[0]


# ------------------------------------------------------------------ data


def _the_header(header) -> str:
    sizes = "×".join(str(int(s)) for s in header["sizes"])
    return f"the header (sizes {sizes}, type {header['type']})"


def _need(header, dtype, nbytes):
    return f"{_the_header(header)} needs {describe_bytes(nbytes)}"


def _data_file(path: str, header: dict, offset: int) -> tuple[str, int]:
    """The file holding the data and where in it to start (before line/byte skips)."""
    name = header.get("data file", header.get("datafile"))
    if name is None:
        return path, offset
    field = "data file" if "data file" in header else "datafile"
    value = str(name).strip()
    if value.upper().startswith("LIST") or len(value.split()) > 1:
        raise _fail(path, field, value, "one data file name (mitvol does not read data split across files)")
    file = value if os.path.isabs(value) else os.path.join(os.path.dirname(path), value)
    if not os.path.isfile(file):
        raise _fail(path, field, value, f"an existing file, but {file} is missing", what="names")
    return file, 0


def _skips(path: str, header: dict, encoding: str) -> tuple[int, int]:
    values = []
    for names, low in ((("line skip", "lineskip"), 0), (("byte skip", "byteskip"), -1)):
        field = next((n for n in names if n in header), names[0])
        v = int(header.get(field, 0))
        if v < low:
            raise _fail(path, field, v, _FIELD_EXPECTED[field])
        values.append(v)
    if values[1] == -1 and encoding != "raw":
        raise _fail(path, "byte skip", -1, f"a value >= 0 with encoding {header['encoding']} "
                    "(-1, data at the end of the file, is for raw data)")
    return values[0], values[1]


def _read_raw(path, f, expected, byte_skip, header, dtype, progress):
    start = f.tell()
    size = os.fstat(f.fileno()).st_size
    if byte_skip == -1:
        start = size - expected
        if start < 0:
            raise ValueError(f"{path}: NRRD data holds {describe_bytes(size)}, but "
                             f"{_need(header, dtype, expected)}: the data is truncated")
    else:
        start += byte_skip
    found = max(size - start, 0)
    if found != expected:
        verdict = "truncated" if found < expected else "too long"
        raise ValueError(f"{path}: NRRD data holds {describe_bytes(found)}, but "
                         f"{_need(header, dtype, expected)}: the data is {verdict}")
    out = np.empty(expected, np.uint8)
    view = memoryview(out)
    f.seek(start)
    done = 0
    while done < expected:
        n = f.readinto(view[done:done + _CHUNK])
        if not n:
            raise ValueError(f"{path}: NRRD data ended after {describe_bytes(done)}, but "
                             f"{_need(header, dtype, expected)}: the data is truncated")
        done += n
        if progress is not None:
            progress(n)
    return out


class _Stream:
    """One decompressor over concatenated members (gzip) or streams (bzip2)."""

    def __init__(self, encoding):
        self.encoding = encoding
        self.magic = b"\x1f\x8b" if encoding == "gzip" else b"BZh"
        self._new()

    def _new(self):
        # 32 + MAX_WBITS: a gzip or a zlib header, recognised by zlib.
        self.d = zlib.decompressobj(32 + zlib.MAX_WBITS) if self.encoding == "gzip" else bz2.BZ2Decompressor()

    def decompress(self, data: bytes, limit: int) -> bytes:
        if self.encoding == "gzip":
            return self.d.decompress(self.d.unconsumed_tail + data, limit)
        return self.d.decompress(data, limit)

    @property
    def eof(self):
        return self.d.eof

    @property
    def wants_input(self) -> bool:
        """Whether everything given so far has been decompressed."""
        if self.encoding == "gzip":
            return not self.d.unconsumed_tail
        return self.d.needs_input

    def next_member(self, rest: bytes) -> bool:
        """After the end of a member: start the next if ``rest`` begins one."""
        if rest.startswith(self.magic):
            self._new()
            return True
        return False


def _inflate(path, f, expected, byte_skip, header, dtype, progress):
    """Decompress at most ``byte_skip + expected + _MARGIN`` bytes into a buffer of
    ``expected`` bytes, then refuse a stream that is longer, shorter or cut."""
    want = byte_skip + expected                  # byte skip counts decompressed bytes
    limit = want + _MARGIN
    out = np.empty(expected, np.uint8)
    stream = _Stream(_ENCODINGS[str(header["encoding"]).strip().lower()])
    name = header["encoding"]
    total, pending, read_in = 0, b"", 0
    while True:
        ask = min(_CHUNK, limit + 1 - total)
        try:
            piece = stream.decompress(pending, ask)
        except (zlib.error, OSError, EOFError, ValueError) as e:
            raise ValueError(f"{path}: NRRD field 'encoding' is {name!r}, but the data is not valid "
                             f"{name} data (corrupt within its first {describe_bytes(read_in)}: {e}): "
                             f"expected a {name} stream of {describe_bytes(want)}") from None
        pending = b""
        if piece:
            lo, hi = max(total, byte_skip), min(total + len(piece), want)
            if hi > lo:
                out[lo - byte_skip:hi - byte_skip] = np.frombuffer(piece, np.uint8)[lo - total:hi - total]
                if progress is not None:
                    progress(hi - lo)
            total += len(piece)
        if total > limit:
            raise ValueError(f"{path}: NRRD {name} data holds more than {describe_bytes(limit)} once "
                             f"decompressed, but {_need(header, dtype, expected)}"
                             + (f" after a byte skip of {byte_skip}" if byte_skip else "")
                             + ": the data is too long (decompression stopped there)")
        if stream.eof:
            rest = stream.d.unused_data
            if len(rest) < 3:
                rest += f.read(3)
            if rest and stream.next_member(rest):
                pending = rest
                read_in += len(rest)
                continue
            break                                # trailing bytes after the last member: ignored
        if stream.wants_input:
            pending = f.read(_CHUNK)
            read_in += len(pending)
            if not pending:
                raise ValueError(f"{path}: NRRD {name} data is cut short: the file ends inside the "
                                 f"compressed stream, after {describe_bytes(max(total - byte_skip, 0))} "
                                 f"of the {describe_bytes(expected)} that {_the_header(header)} "
                                 "needs: the file is truncated")
    if total != want:
        found = total - byte_skip
        verdict = "truncated" if total < want else "too long"
        raise ValueError(f"{path}: NRRD data holds {describe_bytes(max(found, 0))}, but "
                         f"{_need(header, dtype, expected)}: the data is {verdict}")
    return out


def _read_ascii(path, f, expected_values, header, dtype, progress):
    text = f.read().decode("ascii", "replace")
    tokens = text.split()
    if len(tokens) != expected_values:
        sizes = "×".join(str(int(s)) for s in header["sizes"])
        verdict = "truncated" if len(tokens) < expected_values else "too long"
        raise ValueError(f"{path}: NRRD ascii data holds {len(tokens)} values, but the header (sizes "
                         f"{sizes}) needs {expected_values}: the data is {verdict}")
    try:
        values = np.array(tokens).astype(dtype)
    except (ValueError, OverflowError) as e:
        raise ValueError(f"{path}: NRRD field 'encoding' is {header['encoding']!r}, but the data "
                         f"holds text that is not a {header['type']} value ({e}): expected "
                         "numbers separated by white space") from None
    if progress is not None:
        progress(values.nbytes)
    return values


def read(path, progress=None) -> VolumeData:
    """Read an NRRD volume. ``progress(n)``, if given, is called with the number of
    voxel bytes of each chunk read or decompressed."""
    path = require_file(path)
    info, header, offset, dtype = _info(path)
    encoding = _ENCODINGS[str(header["encoding"]).strip().lower()]
    file, start = _data_file(path, header, offset)
    line_skip, byte_skip = _skips(path, header, encoding)
    count = info.voxel_count
    expected = count * dtype.itemsize
    with open(file, "rb") as f, bytes_bar(expected, f"reading {os.path.basename(path)}", progress) as progress:
        f.seek(start)
        for _ in range(line_skip):
            f.readline()
        try:
            if encoding == "ascii":
                f.seek(max(byte_skip, 0), os.SEEK_CUR)
                data = _read_ascii(path, f, count, header, dtype, progress)
            else:
                reader = _read_raw if encoding == "raw" else _inflate
                data = reader(path, f, expected, byte_skip, header, dtype, progress).view(dtype)
        except MemoryError:
            raise ValueError(f"{path}: {_need(header, dtype, expected)}, more memory than this "
                             "machine has") from None
    # The sizes reversed give (Z, Y, X) or (Z, Y, X, C): C order.
    data = to_native(data.reshape(info.shape))
    return VolumeData(data, info.spacing, info.origin, info.axes, source=path)


#: The frame mitvol writes: what ITK and 3D Slicer write, and what ITK assumes of a
#: file that names none.
WRITE_SPACE = "left-posterior-superior"


def write(path, volume: VolumeData, encoding="gzip", progress=None) -> None:
    """Write ``volume`` as an attached NRRD file with its spacing: as ``space
    directions`` and ``space origin`` in ``space: left-posterior-superior`` (the RAS
    numbers with x and y negated) when it has axes or an origin, else as ``spacings``."""
    if str(path).endswith(".nhdr"):
        raise ValueError(f"{path}: mitvol writes attached .nrrd files only (it reads .nhdr)")
    if encoding not in ("gzip", "raw"):
        raise ValueError(f"encoding = {encoding!r} is invalid: expected 'gzip' or 'raw'")
    channels = volume.data.ndim == 4
    header = {"encoding": encoding}
    if volume.axes is not None or volume.origin is not None:
        to_space = space_to_ras(WRITE_SPACE)              # its own inverse
        axes = np.eye(3) if volume.axes is None else volume.axes
        vectors = (to_space @ axes * np.asarray(volume.spacing)).T     # rows: x, y, z axis vectors
        rows = ([np.full(3, np.nan)] if channels else []) + list(vectors)
        header["space"] = WRITE_SPACE
        header["space directions"] = np.array(rows)
        if volume.origin is not None:
            header["space origin"] = to_space @ np.array(volume.origin, np.float64)
    else:
        header["spacings"] = np.array(([np.nan] if channels else []) + list(volume.spacing))
    header["kinds"] = (["vector"] if channels else []) + ["domain"] * 3
    with atomic_write(path) as tmp, open(tmp, "wb") as f:
        pynrrd.write(f, np.ascontiguousarray(volume.data), header, index_order="C")
    if progress is not None:
        progress(volume.data.nbytes)
