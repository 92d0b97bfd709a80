"""DICOM image series (a folder, a list of files, a DICOMDIR or one multi-frame file),
through `pydicom <https://pydicom.github.io>`_ (an optional dependency: ``pip install
'mitvol[dicom]'``; JPEG-family syntaxes also need ``'mitvol[dicom-jpeg]'``).

A series becomes one :class:`~mitvol.io.volume_data.VolumeData` in mitvol's RAS world:

=============================  ===================================================================
DICOM                          becomes
=============================  ===================================================================
``SeriesInstanceUID``          the series: files of several series are refused (naming each, its
                               description and slice count) unless ``series=`` picks one
``ImageOrientationPatient``    the x axis (along a row: the first cosines) and the y axis (down a
                               column: the last three), both LPS; z = x × y, the slice normal
``ImagePositionPatient``       the slices' order: by ``position · normal``, never by file name or
                               ``InstanceNumber``; the z spacing from those positions (not from
                               ``SliceThickness``); the origin: the first slice's position, which
                               is the centre of its first voxel
``PixelSpacing``               (row spacing, column spacing) = (sy, sx): DICOM lists y first
``RescaleSlope/Intercept``     applied (Hounsfield units in a CT): ``int16`` when slope and
                               intercept are integers and every value fits, else ``float32``
enhanced multi-frame           the same, per frame, from the functional groups (per-frame, else
                               shared): ``PlanePositionSequence``, ``PlaneOrientationSequence``,
                               ``PixelMeasuresSequence``, ``PixelValueTransformationSequence``
``WindowCenter/WindowWidth``   kept in ``metadata`` (the first window of the most slices; enhanced:
                               ``FrameVOILUTSequence``), in rescaled units: the ``ct-window`` preset's
                               window (:func:`mitvol.transfer.presets.window_of`)
=============================  ===================================================================

LPS (DICOM's patient frame) becomes RAS by negating x and y
(:func:`~mitvol.io.placement.space_to_ras`), so ``anchor="file"`` puts every voxel where
the tags say. Transfer syntaxes: implicit and explicit VR little endian, explicit VR big
endian, deflated and RLE lossless with pydicom alone; JPEG baseline, extended, lossless and
JPEG-LS with the ``dicom-jpeg`` extra (pylibjpeg, pylibjpeg-libjpeg); any syntax pydicom
has a decoder for. Uncompressed pixel data is read straight from the files into the volume.

Refused, in one line naming the file, the tag, its value and what was expected: a missing
mandatory tag, a syntax without an installed decoder (by name and UID), a gap or irregular
spacing (the positions and the expected spacing), a gantry tilt (positions that do not
follow the slice normal), two slices at one position, slices of different sizes or
orientations, colour images, pixel data shorter than the header needs (checked before
anything is allocated: a header claiming 10⁵ frames costs nothing). ``resample=True``
resamples an irregular or tilted series onto a regular grid along the slice normal
(linear along the normal, bilinear within the slice plane; float32; outside the acquired
slices the series' smallest value).

Options: ``series`` (a ``SeriesInstanceUID`` or a ``SeriesNumber``), ``resample``
(default False). No writer: ``mitvol convert`` writes DICOM series to the other formats.
"""

from __future__ import annotations

import dataclasses
import io as _io
import math
import os
import struct
import sys
import zlib

import numpy as np

from .files import describe_bytes
from .placement import space_to_ras
from .volume_data import VolumeData, VolumeInfo

#: A file extension of single DICOM files, and the name of a DICOMDIR (matched by
#: :func:`mitvol.io.format_of` against the lower-cased file name).
EXTENSIONS = (".dcm", "dicomdir")

#: A slice may sit this fraction of a voxel off the regular grid (along the normal, and
#: within the slice plane) and still count as on it: positions are decimal strings
#: (often rounded to 0.01 mm), and 2 % of a voxel moves nothing visibly.
GRID_TOLERANCE = 0.02

#: Above this many frames, reading shows a progress bar (tqdm, on stderr, a terminal only).
PROGRESS_FRAMES = 100

#: A deflated file may inflate to at most this many bytes: deflate can inflate a
#: thousandfold, and the header that would bound it is itself inside the stream.
DEFLATE_LIMIT = 1 << 30

_LPS_TO_RAS = space_to_ras("LPS")
_NATIVE = {"1.2.840.10008.1.2": (True, True), "1.2.840.10008.1.2.1": (False, True),
           "1.2.840.10008.1.2.2": (False, False)}          # uid -> (implicit VR, little endian)
_DEFLATED = "1.2.840.10008.1.2.1.99"
_PIXEL_DATA = 0x7FE00010
_LONG_VRS = {b"OB", b"OW", b"OF", b"OD", b"OL", b"OV", b"SQ", b"UT", b"UN", b"UC", b"UR", b"SV", b"UV"}
_ENHANCED_TAGS = "PlanePositionSequence, PlaneOrientationSequence and PixelMeasuresSequence"


def _pydicom():
    try:
        import pydicom
    except ImportError:
        raise ImportError("reading DICOM needs pydicom: pip install 'mitvol[dicom]' "
                          "(or pip install pydicom)") from None
    return pydicom


def _line(error) -> str:
    """An exception's message on one line (pydicom's may span several)."""
    return " ".join(str(error).split()) or type(error).__name__


class _Refusal(ValueError):
    """mitvol's own refusal, raised where pydicom's errors are being wrapped."""


# --------------------------------------------------------------------------- files


def _source(path) -> str:
    if isinstance(path, (list, tuple)):
        names = [os.fspath(p) for p in path]
        return names[0] if len(names) == 1 else f"{len(names)} files ({names[0]}, ...)"
    return os.fspath(path)


def _dicomdir_files(path: str) -> list[str]:
    """The files a DICOMDIR refers to (its ``ReferencedFileID`` are relative to its folder)."""
    pydicom = _pydicom()
    try:
        ds = pydicom.dcmread(path)
    except Exception as e:          # pydicom raises its own errors and struct/OS errors
        raise ValueError(f"{path}: not a readable DICOMDIR: {_line(e)}") from None
    base = os.path.dirname(os.path.abspath(path))
    files = []
    for record in ds.get("DirectoryRecordSequence", []):
        parts = record.get("ReferencedFileID")
        if parts is None:
            continue
        parts = [parts] if isinstance(parts, str) else list(parts)
        file = os.path.join(base, *parts)
        if not os.path.isfile(file):
            file_id = "\\".join(parts)
            raise FileNotFoundError(f"{path}: DICOMDIR record ReferencedFileID = {file_id!r} "
                                    f"names {file}, which does not exist: expected the files of the DICOMDIR "
                                    "beside it")
        files.append(file)
    if not files:
        raise ValueError(f"{path}: DICOMDIR holds no ReferencedFileID: expected records of image files")
    return files


def is_dicom_file(path) -> bool:
    """Whether ``path`` is a file with DICOM's part-10 marker (``DICM`` at byte 128):
    how a file without an extension (``IM0001``) is known as DICOM."""
    try:
        with open(path, "rb") as f:
            head = f.read(132)
    except (OSError, TypeError):
        return False
    return head[128:132] == b"DICM"


def _is_dicomdir(path: str) -> bool:
    if os.path.basename(path).upper() == "DICOMDIR":
        return True
    try:
        meta = _pydicom().filereader.read_file_meta_info(path)
    except Exception:           # not a part-10 file at all: the reader says so later
        return False
    return str(meta.get("MediaStorageSOPClassUID", "")) == "1.2.840.10008.1.3.10"


def _files(path) -> tuple[list[str], bool]:
    """``(files, named)``: the files to read, and whether the caller named each (then a
    file that is not DICOM is an error; in a folder it is passed over)."""
    if isinstance(path, (list, tuple)):
        if not path:
            raise ValueError("DICOM files = [] is empty: expected a folder, a DICOMDIR or a list of files")
        files = [os.fspath(p) for p in path]
        for f in files:
            if not os.path.isfile(f):
                raise FileNotFoundError(f"{f}: no such file (in the list of DICOM files)")
        return files, True
    path = os.fspath(path)
    if os.path.isdir(path):
        files = []
        for root, dirs, names in os.walk(path):
            dirs.sort()
            files.extend(os.path.join(root, n) for n in sorted(names))
        if not files:
            raise ValueError(f"{path}: the folder is empty: expected the files of a DICOM series")
        return files, False
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such file or folder")
    if _is_dicomdir(path):
        return _dicomdir_files(path), True
    return [path], True


# ------------------------------------------------------------------------- headers


@dataclasses.dataclass
class _Frame:
    """One 2-D image of a series: where it is, how to read it, how to rescale it."""

    file: "_File"
    index: int                          # frame number within the file
    position: np.ndarray                # ImagePositionPatient, LPS, float64
    row: np.ndarray                     # direction of increasing column index (x), LPS
    col: np.ndarray                     # direction of increasing row index (y), LPS
    spacing: tuple[float, float]        # (row spacing, column spacing) = (sy, sx)
    slope: float
    intercept: float
    thickness: float | None             # SpacingBetweenSlices, else SliceThickness (a lone slice)
    window: tuple[float, float] | None = None   # the first (WindowCenter, WindowWidth), rescaled units

    @property
    def name(self) -> str:
        return self.file.path if self.file.frames == 1 else f"{self.file.path} frame {self.index + 1}"


@dataclasses.dataclass
class _File:
    path: str
    syntax: str
    rows: int
    columns: int
    bits_allocated: int
    bits_stored: int
    signed: bool
    frames: int
    pixel_offset: int | None            # uncompressed: where the pixel values start in the file
    little: bool
    series: str
    description: str
    number: str
    tilt: str | None                    # GantryDetectorTilt, for messages

    @property
    def frame_bytes(self) -> int:
        return self.rows * self.columns * self.bits_allocated // 8

    @property
    def raw_dtype(self) -> np.dtype:
        return np.dtype(f"{'<' if self.little else '>'}{'i' if self.signed else 'u'}{self.bits_allocated // 8}")


def _get(ds, keyword: str, where: str, what: str, tag: str):
    value = ds.get(keyword)
    if value is None or (hasattr(value, "__len__") and not isinstance(value, (str, bytes)) and len(value) == 0) \
            or value == "":
        raise ValueError(f"{where}: DICOM tag {keyword} {tag} is missing: expected {what}")
    return value


def _numbers(value, count: int, where: str, keyword: str, what: str) -> np.ndarray:
    try:
        values = [float(v) for v in (value if not isinstance(value, (str, bytes, int, float)) else [value])]
    except (TypeError, ValueError):
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where}: DICOM tag {keyword} is {_show(value)}: expected {what}")
    return np.array(values, np.float64)


def _show(value) -> str:
    if isinstance(value, (str, bytes, int, float)):
        return repr(value)
    try:
        return "\\".join(str(v) for v in value)
    except TypeError:
        return repr(value)


def _integer(ds, keyword, tag, where, allowed=None, what="an integer"):
    value = _get(ds, keyword, where, what, tag)
    try:
        number = int(value)
        exact = float(value) == number
    except (TypeError, ValueError):
        exact = False
    if not exact or (allowed is not None and number not in allowed):
        raise ValueError(f"{where}: DICOM tag {keyword} is {_show(value)}: expected {what}")
    return number


def _orientation(value, where, keyword="ImageOrientationPatient"):
    v = _numbers(value, 6, where, keyword, "six direction cosines (a row's direction, then a column's)")
    row, col = v[:3], v[3:]
    if abs(np.linalg.norm(row) - 1) > 1e-3 or abs(np.linalg.norm(col) - 1) > 1e-3 or abs(row @ col) > 1e-3:
        raise ValueError(f"{where}: DICOM tag {keyword} is {_show(value)}: expected two orthogonal unit "
                         "vectors (a row's direction cosines, then a column's)")
    # Orthonormalised: the cosines are decimal strings, rounded.
    row = row / np.linalg.norm(row)
    col = col - (col @ row) * row
    return row, col / np.linalg.norm(col)


def _pixel_spacing(value, where, keyword="PixelSpacing"):
    v = _numbers(value, 2, where, keyword, "two spacings > 0 (between rows, between columns), in mm")
    if min(v) <= 0:
        raise ValueError(f"{where}: DICOM tag {keyword} is {_show(value)}: expected two spacings > 0 "
                         "(between rows, between columns), in mm")
    return float(v[0]), float(v[1])


def _rescale(ds, where):
    slope = ds.get("RescaleSlope")
    intercept = ds.get("RescaleIntercept")
    s = 1.0 if slope in (None, "") else float(_numbers(slope, 1, where, "RescaleSlope", "a number")[0])
    i = 0.0 if intercept in (None, "") else float(_numbers(intercept, 1, where, "RescaleIntercept", "a number")[0])
    if s == 0.0:
        raise ValueError(f"{where}: DICOM tag RescaleSlope is {_show(slope)}: expected a number other than 0")
    return s, i


def _thickness(ds):
    for keyword in ("SpacingBetweenSlices", "SliceThickness"):
        value = ds.get(keyword)
        try:
            t = float(value)
        except (TypeError, ValueError):
            continue
        if math.isfinite(t) and t > 0:
            return t
    return None


def _window(ds):
    """The first ``(WindowCenter, WindowWidth)`` of ``ds`` (several windows are listed
    in order, the first the default), or None. In rescaled units (HU for CT: the VOI
    window applies after the rescale, PS3.3 C.11.2.1.2). A window that is not a pair of
    numbers with a width > 0 is display advice that cannot be used, not a broken
    volume: it is left out, and the voxels are read as ever."""
    if ds is None:
        return None

    def first(value):           # pydicom: a DSfloat (a float) for one value, a MultiValue for several
        return float(value if isinstance(value, (str, bytes, int, float)) else value[0])

    try:
        c, w = first(ds.get("WindowCenter")), first(ds.get("WindowWidth"))
    except (TypeError, ValueError, IndexError):
        return None
    return (c, w) if math.isfinite(c) and math.isfinite(w) and w > 0 else None


def _group(ds, per_frame, keyword):
    """The item of functional-group sequence ``keyword``: the frame's own, else the shared one."""
    shared = ds.get("SharedFunctionalGroupsSequence")
    for item in (per_frame, shared[0] if shared else None):
        if item is not None and item.get(keyword):
            return item.get(keyword)[0]
    return None


def _pixel_element(fp, path, implicit, little):
    """``(value offset, value length or None for undefined)`` of the element at ``fp``,
    which pydicom left at the start of the pixel data, or None when it is not there."""
    start = fp.tell()
    head = fp.read(8)
    if len(head) < 8:
        return None
    order = "<" if little else ">"
    group, element = struct.unpack(order + "HH", head[:4])
    if (group << 16 | element) != _PIXEL_DATA:
        return None
    if implicit:
        length = struct.unpack(order + "I", head[4:8])[0]
        offset = start + 8
    elif head[4:6] in _LONG_VRS:
        extra = fp.read(4)
        if len(extra) < 4:
            return None
        length = struct.unpack(order + "I", extra)[0]
        offset = start + 12
    else:
        length = struct.unpack(order + "H", head[6:8])[0]
        offset = start + 8
    return offset, (None if length == 0xFFFFFFFF else length)


def _count_fragments(fp, path, limit):
    """Items of encapsulated pixel data from ``fp`` (just past its element header): the
    basic offset table's entry count and the fragment count, reading only item headers
    (and at most ``limit`` fragments: enough to know that ``limit`` frames are there)."""
    def item():
        head = fp.read(8)
        if len(head) < 8:
            raise ValueError(f"{path}: encapsulated PixelData is cut short: the file ends inside it "
                             "(expected items up to a sequence delimiter)")
        group, element, length = struct.unpack("<HHI", head)
        return group << 16 | element, length

    tag, length = item()
    if tag != 0xFFFEE000:
        raise ValueError(f"{path}: encapsulated PixelData starts with tag ({tag >> 16:04X},{tag & 0xFFFF:04X}): "
                         "expected an item (FFFE,E000), the basic offset table")
    table = length // 4
    fp.seek(length, os.SEEK_CUR)
    fragments = 0
    while fragments < limit:
        tag, length = item()
        if tag == 0xFFFEE0DD:
            break
        if tag != 0xFFFEE000:
            raise ValueError(f"{path}: encapsulated PixelData holds tag ({tag >> 16:04X},{tag & 0xFFFF:04X}): "
                             "expected items (FFFE,E000) and a sequence delimiter (FFFE,E0DD)")
        fragments += 1
        fp.seek(length, os.SEEK_CUR)
    return table, fragments


def _inflate(fp, path):
    """The dataset of a deflated file as bytes of explicit VR little endian, inflating at
    most :data:`DEFLATE_LIMIT` bytes."""
    inflater = zlib.decompressobj(-zlib.MAX_WBITS)
    out = bytearray()
    try:
        while True:
            chunk = fp.read(1 << 20)
            if not chunk:
                break
            out += inflater.decompress(chunk, DEFLATE_LIMIT + 1 - len(out))
            if len(out) > DEFLATE_LIMIT or inflater.unconsumed_tail:
                raise _Refusal(f"{path}: deflated dataset inflates to more than {describe_bytes(DEFLATE_LIMIT)}: "
                                 "expected a DICOM file that size at most (decompression stopped there)")
        out += inflater.flush()
    except zlib.error as e:
        raise _Refusal(f"{path}: deflated dataset is corrupt: {_line(e)}") from None
    return bytes(out)


def _read_header(path: str, named: bool, with_pixels: bool = False):
    """``(dataset, transfer syntax, pixel element, fragments)``, or None for a file in a
    folder that is not DICOM. The pixel element is ``(value offset, length or None)``
    (None: no PixelData); fragments ``(offset table entries, fragments)`` for
    encapsulated data. ``with_pixels``: the whole dataset, pixel data included."""
    pydicom = _pydicom()
    with open(path, "rb") as fp:
        head = fp.read(132)
        if len(head) < 132 or head[128:132] != b"DICM":
            if not named:
                return None
            raise ValueError(f"{path}: not a DICOM file: expected the 'DICM' marker at byte 128 "
                             "(a DICOM part-10 file)")
        try:
            fp.seek(0)
            pydicom.filereader.read_preamble(fp, False)
            # pydicom's own file-meta reader (private, pinned at 3.0.2): dcmread would
            # inflate a deflated dataset with no bound, and hides where the pixels start.
            meta = pydicom.filereader._read_file_meta_info(fp)
            syntax = str(meta.get("TransferSyntaxUID", ""))
            if not syntax:
                raise _Refusal(f"{path}: DICOM tag TransferSyntaxUID (0002,0010) is missing: "
                                 "expected the file meta's transfer syntax")
            if syntax == _DEFLATED:
                buffer = _io.BytesIO(_inflate(fp, path))
                implicit, little, source = False, True, buffer
            else:
                implicit, little = _NATIVE.get(syntax, (False, True))
                source = fp
            stop = None if with_pixels else (lambda tag, vr, length: tag == _PIXEL_DATA)
            ds = pydicom.filereader.read_dataset(source, implicit, little, stop_when=stop)
        except _Refusal:
            raise
        except Exception as e:          # pydicom raises its own errors and struct/OS errors
            raise ValueError(f"{path}: not a readable DICOM file: {_line(e)}") from None
        ds.file_meta = meta
        element = None if with_pixels else _pixel_element(source, path, implicit, little)
        if element is not None and (element[1] is None) != (syntax not in _NATIVE and syntax != _DEFLATED):
            raise ValueError(f"{path}: PixelData has {'an undefined' if element[1] is None else 'a defined'} "
                             f"length, but the transfer syntax {_syntax_name(syntax)} is "
                             f"{'uncompressed' if element[1] is None else 'compressed'}: expected "
                             f"{'a defined length' if element[1] is None else 'encapsulated fragments'}")
        frames = None
        if element is not None and element[1] is None:
            frames = _count_fragments(source, path, _frame_count(ds, path))
        return ds, syntax, element, frames


def _stated_tilt(ds):
    try:
        return f"{float(ds.get('GantryDetectorTilt')):g}°"
    except (TypeError, ValueError):
        return None


def _frame_count(ds, path) -> int:
    if ds.get("NumberOfFrames") in (None, ""):
        return 1
    frames = _integer(ds, "NumberOfFrames", "(0028,0008)", path, what="an integer >= 1")
    if frames < 1:
        raise ValueError(f"{path}: DICOM tag NumberOfFrames is {frames}: expected an integer >= 1")
    return frames


def _syntax_name(uid: str) -> str:
    from pydicom.uid import UID
    name = UID(uid).name
    return f"'{name}' ({uid})" if name != uid else f"{uid} (unknown to pydicom)"


def _check_decoder(path: str, syntax: str) -> None:
    """Refuse a transfer syntax whose pixel data nothing installed can decode."""
    if syntax in _NATIVE or syntax == _DEFLATED:
        return
    from pydicom.pixels.decoders.base import get_decoder
    try:
        decoder = get_decoder(syntax)
    except (NotImplementedError, ValueError):
        raise ValueError(f"{path}: transfer syntax {_syntax_name(syntax)} has no pixel data decoder in "
                         "pydicom: expected an image syntax (uncompressed, deflate, RLE, JPEG, JPEG-LS, "
                         "JPEG 2000)") from None
    if not decoder.is_available:
        missing = "; ".join(decoder.missing_dependencies)
        raise ValueError(f"{path}: transfer syntax {_syntax_name(syntax)} needs a decoder that is not "
                         f"installed: expected one of pydicom's plugins for it ({missing}); JPEG baseline, "
                         "extended, lossless and JPEG-LS come with pip install 'mitvol[dicom-jpeg]'")


def _file_frames(path: str, named: bool) -> list[_Frame] | None:
    """The frames of the file at ``path`` (None: not DICOM in a folder; []: no image)."""
    header = _read_header(path, named)
    if header is None:
        return None
    ds, syntax, element, fragments = header
    if element is None and "Rows" not in ds and "Columns" not in ds:
        return []                       # a DICOMDIR, a structured report, a presentation state
    where = path
    rows = _integer(ds, "Rows", "(0028,0010)", where, what="the number of rows, >= 1")
    columns = _integer(ds, "Columns", "(0028,0011)", where, what="the number of columns, >= 1")
    if rows < 1 or columns < 1:
        raise ValueError(f"{where}: DICOM tags Rows, Columns are {rows}, {columns}: expected values >= 1")
    _integer(ds, "SamplesPerPixel", "(0028,0002)", where, allowed=(1,),
             what="1 (a greyscale image; colour images are not volumes mitvol reads)")
    photometric = str(ds.get("PhotometricInterpretation", "MONOCHROME2")).strip()
    if photometric not in ("MONOCHROME1", "MONOCHROME2"):
        # PALETTE COLOR has one sample per pixel too, but its values index a colour table
        raise ValueError(f"{where}: DICOM tag PhotometricInterpretation is {photometric!r}: expected "
                         "MONOCHROME2 or MONOCHROME1 (greyscale values)")
    bits = _integer(ds, "BitsAllocated", "(0028,0100)", where, allowed=(8, 16, 32), what="8, 16 or 32")
    stored = _integer(ds, "BitsStored", "(0028,0101)", where, allowed=range(1, bits + 1),
                      what=f"1 to {bits} (BitsAllocated)")
    signed = _integer(ds, "PixelRepresentation", "(0028,0103)", where, allowed=(0, 1),
                      what="0 (unsigned) or 1 (two's complement)") == 1
    frames = _frame_count(ds, where)
    if element is None:
        raise ValueError(f"{where}: DICOM tag PixelData (7FE0,0010) is missing: expected the image's pixels "
                         "(FloatPixelData and DoubleFloatPixelData are not read)")
    offset, length = element
    frame_bytes = rows * columns * bits // 8
    if length is not None:
        need = frames * frame_bytes
        if length < need:
            raise ValueError(f"{where}: PixelData holds {describe_bytes(length)}, but NumberOfFrames = {frames} "
                             f"of {columns}x{rows} pixels of {bits} bits need {describe_bytes(need)}: "
                             "expected the header's frames (the file is truncated or the header is wrong)")
        if offset + need > os.path.getsize(path) and syntax != _DEFLATED:
            raise ValueError(f"{where}: PixelData needs {describe_bytes(need)} from byte {offset}, but the file "
                             f"holds {describe_bytes(os.path.getsize(path))}: the file is truncated")
    else:
        table, count = fragments
        if count < frames or (table and table < frames):
            raise ValueError(f"{where}: encapsulated PixelData holds {count} fragment(s), but NumberOfFrames = "
                             f"{frames}: expected at least one fragment per frame")
    _check_decoder(where, syntax)
    little = _NATIVE.get(syntax, (False, True))[1]
    file = _File(path, syntax, rows, columns, bits, stored, signed, frames,
                 offset if syntax in _NATIVE else None, little,
                 str(_get(ds, "SeriesInstanceUID", where, "the series' UID", "(0020,000E)")),
                 str(ds.get("SeriesDescription", "")), str(ds.get("SeriesNumber", "")),
                 _stated_tilt(ds))
    per_frame = ds.get("PerFrameFunctionalGroupsSequence")
    shared = ds.get("SharedFunctionalGroupsSequence")
    if per_frame is None and shared is None:
        if frames != 1:
            raise ValueError(f"{where}: NumberOfFrames = {frames} but the file has no "
                             "PerFrameFunctionalGroupsSequence: expected an enhanced multi-frame object "
                             f"whose frames carry {_ENHANCED_TAGS}")
        row, col = _orientation(_get(ds, "ImageOrientationPatient", where, "the direction cosines of a row "
                                     "and a column", "(0020,0037)"), where)
        position = _numbers(_get(ds, "ImagePositionPatient", where, "the position of the first voxel, in mm",
                                 "(0020,0032)"), 3, where, "ImagePositionPatient", "three numbers (x, y, z), in mm")
        spacing = _pixel_spacing(_get(ds, "PixelSpacing", where, "the spacing between rows and between "
                                      "columns, in mm", "(0028,0030)"), where)
        slope, intercept = _rescale(ds, where)
        return [_Frame(file, 0, position, row, col, spacing, slope, intercept, _thickness(ds), _window(ds))]
    if per_frame is not None and len(per_frame) != frames:
        raise ValueError(f"{where}: PerFrameFunctionalGroupsSequence holds {len(per_frame)} item(s), but "
                         f"NumberOfFrames = {frames}: expected one item per frame")
    out = []
    for f in range(frames):
        item = per_frame[f] if per_frame is not None else None
        name = where if frames == 1 else f"{where} frame {f + 1}"
        plane = _group(ds, item, "PlanePositionSequence")
        orient = _group(ds, item, "PlaneOrientationSequence")
        measures = _group(ds, item, "PixelMeasuresSequence")
        values = _group(ds, item, "PixelValueTransformationSequence")
        for keyword, group, tag in (("PlanePositionSequence", plane, "ImagePositionPatient"),
                                    ("PlaneOrientationSequence", orient, "ImageOrientationPatient"),
                                    ("PixelMeasuresSequence", measures, "PixelSpacing")):
            if (group is None or tag not in group) and tag not in ds:
                raise ValueError(f"{name}: DICOM tag {keyword} > {tag} is missing (per-frame and shared "
                                 f"functional groups): expected {_ENHANCED_TAGS} for every frame")
        plane = plane if plane is not None and "ImagePositionPatient" in plane else ds
        orient = orient if orient is not None and "ImageOrientationPatient" in orient else ds
        measures = measures if measures is not None and "PixelSpacing" in measures else ds
        row, col = _orientation(orient.ImageOrientationPatient, name)
        position = _numbers(plane.ImagePositionPatient, 3, name, "ImagePositionPatient",
                            "three numbers (x, y, z), in mm")
        spacing = _pixel_spacing(measures.PixelSpacing, name)
        slope, intercept = _rescale(values if values is not None else ds, name)
        out.append(_Frame(file, f, position, row, col, spacing, slope, intercept,
                          _thickness(measures) or _thickness(ds),
                          _window(_group(ds, item, "FrameVOILUTSequence")) or _window(ds)))
    return out


# --------------------------------------------------------------------------- series


def _scan(path, series, progress_bar):
    """The frames of the chosen series in ``path`` (unsorted), and the source's name."""
    files, named = _files(path)
    source = _source(path)
    bar = _bar(len(files), "mitvol: DICOM headers", "file") if progress_bar and len(files) > PROGRESS_FRAMES \
        else None
    frames, skipped = [], 0
    try:
        for f in files:
            got = _file_frames(f, named)
            if got is None:
                skipped += 1
            else:
                frames.extend(got)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if not frames:
        raise ValueError(f"{source}: holds no DICOM image ({len(files)} file(s) looked at"
                         + (f", {skipped} not DICOM" if skipped else "") + "): expected the files of an image series")
    groups = {}
    for fr in frames:
        groups.setdefault(fr.file.series, []).append(fr)
    return source, _choose(source, groups, series)


def _series_line(uid, frames) -> str:
    f = frames[0].file
    number = f" (series {f.number})" if f.number else ""
    return f"{uid} {f.description!r}{number}, {len(frames)} slice(s)"


def _choose(source, groups, series):
    if series is None:
        if len(groups) == 1:
            return next(iter(groups.values()))
        listing = "; ".join(_series_line(u, fr) for u, fr in groups.items())
        raise ValueError(f"{source}: holds {len(groups)} image series: {listing}: expected one series "
                         "(pass series= one SeriesInstanceUID or SeriesNumber)")
    key = str(series).strip()
    if key in groups:
        return groups[key]
    by_number = [u for u, fr in groups.items() if fr[0].file.number == key]
    if len(by_number) == 1:
        return groups[by_number[0]]
    listing = "; ".join(_series_line(u, fr) for u, fr in groups.items())
    how = "several series have that SeriesNumber" if by_number else "no series has that SeriesInstanceUID or SeriesNumber"
    raise ValueError(f"series = {series!r} is invalid for {source}: {how}: expected one of: {listing}")


@dataclasses.dataclass
class _Geometry:
    """Where the sorted frames sit, and the grid they are read or resampled onto."""

    frames: list[_Frame]                # sorted along the normal
    t: np.ndarray                       # their positions along the normal, relative to frame 0
    shift: np.ndarray                   # (n, 2): in-plane offsets from frame 0, in pixels (x, y)
    dims: tuple[int, int, int]
    spacing: tuple[float, float, float]
    origin: np.ndarray                  # LPS, the centre of voxel (0, 0, 0)
    axes: np.ndarray                    # LPS, columns x, y, z
    resample: bool
    offset: tuple[int, int] = (0, 0)    # resampled grid's first pixel, in frame 0's pixels (x, y)


def _fmt(v) -> str:
    return f"{v:.6g}"


def _geometry(source: str, frames: list[_Frame], resample: bool) -> _Geometry:
    first = frames[0]
    for fr in frames[1:]:
        f, g = fr.file, first.file
        if (f.rows, f.columns) != (g.rows, g.columns):
            raise ValueError(f"{fr.name}: image of {f.columns}x{f.rows} pixels (Columns x Rows), but "
                             f"{first.name} has {g.columns}x{g.rows}: expected one size per series")
        if (f.bits_allocated, f.signed) != (g.bits_allocated, g.signed):
            raise ValueError(f"{fr.name}: BitsAllocated {f.bits_allocated}, PixelRepresentation {int(f.signed)}, "
                             f"but {first.name} has {g.bits_allocated}, {int(g.signed)}: expected one pixel type "
                             "per series")
        if np.abs(fr.row - first.row).max() > 1e-3 or np.abs(fr.col - first.col).max() > 1e-3:
            raise ValueError(f"{fr.name}: ImageOrientationPatient is "
                             f"{_show(np.round(np.r_[fr.row, fr.col], 6))}, but {first.name} has "
                             f"{_show(np.round(np.r_[first.row, first.col], 6))}: expected one orientation per "
                             "series (is a localizer image in it?)")
        if not np.allclose(fr.spacing, first.spacing, rtol=1e-4, atol=0):
            raise ValueError(f"{fr.name}: PixelSpacing is {_show(fr.spacing)}, but {first.name} has "
                             f"{_show(first.spacing)}: expected one pixel spacing per series")
    row, col = first.row, first.col
    normal = np.cross(row, col)
    sy, sx = first.spacing
    order = sorted(range(len(frames)), key=lambda i: float(frames[i].position @ normal))
    frames = [frames[i] for i in order]
    rel = np.array([fr.position - frames[0].position for fr in frames])
    t = rel @ normal
    lateral = rel - np.outer(t, normal)
    shift = np.stack([lateral @ row / sx, lateral @ col / sy], axis=1)
    n = len(frames)
    X, Y = first.file.columns, first.file.rows
    axes = np.stack([row, col, normal], axis=1)
    if n == 1:
        sz = first.thickness or 1.0
        return _Geometry(frames, t, shift, (X, Y, 1), (sx, sy, sz), frames[0].position, axes, False)
    steps = np.diff(t)
    for k in np.flatnonzero(steps <= 1e-6 * max(sx, sy)):
        raise ValueError(f"{source}: {frames[k].name} and {frames[k + 1].name} are both at "
                         f"{_fmt(frames[k].position @ normal)} mm along the slice normal: expected one slice per "
                         "position (several acquisitions, echoes or time points in one series?)")
    step = float(np.median(steps))
    span = float(t[-1])
    regular = span / (n - 1)
    tilt = np.abs(shift).max() > GRID_TOLERANCE
    irregular = np.abs(steps - step).max() > GRID_TOLERANCE * step
    off_grid = np.abs(t - regular * np.arange(n)).max() > GRID_TOLERANCE * regular
    if not resample:
        if tilt:
            k = int(np.argmax(np.abs(shift).max(axis=1)))
            moved = float(np.linalg.norm(lateral[k]))
            angle = math.degrees(math.atan2(moved, float(t[k])))
            stated = frames[0].file.tilt
            raise ValueError(f"{source}: gantry tilt: the slice positions move {_fmt(moved)} mm within the slice "
                             f"plane over {_fmt(float(t[k]))} mm along the normal ({frames[0].name} to "
                             f"{frames[k].name}), a tilt of {_fmt(angle)}° from the slice normal"
                             + (f" (GantryDetectorTilt {stated})" if stated else "")
                             + ": expected positions along the normal (pass resample=True to resample)")
        if irregular:
            k = int(np.argmax(np.abs(steps - step)))
            ratio = float(steps[k]) / step
            gap = ratio > 1.5 and abs(ratio - round(ratio)) < 0.1      # a whole number of slices left out
            base = float(frames[0].position @ normal)
            raise ValueError(f"{source}: {'gap in the series' if gap else 'irregular spacing'}: {frames[k].name} "
                             f"at {_fmt(base + t[k])} mm and {frames[k + 1].name} at {_fmt(base + t[k + 1])} mm "
                             f"along the slice normal are {_fmt(float(steps[k]))} mm apart, but the expected "
                             f"spacing (the median step) is {_fmt(step)} mm"
                             + (f" ({round(ratio) - 1} slice(s) missing?)" if gap else "")
                             + ": expected regular positions (pass resample=True to resample onto a regular grid)")
        if off_grid:
            k = int(np.argmax(np.abs(t - regular * np.arange(n))))
            raise ValueError(f"{source}: irregular spacing: {frames[k].name} is "
                             f"{_fmt(abs(float(t[k]) - regular * k))} mm off the regular grid of spacing "
                             f"{_fmt(regular)} mm (steps from {_fmt(float(steps.min()))} to "
                             f"{_fmt(float(steps.max()))} mm): expected regular positions (pass resample=True "
                             "to resample onto a regular grid)")
    if not (tilt or irregular or off_grid):     # always so here without resample: refused above
        return _Geometry(frames, t, shift, (X, Y, n), (sx, sy, regular), frames[0].position, axes, False)
    count = int(round(span / step)) + 1
    sz = span / (count - 1)
    lo = np.floor(shift.min(axis=0) + GRID_TOLERANCE).astype(int)
    hi = np.ceil(shift.max(axis=0) - GRID_TOLERANCE).astype(int)
    dims = (X + int(hi[0] - lo[0]), Y + int(hi[1] - lo[1]), count)
    origin = frames[0].position + lo[0] * sx * row + lo[1] * sy * col
    return _Geometry(frames, t, shift, dims, (sx, sy, sz), origin, axes, True, (int(lo[0]), int(lo[1])))


def _dtype_for(frames, ranges) -> np.dtype:
    """int16 when every rescaled value is an integer in int16's range, else float32.
    ``ranges``: each frame's stored (min, max)."""
    for fr, (lo, hi) in zip(frames, ranges):
        if not (float(fr.slope).is_integer() and float(fr.intercept).is_integer()):
            return np.dtype(np.float32)
        a, b = sorted((fr.slope * lo + fr.intercept, fr.slope * hi + fr.intercept))
        if a < -32768 or b > 32767:
            return np.dtype(np.float32)
    return np.dtype(np.int16)


def _placement(geo: _Geometry):
    origin = _LPS_TO_RAS @ geo.origin
    axes = _LPS_TO_RAS @ geo.axes
    return tuple(float(o) for o in origin), axes


def _plan(path, series, resample, progress_bar=False):
    if not isinstance(resample, (bool, np.bool_)):
        raise ValueError(f"resample = {resample!r} is invalid: expected True or False")
    source, frames = _scan(path, series, progress_bar)
    return source, _geometry(source, frames, bool(resample))


def read_info(path, series=None, resample=False) -> VolumeInfo:
    """Dims, spacing, origin, axes and type of the series at ``path``, from the headers
    alone, pixel data unread. The type: ``int16`` when every slope and intercept is an
    integer, else (and when resampled) ``float32``. :func:`read` decides from the values:
    it gives ``float32`` also where an integer rescale leaves int16's range, which the
    headers cannot tell (``BitsStored`` only bounds it: a GE CT's signed 16 bits with
    intercept −1024 could, its values never do; unsigned 16-bit MR above 32767 does)."""
    source, geo = _plan(path, series, resample)
    integral = all(float(fr.slope).is_integer() and float(fr.intercept).is_integer() for fr in geo.frames)
    dtype = np.dtype(np.int16 if integral and not geo.resample else np.float32)
    origin, axes = _placement(geo)
    return VolumeInfo(geo.dims, dtype.name, 1, geo.spacing, origin, axes, source=source)


# ---------------------------------------------------------------------------- pixels


def _bar(total, desc, unit):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, disable=None)


def _read_pixels(geo: _Geometry, progress) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The stored values of every frame in order, native byte order, masked to
    ``BitsStored`` (sign-extended when signed), and each frame's (min, max)."""
    first = geo.frames[0].file
    X, Y = first.columns, first.rows
    raw = np.empty((len(geo.frames), Y, X), first.raw_dtype.newbyteorder("="))
    by_file = {}
    for k, fr in enumerate(geo.frames):
        by_file.setdefault(fr.file.path, []).append((k, fr))
    own = progress is None and len(geo.frames) > PROGRESS_FRAMES
    bar = _bar(len(geo.frames), "mitvol: DICOM", "slice") if own else None
    try:
        for path, items in by_file.items():
            file = items[0][1].file
            if file.pixel_offset is not None:
                with open(path, "rb") as fp:
                    for k, fr in items:
                        fp.seek(file.pixel_offset + fr.index * file.frame_bytes)
                        got = fp.readinto(memoryview(raw[k]).cast("B"))
                        if got != file.frame_bytes:
                            raise ValueError(f"{fr.name}: PixelData ends after {got} of the frame's "
                                             f"{file.frame_bytes} bytes: the file is truncated (or changed "
                                             "while it was read)")
                        if not file.little:
                            raw[k].byteswap(inplace=True)
                        _tick(bar, progress, raw[k].nbytes)
            else:
                _decode_file(path, file, items, raw, bar, progress)
    finally:
        if bar is not None:
            bar.close()
    ranges = []
    for k, fr in enumerate(geo.frames):
        bits, stored = fr.file.bits_allocated, fr.file.bits_stored
        plane = raw[k]
        if stored < bits:
            # Bits above BitsStored are not part of the value (old overlays live there).
            if fr.file.signed:
                shift = bits - stored
                np.left_shift(plane, shift, out=plane)
                np.right_shift(plane, shift, out=plane)
            else:
                np.bitwise_and(plane, (1 << stored) - 1, out=plane)
        ranges.append((int(plane.min()), int(plane.max())))
    return raw, ranges


def _tick(bar, progress, nbytes):
    if bar is not None:
        bar.update(1)
    if progress is not None:
        progress(nbytes)


def _decode_file(path, file, items, raw, bar, progress):
    """Frames of a deflated or encapsulated file: whole dataset, then pydicom's decoders."""
    ds, syntax, _, _ = _read_header(path, True, with_pixels=True)
    data = ds.get("PixelData")
    if data is None:
        raise ValueError(f"{path}: DICOM tag PixelData (7FE0,0010) is missing: expected the image's pixels")
    if syntax == _DEFLATED:
        values = np.frombuffer(data, file.raw_dtype, count=file.frames * file.rows * file.columns)
        values = values.reshape(file.frames, file.rows, file.columns)
        for k, fr in items:
            raw[k] = values[fr.index]
            _tick(bar, progress, raw[k].nbytes)
        return
    from pydicom.pixels import pixel_array
    for k, fr in items:
        try:
            plane = pixel_array(ds, index=fr.index if file.frames > 1 else None)
        except Exception as e:          # a decoder plugin's own error types
            raise ValueError(f"{fr.name}: pixel data in {_syntax_name(syntax)} could not be decoded: "
                             f"{_line(e)}") from None
        if plane.shape != (file.rows, file.columns):
            raise ValueError(f"{fr.name}: decoded frame has shape {plane.shape}: expected "
                             f"{file.rows}x{file.columns} (Rows x Columns)")
        raw[k] = plane
        _tick(bar, progress, raw[k].nbytes)


def _rescaled(geo: _Geometry, raw: np.ndarray, ranges) -> np.ndarray:
    """``slope · stored + intercept`` per frame, as int16 when exact, else float32."""
    frames = geo.frames
    dtype = _dtype_for(frames, ranges)
    if dtype == np.int16:
        if raw.dtype.itemsize == 2:
            # In place, in 16-bit modular arithmetic: exact, since every result fits int16.
            wrap = raw.view(np.uint16)
            for k, fr in enumerate(frames):
                if fr.slope != 1:
                    np.multiply(wrap[k], np.uint16(int(fr.slope) % 65536), out=wrap[k])
                if fr.intercept != 0:
                    np.add(wrap[k], np.uint16(int(fr.intercept) % 65536), out=wrap[k])
            return raw.view(np.int16)
        out = np.empty(raw.shape, np.int16)
        for k, fr in enumerate(frames):
            out[k] = raw[k].astype(np.int64) * int(fr.slope) + int(fr.intercept)
        return out
    out = np.empty(raw.shape, np.float32)
    for k, fr in enumerate(frames):
        out[k] = raw[k].astype(np.float64) * fr.slope + fr.intercept
    return out


def _shifted(plane: np.ndarray, dx: float, dy: float, shape, fill) -> np.ndarray:
    """``out[j, i] = plane(i - dx, j - dy)``, bilinear, ``fill`` outside ``plane``."""
    Y, X = shape
    ix, iy = math.floor(dx), math.floor(dy)
    fx, fy = dx - ix, dy - iy
    # padded[j + 1, i + 1] = plane(i - ix, j - iy) wherever that exists
    padded = np.full((Y + 2, X + 2), fill, np.float32)
    h, w = plane.shape
    y0, x0 = iy + 1, ix + 1
    ys, xs = slice(max(y0, 0), min(y0 + h, Y + 2)), slice(max(x0, 0), min(x0 + w, X + 2))
    if ys.start < ys.stop and xs.start < xs.stop:
        padded[ys, xs] = plane[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
    # plane(i - dx) = (1 - fx)·plane(i - ix) + fx·plane(i - ix - 1)
    out = np.zeros((Y, X), np.float32)
    for wy, oy in ((1 - fy, 1), (fy, 0)):
        for wx, ox in ((1 - fx, 1), (fx, 0)):
            if wx * wy:
                out += np.float32(wx * wy) * padded[oy:oy + Y, ox:ox + X]
    return out


def _resampled(geo: _Geometry, data: np.ndarray) -> np.ndarray:
    """The series on the regular grid of ``geo``: each output slice at ``k·sz`` along the
    normal is linear between the two acquired slices around it, each sampled (bilinear)
    where the normal through the output voxel meets it."""
    X, Y, Z = geo.dims
    sz = geo.spacing[2]
    fill = float(data.min())
    out = np.empty((Z, Y, X), np.float32)
    cache = {}

    def planar(k):
        if k not in cache:
            if len(cache) > 2:
                cache.pop(min(cache))
            dx = geo.shift[k, 0] - geo.offset[0]
            dy = geo.shift[k, 1] - geo.offset[1]
            cache[k] = _shifted(data[k], dx, dy, (Y, X), fill)
        return cache[k]

    t = geo.t
    for j in range(Z):
        z = min(j * sz, float(t[-1]))
        k = min(int(np.searchsorted(t, z, side="right")) - 1, len(t) - 2)
        w = (z - t[k]) / (t[k + 1] - t[k])
        w = 0.0 if abs(w) < 1e-9 else (1.0 if abs(w - 1) < 1e-9 else w)
        if w == 0.0:
            out[j] = planar(k)
        elif w == 1.0:
            out[j] = planar(k + 1)
        else:
            out[j] = np.float32(1 - w) * planar(k) + np.float32(w) * planar(k + 1)
    return out


def read(path, series=None, resample=False, progress=None) -> VolumeData:
    """The series at ``path`` (a folder, a list of files, a DICOMDIR or one file) as a
    volume in mitvol's RAS world; ``series`` picks one of several, ``resample`` puts an
    irregular or tilted series onto a regular grid (see the module's docstring).
    ``progress``: called with the bytes of each frame read (else a tqdm bar for long series)."""
    source, geo = _plan(path, series, resample, progress_bar=progress is None)
    raw, ranges = _read_pixels(geo, progress)
    data = _rescaled(geo, raw, ranges)
    if geo.resample:
        data = _resampled(geo, data)
    origin, axes = _placement(geo)
    return VolumeData(data, geo.spacing, origin, axes, source=source, metadata=_series_window(geo.frames))


def _series_window(frames) -> dict:
    """``{"WindowCenter": c, "WindowWidth": w}``: the window most slices state (ties: the
    first along the normal; slices of one series nearly always agree), or ``{}``."""
    windows = [fr.window for fr in frames if fr.window is not None]
    if not windows:
        return {}
    best = max(dict.fromkeys(windows), key=windows.count)    # dict.fromkeys: first-seen order
    return {"WindowCenter": best[0], "WindowWidth": best[1]}


def write(path, volume: VolumeData, progress=None) -> None:
    """Refused: mitvol reads DICOM and writes the other formats."""
    raise ValueError(f"{path}: mitvol does not write DICOM: expected one of .raw, .nrrd, .vol, .npy, "
                     ".nii, .nii.gz, .tif, .tiff, .zarr to write to")
