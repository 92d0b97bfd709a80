"""NRRD files that lie, are cut or are not NRRD at all: each is refused with one
ValueError line that names the file, the field, its value and what was expected,
and a compressed file is never inflated far past what its header promises.

The files are written byte by byte here, not with pynrrd, so that the header says
exactly what each case needs.
"""

from __future__ import annotations

import bz2
import gzip
import tracemalloc
import zlib

import nrrd as pynrrd
import numpy as np
import pytest

from mitvol import io


def nrrd_bytes(payload: bytes = b"", **fields) -> bytes:
    """An attached NRRD: the magic line, ``fields`` in order (None drops a default
    one; underscores in names become spaces), a blank line, ``payload``."""
    header = {"type": "uchar", "dimension": 3, "sizes": "4 4 4", "encoding": "raw"}
    header.update({k.replace("_", " "): v for k, v in fields.items()})
    lines = "".join(f"{k}: {v}\n" for k, v in header.items() if v is not None)
    return f"NRRD0004\n{lines}\n".encode() + payload


def refusal(path, *, info=True) -> str:
    """The message of the ValueError that reading ``path`` raises (and reading only
    its header too, when ``info``): one line, starting with the file."""
    calls = [io.load, io.load_info] if info else [io.load]
    messages = []
    for call in calls:
        with pytest.raises(ValueError) as e:
            call(path)
        assert type(e.value) is ValueError        # not a pynrrd or zlib type leaking through
        messages.append(str(e.value))
    message = messages[0]
    assert all(m == message for m in messages)
    assert "\n" not in message and message.startswith(f"{path}: ")
    return message


VOXELS = bytes(range(64))


# Header defects: each refused before any voxel is read, by io.load_info too.
HEADER_CASES = {
    "empty": (b"", ["the file is empty", "expected an NRRD header", "NRRD0001"]),
    "not_nrrd": (b"P5 4 4 255\n" + VOXELS, ["first line 'P5 4 4 255'", "expected NRRD0001 to NRRD0005"]),
    "no_dimension": (nrrd_bytes(VOXELS, dimension=None),
                     ["no 'dimension' field", "expected an integer, 3"]),
    "too_few_sizes": (nrrd_bytes(VOXELS, sizes="4 4"),
                      ["'sizes' is '4 4'", "'dimension' is 3", "expected 3 sizes"]),
    "unreadable_sizes": (nrrd_bytes(VOXELS, sizes="4 x 4"),
                         ["'sizes' is '4 x 4'", "expected one positive integer per axis"]),
    "zero_size": (nrrd_bytes(VOXELS, sizes="4 0 4"), ["'sizes' is '4 0 4'", "expected positive integers"]),
    "unknown_encoding": (nrrd_bytes(VOXELS, encoding="hex"),
                         ["'encoding' is 'hex'", "expected raw, gzip (gz), bzip2 (bz2) or ascii"]),
    "no_endian": (nrrd_bytes(bytes(128), type="ushort"),
                  ["no 'endian' field", "'ushort'", "expected little or big"]),
    "bad_endian": (nrrd_bytes(bytes(128), type="ushort", endian="middle"),
                   ["'endian' is 'middle'", "expected little or big"]),
    "zero_spacing": (nrrd_bytes(VOXELS, spacings="0 1 1"),
                     ["'spacings' is '0 1 1'", "expected finite numbers > 0"]),
    "directions_per_axis": (nrrd_bytes(VOXELS, space="RAS", space_directions="(1,0,0) (0,1,0)"),
                            ["'space directions' is '(1,0,0) (0,1,0)'", "expected one vector (or none) for each of the 3 axes"]),
    "duplicate_field": (nrrd_bytes(VOXELS) .replace(b"encoding: raw\n", b"encoding: raw\nsizes: 2 2 2\n"),
                        ["'sizes' appears again, as '2 2 2'", "expected each field once"]),
}


@pytest.mark.parametrize("case", list(HEADER_CASES))
def test_nrrd_header_defects_are_one_line_value_errors(tmp_path, case):
    data, pieces = HEADER_CASES[case]
    path = tmp_path / f"{case}.nrrd"
    path.write_bytes(data)
    message = refusal(path)
    for piece in pieces:
        assert piece in message, message


def gz(data: bytes) -> bytes:
    return gzip.compress(data, mtime=0)


# Data defects: the header is fine (io.load_info reads it), the data are not.
DATA_CASES = {
    "corrupt_gzip": (nrrd_bytes(b"\x1f\x8b\x08\x00" + bytes(range(200, 250)), encoding="gzip"),
                     ["'encoding' is 'gzip'", "not valid gzip data", "expected a gzip stream of 64 bytes"]),
    "corrupt_bzip2": (nrrd_bytes(b"BZh91AY&SY" + bytes(40), encoding="bzip2"),
                      ["'encoding' is 'bzip2'", "not valid bzip2 data", "expected a bzip2 stream of 64 bytes"]),
    # Cut in the middle of the voxels.
    "truncated_gzip": (nrrd_bytes(gz(np.random.default_rng(0).bytes(64))[:40], encoding="gzip"),
                       ["gzip data is cut short", "of the 64 bytes that the header (sizes 4×4×4, type uchar) needs",
                        "the file is truncated"]),
    # All the voxels there, only the stream's end (CRC and length) cut off: pynrrd
    # reads this without a word, but the data cannot be checked.
    "gzip_without_its_end": (nrrd_bytes(gz(VOXELS)[:-8], encoding="gzip"),
                             ["gzip data is cut short", "the file is truncated"]),
    "truncated_bzip2": (nrrd_bytes(bz2.compress(VOXELS)[:30], encoding="bzip2"),
                        ["bzip2 data is cut short", "the file is truncated"]),
    "ascii_not_numbers": (nrrd_bytes(b" ".join([b"1"] * 63 + [b"x"]), encoding="ascii"),
                          ["'encoding' is 'ascii'", "not a uchar value", "expected numbers"]),
    "ascii_too_few": (nrrd_bytes(b" ".join([b"1"] * 60), encoding="ascii"),
                      ["ascii data holds 60 values", "needs 64", "truncated"]),
    "byte_skip_backwards_in_gzip": (nrrd_bytes(gz(VOXELS), encoding="gzip", byte_skip=-1),
                                    ["'byte skip' is -1", "expected a value >= 0 with encoding gzip"]),
    "missing_data_file": (nrrd_bytes(b"", data_file="gone.raw"),
                          ["'data file' names 'gone.raw'", "expected an existing file", "gone.raw is missing"]),
    "data_in_many_files": (nrrd_bytes(b"", data_file="slice%03d.raw 0 3 1"),
                           ["'data file' is 'slice%03d.raw 0 3 1'", "expected one data file name"]),
}


@pytest.mark.parametrize("case", list(DATA_CASES))
def test_nrrd_data_defects_are_one_line_value_errors(tmp_path, case):
    data, pieces = DATA_CASES[case]
    path = tmp_path / f"{case}.nrrd"
    path.write_bytes(data)
    assert io.load_info(path).dims == (4, 4, 4)
    message = refusal(path, info=False)
    for piece in pieces:
        assert piece in message, message


def zeros_compressed(encoding: str, nbytes: int) -> bytes:
    """``nbytes`` zero bytes, compressed in 1 MiB steps (never all in memory)."""
    c = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS) if encoding == "gzip" else bz2.BZ2Compressor(9)
    block = bytes(1 << 20)
    parts = [c.compress(block) for _ in range(nbytes >> 20)]
    return b"".join(parts) + c.flush()


@pytest.mark.parametrize("encoding, inflated", [("gzip", 256 << 20), ("bzip2", 32 << 20)])
def test_nrrd_compression_bomb_stops_at_the_expected_size(tmp_path, encoding, inflated):
    # A header that claims 8³ bytes over data that inflate to hundreds of MiB (the
    # issue's 0.8 MB file inflated to 1.65 GiB before it was refused): the reader
    # must stop a small margin past 512 bytes, with memory to match.
    path = tmp_path / "bomb.nrrd"
    path.write_bytes(nrrd_bytes(zeros_compressed(encoding, inflated), sizes="8 8 8", encoding=encoding))
    assert path.stat().st_size < inflated // 500
    tracemalloc.start()
    try:
        message = refusal(path, info=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20, f"peak {peak} bytes while refusing"
    assert f"NRRD {encoding} data holds more than" in message
    assert "the header (sizes 8×8×8, type uchar) needs 512 bytes" in message
    assert "the data is too long" in message


def test_nrrd_gzip_of_several_members_is_read_whole(tmp_path):
    # gzip allows concatenated members (what `cat a.gz b.gz` or a parallel gzip
    # writes); pynrrd stopped after the first one and called the data truncated.
    a = np.arange(4 * 5 * 6, dtype="<u2").reshape(6, 5, 4)
    raw = a.tobytes()
    path = tmp_path / "members.nrrd"
    path.write_bytes(nrrd_bytes(gz(raw[:100]) + gz(raw[100:200]) + gz(raw[200:]), type="ushort",
                                endian="little", sizes="4 5 6", encoding="gzip"))
    np.testing.assert_array_equal(io.load(path).data, a)


@pytest.mark.parametrize("encoding", ["raw", "gzip", "bzip2", "ascii"])
def test_nrrd_line_and_byte_skips_in_a_detached_data_file(tmp_path, encoding):
    # Teem skips lines in the file and, for compressed data, bytes after inflating;
    # pynrrd 1.1.3 skipped compressed bytes twice (in the file too), so gzip and
    # bzip2 with a byte skip failed. raw and ascii read right before: they are here
    # as coverage for the streamed reader that replaced pynrrd's data reading.
    a = (np.arange(3 * 4 * 5).reshape(5, 4, 3) * 37 - 900).astype(">i2")
    text = " ".join(map(str, a.ravel())).encode() + b"\n"
    payload = {"raw": a.tobytes(), "gzip": gz(bytes(7) + a.tobytes()), "bzip2": bz2.compress(bytes(7) + a.tobytes()),
               "ascii": text}[encoding]
    skip = {"raw": 0, "ascii": 0}.get(encoding, 7)        # compressed: skipped after inflating
    (tmp_path / "d.dat").write_bytes(b"a comment line\nanother\n" + payload)
    path = tmp_path / "d.nhdr"
    path.write_bytes(nrrd_bytes(type="short", endian="big", sizes="3 4 5", encoding=encoding,
                                data_file="d.dat", line_skip=2, byte_skip=skip))
    if skip == 0:
        # pynrrd 1.1.3 skips compressed bytes twice (in the file and after inflating)
        np.testing.assert_array_equal(pynrrd.read(str(path), index_order="C")[0], a)
    v = io.load(path)
    np.testing.assert_array_equal(v.data, a)
    assert v.data.dtype.isnative
    # raw data found from the end of the file (byte skip -1), whatever precedes it
    if encoding == "raw":
        path.write_bytes(nrrd_bytes(b"\x00junk" + a.tobytes(), type="short", endian="big", sizes="3 4 5",
                                    byte_skip=-1))
        np.testing.assert_array_equal(io.load(path).data, a)
