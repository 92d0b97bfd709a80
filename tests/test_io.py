"""mitvol.io: round trips through every format and type, and refusal of bad files.

Round trips go both ways through an *independent* implementation of each format
(numpy's ``tofile``/``fromfile`` and ``save``/``load``, pynrrd, Mitsuba's own
``VolumeGrid``), so that a reader and a writer that agree on a wrong layout fail.
"""

from __future__ import annotations

import gzip
import os
import struct

import mitsuba as mi
import nrrd as pynrrd
import numpy as np
import pytest

from mitvol import io
from mitvol.io import raw

DTYPES = list(io.DTYPES)
DIMS = (7, 5, 3)                      # X, Y, Z: all different, so a transposition shows
SHAPE = DIMS[::-1]


def sample(dtype, shape=SHAPE, seed=0) -> np.ndarray:
    """Values that use the type's range: extremes, zero, and random values."""
    rng = np.random.default_rng(seed)
    dt = np.dtype(dtype)
    if dt.kind == "f":
        a = rng.normal(0.0, 1e3, shape).astype(dt)
        a.flat[:3] = [np.finfo(dt).max, np.finfo(dt).tiny, -0.0]
    else:
        info = np.iinfo(dt)
        a = rng.integers(info.min, info.max, shape, dtype=dt, endpoint=True)
        a.flat[:3] = [info.min, info.max, 0]
    return a


def float32_exact(dtype, shape=SHAPE) -> np.ndarray:
    """Values of ``dtype`` that float32 represents exactly (what a .vol can hold)."""
    dt = np.dtype(dtype)
    if dt == np.float64:
        return sample("float32", shape).astype(dt)
    a = sample(dtype, shape)
    if dt.itemsize > 2 and dt.kind in "iu":
        a = a % (1 << 24)
    return a


# ------------------------------------------------------------------ .raw

@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("order", ["little", "big"])
def test_raw_reads_numpy_tofile(tmp_path, dtype, order):
    a = sample(dtype)
    path = tmp_path / f"vol_{DIMS[0]}x{DIMS[1]}x{DIMS[2]}_{dtype}.raw"
    a.astype(np.dtype(dtype).newbyteorder("<" if order == "little" else ">")).tofile(path)
    v = io.load(path, byte_order=order)
    assert v.data.dtype == np.dtype(dtype) and v.data.dtype.isnative
    assert v.dims == DIMS and v.data.shape == SHAPE
    np.testing.assert_array_equal(v.data, a)
    # The voxel at file index (x, y, z) = (6, 1, 2) is data[z, y, x].
    assert v.data[2, 1, 6] == a.ravel()[6 + DIMS[0] * (1 + DIMS[1] * 2)]


@pytest.mark.parametrize("dtype", DTYPES)
def test_raw_writer_matches_numpy_bytes(tmp_path, dtype):
    a = sample(dtype)
    path = tmp_path / raw.scivis_name("out", DIMS, dtype)
    io.save(path, io.VolumeData(a), byte_order="big")
    assert path.name == f"out_7x5x3_{dtype}.raw"
    assert path.read_bytes() == a.astype(np.dtype(dtype).newbyteorder(">")).tobytes()
    np.testing.assert_array_equal(io.load(path, byte_order="big").data, a)


def test_raw_dims_and_dtype_from_caller_and_spacing(tmp_path):
    a = sample("int16")
    path = tmp_path / "scan.raw"
    a.tofile(path)
    v = io.load(path, dims=DIMS, dtype="int16", spacing=(0.5, 0.25, 2.0))
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (0.5, 0.25, 2.0)
    assert v.extent == (3.5, 1.25, 6.0)


def test_raw_offset_skips_a_header(tmp_path):
    a = sample("uint16")
    path = tmp_path / "scan.raw"
    path.write_bytes(b"H" * 11 + a.astype("<u2").tobytes())
    np.testing.assert_array_equal(io.load(path, dims=DIMS, dtype="uint16", offset=11).data, a)


def test_raw_channels_are_interleaved(tmp_path):
    a = sample("float32", SHAPE + (2,))
    path = tmp_path / "vec.raw"
    a.tofile(path)
    v = io.load(path, dims=DIMS, dtype="float32", channels=2)
    assert v.channels == 2 and v.data.shape == SHAPE + (2,)
    np.testing.assert_array_equal(v.data, a)


def test_raw_truncated_is_refused_with_both_sizes(tmp_path):
    path = tmp_path / "bonsai_8x8x8_uint16.raw"
    path.write_bytes(bytes(8 * 8 * 8 * 2 - 3))
    with pytest.raises(ValueError) as e:
        io.load(path)
    msg = str(e.value)
    assert str(path) in msg and "1021 bytes" in msg and "1024 bytes" in msg and "truncated" in msg


def test_raw_too_long_is_refused_with_both_sizes(tmp_path):
    path = tmp_path / "scan.raw"
    path.write_bytes(bytes(7 * 5 * 3 * 4 + 1))
    with pytest.raises(ValueError) as e:
        io.load(path, dims=DIMS, dtype="float32")
    msg = str(e.value)
    assert "421 bytes" in msg and "420 bytes" in msg and "too long" in msg and "7×5×3" in msg


def test_raw_name_that_lies_about_dims_is_refused(tmp_path):
    # The name promises 4³ uint8 = 64 bytes; the file holds a 5³ volume.
    path = tmp_path / "cube_4x4x4_uint8.raw"
    path.write_bytes(bytes(125))
    with pytest.raises(ValueError, match=r"125 bytes.*64 bytes.*too long"):
        io.load(path)


def test_raw_caller_contradicting_the_name_is_refused(tmp_path):
    path = tmp_path / "cube_4x4x4_uint8.raw"
    path.write_bytes(bytes(64))
    with pytest.raises(ValueError, match=r"dims = \(4, 4, 2\) contradicts the file name.*4x4x4"):
        io.load(path, dims=(4, 4, 2))
    with pytest.raises(ValueError, match="dtype = 'int8' contradicts the file name, which says 'uint8'"):
        io.load(path, dtype="int8")


def test_raw_unknown_dtype_is_refused(tmp_path):
    path = tmp_path / "scan.raw"
    path.write_bytes(bytes(64))
    with pytest.raises(ValueError, match=r"dtype = 'complex64' is not a supported voxel type: expected one of uint8"):
        io.load(path, dims=(2, 2, 2), dtype="complex64")
    named = tmp_path / "scan_2x2x2_int64.raw"
    named.write_bytes(bytes(64))
    with pytest.raises(ValueError, match="file name gives the voxel type 'int64', which is not supported"):
        io.load(named)


def test_raw_without_layout_says_what_is_missing(tmp_path):
    path = tmp_path / "scan.raw"
    path.write_bytes(bytes(8))
    with pytest.raises(ValueError, match="a .raw file has no header: give dims and dtype"):
        io.load(path)
    with pytest.raises(ValueError, match="give dtype,"):
        io.load(path, dims=(2, 2, 2))


@pytest.mark.parametrize("bad, match", [
    (dict(byte_order="middle"), "byte_order = 'middle' is invalid"),
    (dict(spacing=(1, 0, 1)), r"spacing = \(1, 0, 1\) is invalid"),
    (dict(spacing=(1, 1)), "expected three finite values"),
    (dict(dims=(2, 2, 2.5)), r"dims = \(2, 2, 2.5\) is invalid"),
    (dict(offset=-1), "offset = -1 is invalid"),
])
def test_raw_bad_options_are_refused(tmp_path, bad, match):
    path = tmp_path / "scan.raw"
    path.write_bytes(bytes(8))
    options = dict(dims=(2, 2, 2), dtype="uint8") | bad
    with pytest.raises(ValueError, match=match):
        io.load(path, **options)


# ------------------------------------------------------------------ .nrrd

@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_nrrd_reads_pynrrd_files(tmp_path, dtype, encoding):
    a = sample(dtype)
    path = tmp_path / "a.nrrd"
    header = {"encoding": encoding, "endian": "big", "spacings": [0.5, 1.0, 2.0]}
    pynrrd.write(str(path), a.astype(np.dtype(dtype).newbyteorder(">")), header, index_order="C")
    v = io.load(path)
    assert v.dims == DIMS and v.data.dtype == np.dtype(dtype) and v.data.dtype.isnative
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (0.5, 1.0, 2.0) and v.origin is None and v.axes is None


@pytest.mark.parametrize("dtype", DTYPES)
def test_nrrd_writer_is_read_by_pynrrd(tmp_path, dtype):
    a = sample(dtype)
    path = tmp_path / "b.nrrd"
    io.save(path, io.VolumeData(a, spacing=(0.25, 0.5, 3.0)))
    data, header = pynrrd.read(str(path), index_order="C")
    np.testing.assert_array_equal(data, a)
    np.testing.assert_array_equal(header["sizes"], DIMS)
    np.testing.assert_array_equal(header["spacings"], (0.25, 0.5, 3.0))
    v = io.load(path)
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (0.25, 0.5, 3.0)


def test_nrrd_space_directions_give_spacing_axes_and_origin(tmp_path):
    a = sample("int16")
    # x along -y with 0.5 mm, y along +x with 0.75 mm, z along +z with 2 mm (LPS-style flips).
    directions = np.array([[0.0, -0.5, 0.0], [0.75, 0.0, 0.0], [0.0, 0.0, 2.0]])
    header = {"space": "left-posterior-superior", "space directions": directions,
              "space origin": np.array([10.0, -20.0, 5.0])}
    path = tmp_path / "ct.nrrd"
    pynrrd.write(str(path), a, header, index_order="C")
    v = io.load(path)
    np.testing.assert_allclose(v.spacing, (0.5, 0.75, 2.0))
    # In mitvol's RAS world: LPS x and y negated.
    np.testing.assert_allclose(v.axes, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert v.origin == (-10.0, 20.0, 5.0)
    # The written file (in LPS, as ITK writes) keeps them: read back by pynrrd.
    out = tmp_path / "ct2.nrrd"
    io.save(out, v, encoding="raw")
    _, h = pynrrd.read(str(out))
    assert h["space"] == "left-posterior-superior"
    np.testing.assert_allclose(h["space directions"], directions)
    np.testing.assert_allclose(h["space origin"], [10.0, -20.0, 5.0])


def test_nrrd_detached_header(tmp_path):
    a = sample("uint16")
    path = tmp_path / "d.nhdr"
    pynrrd.write(str(path), a, {"encoding": "raw"}, index_order="C")
    assert (tmp_path / "d.raw").exists()
    np.testing.assert_array_equal(io.load(path).data, a)


def test_nrrd_channels_on_the_first_axis(tmp_path):
    a = sample("float32", SHAPE + (3,))
    path = tmp_path / "rgb.nrrd"
    pynrrd.write(str(path), a, {"kinds": ["RGB-color", "domain", "domain", "domain"]}, index_order="C")
    v = io.load(path)
    assert v.channels == 3 and v.dims == DIMS
    np.testing.assert_array_equal(v.data, a)
    io.save(tmp_path / "rgb2.nrrd", v)
    np.testing.assert_array_equal(io.load(tmp_path / "rgb2.nrrd").data, a)


def _nrrd_bytes(sizes, type_, encoding, payload, endian="little"):
    head = (f"NRRD0004\ntype: {type_}\ndimension: {len(sizes)}\nsizes: {' '.join(map(str, sizes))}\n"
            f"endian: {endian}\nencoding: {encoding}\n\n").encode()
    return head + payload


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
@pytest.mark.parametrize("found, verdict", [(4 * 4 * 3, "truncated"), (4 * 4 * 5, "too long")])
def test_nrrd_header_that_lies_about_sizes_is_refused(tmp_path, encoding, found, verdict):
    payload = np.arange(found, dtype="<u2").tobytes()
    if encoding == "gzip":
        payload = gzip.compress(payload)
    path = tmp_path / "lie.nrrd"
    path.write_bytes(_nrrd_bytes((4, 4, 4), "ushort", encoding, payload))
    with pytest.raises(ValueError) as e:
        io.load(path)
    msg = str(e.value)
    assert str(path) in msg and f"holds {found * 2} bytes" in msg and "needs 128 bytes" in msg
    assert verdict in msg and "sizes 4×4×4" in msg


def test_nrrd_unknown_type_is_refused(tmp_path):
    path = tmp_path / "long.nrrd"
    path.write_bytes(_nrrd_bytes((2, 2, 2), "int64", "raw", bytes(64)))
    with pytest.raises(ValueError, match=r"NRRD type 'int64' \(int64\) is not supported: expected uchar"):
        io.load(path)
    bad = tmp_path / "block.nrrd"
    bad.write_bytes(_nrrd_bytes((2, 2, 2), "quaternion", "raw", bytes(8)))
    with pytest.raises(ValueError, match=f"{bad}: NRRD type 'quaternion' is not supported: expected uchar"):
        io.load(bad)


def test_nrrd_of_wrong_dimension_is_refused(tmp_path):
    path = tmp_path / "img.nrrd"
    pynrrd.write(str(path), np.zeros((4, 5), np.uint8))
    with pytest.raises(ValueError, match="NRRD dimension is 2: expected 3"):
        io.load(path)


# ------------------------------------------------------------------ .vol

@pytest.mark.parametrize("dtype", DTYPES)
def test_vol_round_trip_through_mitsuba(tmp_path, dtype):
    a = float32_exact(dtype)
    path = tmp_path / "a.vol"
    io.save(path, io.VolumeData(a, spacing=(0.5, 1.0, 2.0)))
    # Mitsuba's own reader sees the same grid...
    grid = mi.VolumeGrid(str(path))
    assert list(grid.size()) == list(DIMS)
    np.testing.assert_array_equal(np.array(grid), a.astype(np.float32))
    # ...and mitvol reads values and spacing back (the box is centred).
    v = io.load(path)
    assert v.data.dtype == np.float32
    np.testing.assert_array_equal(v.data, a.astype(np.float32))
    assert v.spacing == (0.5, 1.0, 2.0)
    np.testing.assert_allclose(v.origin, -0.5 * np.array(v.extent) + 0.5 * np.array(v.spacing))


def test_vol_reads_mitsuba_written_file_as_unit_box(tmp_path):
    a = sample("float32", SHAPE + (2,))
    path = tmp_path / "m.vol"
    mi.VolumeGrid(a).write(str(path))
    v = io.load(path)
    np.testing.assert_array_equal(v.data, a)
    np.testing.assert_allclose(v.extent, (1.0, 1.0, 1.0))     # Mitsuba writes the box [0, 1]³


def test_vol_warns_when_float32_rounds(tmp_path):
    a = np.full(SHAPE, 0.1, np.float64)
    with pytest.warns(UserWarning, match=r"105 of 105 float64 voxels are not exactly representable"):
        io.save(tmp_path / "r.vol", io.VolumeData(a))


def test_vol_header_that_lies_is_refused(tmp_path):
    path = tmp_path / "lie.vol"
    head = b"VOL" + struct.pack("<Bi3ii6f", 3, 1, 4, 4, 4, 1, 0, 0, 0, 1, 1, 1)
    path.write_bytes(head + bytes(4 * 60))
    with pytest.raises(ValueError, match=r"holds 288 bytes, but the header \(4×4×4 float32 voxels "
                                         r"\+ 48 header bytes\) need 304 bytes: the file is truncated"):
        io.load(path)
    path.write_bytes(head + bytes(4 * 64 + 8))
    with pytest.raises(ValueError, match="too long"):
        io.load(path)
    path.write_bytes(b"VOL" + struct.pack("<Bi3ii6f", 3, 2, 1, 1, 1, 1, 0, 0, 0, 1, 1, 1) + bytes(2))
    with pytest.raises(ValueError, match=r"encoding is 2: expected 1 \(float32\)"):
        io.load(path)
    path.write_bytes(b"VOX" + bytes(60))
    with pytest.raises(ValueError, match="expected the bytes b'VOL' first, found b'VOX'"):
        io.load(path)
    path.write_bytes(b"VOL" + struct.pack("<Bi3ii6f", 3, 1, 1, 1, 1, 1, 0, 0, 0, 1, 0, 1) + bytes(4))
    with pytest.raises(ValueError, match="bounding box .* is empty"):
        io.load(path)


# ------------------------------------------------------------------ .npy

@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("fortran", [False, True])
def test_npy_round_trip(tmp_path, dtype, fortran):
    a = sample(dtype)
    path = tmp_path / "a.npy"
    np.save(path, np.asfortranarray(a) if fortran else a)
    v = io.load(path, spacing=(1, 2, 3))
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (1.0, 2.0, 3.0) and v.data.flags.c_contiguous
    out = tmp_path / "b.npy"
    io.save(out, v)
    np.testing.assert_array_equal(np.load(out), a)


def test_npy_header_that_lies_is_refused(tmp_path):
    path = tmp_path / "cut.npy"
    np.save(path, sample("float64"))
    data = path.read_bytes()
    path.write_bytes(data[:-8])
    with pytest.raises(ValueError, match=r"holds .* but the header \(shape \(3, 5, 7\), float64.*truncated"):
        io.load(path)
    path.write_bytes(data + bytes(3))
    with pytest.raises(ValueError, match="too long"):
        io.load(path)


def test_npy_unknown_dtype_and_shape_are_refused(tmp_path):
    np.save(tmp_path / "c.npy", np.zeros(SHAPE, np.complex64))
    with pytest.raises(ValueError, match="voxel type complex64 is not supported"):
        io.load(tmp_path / "c.npy")
    np.save(tmp_path / "flat.npy", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"array of shape \(4, 4\): expected \(Z, Y, X\)"):
        io.load(tmp_path / "flat.npy")


# ------------------------------------------------------------------ dispatch and atomicity

def test_load_refuses_unknown_extension_and_options(tmp_path):
    path = tmp_path / "x.xyz"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"extension '.xyz' is not a volume format mitvol knows"):
        io.load(path)
    np.save(tmp_path / "a.npy", sample("uint8"))
    with pytest.raises(TypeError, match=r"option\(s\) dims not understood by the .npy reader"):
        io.load(tmp_path / "a.npy", dims=(1, 2, 3))
    with pytest.raises(FileNotFoundError, match="no such file"):
        io.load(tmp_path / "missing.nrrd")
    # An explicit format overrides the extension.
    np.testing.assert_array_equal(io.load(tmp_path / "a.npy", format="npy").data, sample("uint8"))


@pytest.mark.parametrize("ext", [".raw", ".nrrd", ".vol", ".npy"])
def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, ext, monkeypatch):
    path = tmp_path / f"out{ext}"
    path.write_bytes(b"old contents")
    v = io.VolumeData(sample("uint8"))

    calls = {"n": 0}
    from mitvol.io import files

    def failing(f, array, progress=None):
        calls["n"] += 1
        raise OSError("disk full")

    def failing_nrrd(*args, **kwargs):
        calls["n"] += 1
        raise OSError("disk full")

    monkeypatch.setattr(files, "write_array", failing)
    for module in (io.raw, io.vol, io.npy):
        monkeypatch.setattr(module, "write_array", failing)
    monkeypatch.setattr(io.nrrd.pynrrd, "write", failing_nrrd)
    with pytest.raises(OSError, match="disk full"):
        io.save(path, v)
    assert calls["n"] == 1
    assert path.read_bytes() == b"old contents"
    assert os.listdir(tmp_path) == [path.name]


def test_volume_data_validates_itself():
    with pytest.raises(ValueError, match=r"must be a numpy array of shape \(Z, Y, X\)"):
        io.VolumeData(np.zeros((2, 2), np.uint8))
    with pytest.raises(ValueError, match="voxel type bool is not supported"):
        io.VolumeData(np.zeros((2, 2, 2), bool))
    with pytest.raises(ValueError, match="spacing = .* is invalid"):
        io.VolumeData(np.zeros((2, 2, 2), np.uint8), spacing=(1, -1, 1))
    v = io.VolumeData(np.zeros((3, 4, 5), np.uint8), spacing=(1, 2, 3))
    assert v.dims == (5, 4, 3) and v.extent == (5.0, 8.0, 9.0)
    assert v.describe() == "5x4x3 uint8, spacing 1×2×3"


def test_written_files_get_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        for ext in (".raw", ".nrrd", ".vol", ".npy"):
            path = tmp_path / f"p{ext}"
            io.save(path, io.VolumeData(sample("uint8")))
            assert path.stat().st_mode & 0o777 == 0o644, ext
    finally:
        os.umask(umask)


# ---------------------------------------------------------------------- progress of large reads


def test_large_reads_and_conversions_show_a_bar_on_a_terminal_only(tmp_path, monkeypatch):
    import io as io_text
    import sys

    from conftest import fake_terminal
    from mitvol.io import progress
    from mitvol.io.scene_dict import normalized

    data = (np.arange(23 * 17 * 11) % 251).astype(np.uint8).reshape(23, 17, 11)
    for name, write in (("v.npy", lambda p: np.save(p, data)),
                        ("v.nrrd", lambda p: pynrrd.write(str(p), data.transpose(2, 1, 0), {"encoding": "raw"}))):
        path = tmp_path / name
        write(path)
        # (threshold, a terminal?, bar for the read (1 B/voxel), for the float32 grid (4 B/voxel))
        for threshold, tty, read_bar, grid_bar in ((data.nbytes, True, True, True),
                                                   (data.nbytes + 1, True, False, True),
                                                   (4 * data.nbytes + 1, True, False, False),
                                                   (1, False, False, False)):
            monkeypatch.setattr(progress, "PROGRESS_BYTES", threshold)
            terminal = fake_terminal(monkeypatch)
            if not tty:
                monkeypatch.setattr(sys, "stderr", io_text.StringIO())     # a pipe or a log
            volume = io.load(path)
            np.testing.assert_array_equal(volume.data, data)          # the bar changes nothing read
            grid = normalized(volume.data, "dtype", str(path))
            text = terminal.text
            assert (f"reading {name}" in text) is read_bar, (name, threshold, tty, text)
            assert (f"float32 grid of {name}" in text) is grid_bar, (name, threshold, tty, text)
            np.testing.assert_array_equal(grid, (data / 255.0).astype(np.float32))


def test_a_caller_progress_gets_every_byte_and_no_bar(tmp_path, monkeypatch):
    from conftest import fake_terminal
    from mitvol.io import progress

    data = np.ones((5, 3, 2), np.float64)
    np.save(tmp_path / "v.npy", data)
    monkeypatch.setattr(progress, "PROGRESS_BYTES", 1)
    terminal = fake_terminal(monkeypatch)
    counted = []
    io.load(tmp_path / "v.npy", progress=counted.append)
    assert sum(counted) == data.nbytes and not terminal.text


@pytest.mark.parametrize("mode", ["none", "dtype", "minmax"])
def test_conversion_slab_by_slab_equals_the_whole_array_at_once(mode):
    from mitvol.io.scene_dict import _float32

    rng = np.random.default_rng(7)
    data = rng.integers(0, 65535, (13, 7, 5), dtype=np.uint16)
    lo, hi = float(data.min()), float(data.max())
    values = {"none": lambda v: v, "dtype": lambda v: v.astype(np.float64) / 65535,
              "minmax": lambda v: (v.astype(np.float64) - lo) / (hi - lo)}[mode]
    for slab in (1, 141, 300, 10_000):                # below one plane, one plane, two, all
        np.testing.assert_array_equal(_float32(data, values, "x", slab_bytes=slab), values(data).astype(np.float32))


# ---------------------------------------------------------------------- reading straight to float32


@pytest.mark.parametrize("dtype", ["u1", "i1", "<u2", ">u2", "<i2", ">i2", "<f2", ">f2", "<u4", ">i4", "<f4",
                                   ">f4", "<f8", "?"])
@pytest.mark.parametrize("chunk", [7, 64, 1 << 24])
def test_reading_to_float32_in_place_equals_astype(tmp_path, monkeypatch, dtype, chunk):
    # The file's bytes land at the end of the float32 buffer and are widened front to back
    # in slabs of chunk/4 items; a chunk of 7 bytes gives one-item slabs, 64 several whose
    # source and destination overlap near the end, 16 MiB one slab for all
    from mitvol.io import files

    monkeypatch.setattr(files, "CHUNK_BYTES", chunk)
    rng = np.random.default_rng(3)
    n, offset = 1009, 13                                    # prime, and a header before
    dt = np.dtype(dtype)
    if dt.kind == "f":
        values = (rng.normal(0, 100, n)).astype(dt)
    elif dt.kind == "b":
        values = rng.integers(0, 2, n).astype(dt)
    else:
        info = np.iinfo(dt)
        values = rng.integers(info.min, info.max, n, endpoint=True, dtype=dt.newbyteorder("=")).astype(dt)
    path = tmp_path / "v.bin"
    path.write_bytes(b"h" * offset + values.tobytes())
    got = files.read_array(str(path), offset, dt, n, float32=True)
    assert got.dtype == np.float32 and got.shape == (n,)
    np.testing.assert_array_equal(got, values.astype(np.float32))


def test_load_to_float32_for_readers_that_widen_in_place_and_those_that_do_not(tmp_path):
    data = (np.arange(5 * 7 * 11) * 37 % 65521).astype(np.uint16).reshape(5, 7, 11)
    np.save(tmp_path / "v.npy", data)
    data.tofile(tmp_path / "v_11x7x5_uint16.raw")
    pynrrd.write(str(tmp_path / "v.nrrd"), data.transpose(2, 1, 0), {"encoding": "gzip"})
    for name in ("v.npy", "v_11x7x5_uint16.raw", "v.nrrd"):
        volume = io.load(tmp_path / name, float32=True)
        assert volume.data.dtype == np.float32, name
        np.testing.assert_array_equal(volume.data, data.astype(np.float32))
        assert io.load(tmp_path / name).data.dtype == np.uint16     # unchanged by default


def test_a_grid_built_from_a_callers_float32_volume_does_not_share_its_memory():
    data = np.linspace(0, 1, 3 * 5 * 7, dtype=np.float32).reshape(3, 5, 7)
    volume = io.VolumeData(data.copy())
    grid = mi.load_dict(io.gridvolume_dict(volume))
    volume.data[...] = -1.0                                     # the caller's array, edited later
    np.testing.assert_array_equal(np.array(mi.traverse(grid)["data"])[..., 0], data)
