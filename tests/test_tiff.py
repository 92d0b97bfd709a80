"""TIFF stacks and ImageJ hyperstacks (mitvol.io.tiff), against files tifffile writes itself.

The truths are independent of the reader: the arrays handed to ``tifffile.imwrite``,
tifffile's own reading of what mitvol writes, and, for placement, the marker voxel's
pixel from the pinhole projection of tests/test_volume_plugins.py.
"""

from __future__ import annotations

import math
import struct
import time
import tracemalloc
import warnings
import zlib

import numpy as np
import pytest

import tifffile  # noqa: E402  (the `tiff` extra; the test extra has it)

from mitvol import io  # noqa: E402
from mitvol.cli import main  # noqa: E402
from mitvol.io import tiff  # noqa: E402
from test_volume_plugins import DIMS, MARKER, RES, SPACING, marker_volume, project, render, scene_xml  # noqa: E402

DTYPES = ["uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64"]


def values(dtype, shape=(5, 7, 9)):
    """Distinct values that use the type's range (negative ones for signed types)."""
    a = np.arange(math.prod(shape), dtype=np.float64).reshape(shape)
    if np.issubdtype(np.dtype(dtype), np.integer):
        info = np.iinfo(dtype)
        a = a * 37 % (min(int(info.max), 60000) - max(int(info.min), -30000)) + max(int(info.min), -30000)
    else:
        a = a * 0.37 - 5.5
    return a.astype(dtype)


def one_line(message: str, *parts):
    assert "\n" not in message, message
    for p in parts:
        assert p in message, (p, message)


@pytest.mark.parametrize("dtype", DTYPES)
def test_plain_stack_written_by_tifffile(tmp_path, dtype):
    a = values(dtype)
    path = tmp_path / "stack.tif"
    # pixels per centimetre: x 0.25 mm, y 0.5 mm
    tifffile.imwrite(path, a, photometric="minisblack", resolution=(40.0, 20.0), resolutionunit="CENTIMETER")
    with pytest.warns(UserWarning, match=r"states no z spacing .*1 is used for z"):
        v = io.load(path)
    assert v.data.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(v.data, a)
    np.testing.assert_allclose(v.spacing, (0.25, 0.5, 1.0))
    assert v.origin is None and v.axes is None
    info = io.load_info(path, spacing=(0.25, 0.5, 3.0))     # the option overrides, without a warning
    assert info.spacing == (0.25, 0.5, 3.0) and info.spacing_from == "the spacing option"
    assert info.dims == (9, 7, 5) and info.dtype_name == dtype


def test_pages_appended_one_by_one_and_big_endian(tmp_path):
    # What a scanner or a loop of imwrite(append=True) leaves: pages and no metadata
    a = values("uint16")
    path = tmp_path / "pages.tiff"
    for page in a:
        tifffile.imwrite(path, page, append=True, byteorder=">", metadata=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        v = io.load(path, spacing=(1, 1, 2))
    np.testing.assert_array_equal(v.data, a)
    assert v.data.dtype.isnative and v.spacing == (1.0, 1.0, 2.0)


def test_imagej_hyperstack_channel_and_time(tmp_path):
    t, z, c, y, x = 2, 3, 4, 5, 6
    a = np.random.default_rng(1).integers(0, 65535, (t, z, c, y, x)).astype(np.uint16)
    path = tmp_path / "hyper.tif"
    tifffile.imwrite(path, a, imagej=True, resolution=(1 / 0.5, 1 / 0.25),
                     metadata={"axes": "TZCYX", "spacing": 2.0, "unit": "um"})
    for ti in range(t):
        for ci in range(c):
            v = io.load(path, channel=ci, time=ti)
            np.testing.assert_array_equal(v.data, a[ti, :, ci])
    info = io.load_info(path, channel=3, time=1)
    assert info.spacing == (0.5, 0.25, 2.0) and info.unit == "um"
    assert info.spacing_from.startswith("ImageJ metadata") and info.dims == (x, y, z)
    for options, parts in [({}, ("hyper.tif", "axes TZCYX", "4 channels on axis C", "channel=")),
                           ({"channel": 1}, ("axes TZCYX", "2 time points on axis T", "time=")),
                           ({"channel": 4, "time": 0}, ("channel = 4 is invalid", "expected 0 to 3")),
                           ({"channel": 0, "time": -1}, ("time = -1 is invalid",)),
                           ({"channel": 0.5, "time": 0}, ("channel = 0.5 is invalid",))]:
        with pytest.raises(ValueError) as e:
            io.load(path, **options)
        one_line(str(e.value), *parts)


def test_only_the_chosen_pages_are_decoded(tmp_path, monkeypatch):
    a = np.arange(2 * 3 * 4 * 5 * 6, dtype=np.uint8).reshape(2, 3, 4, 5, 6)
    path = tmp_path / "hyper.tif"
    tifffile.imwrite(path, a, imagej=True, metadata={"axes": "TZCYX", "spacing": 1.0})
    keys = []
    real = tifffile.TiffFile.asarray

    def counting(self, key=None, **kw):
        keys.extend(key)
        return real(self, key=key, **kw)

    monkeypatch.setattr(tifffile.TiffFile, "asarray", counting)
    v = io.load(path, channel=2, time=1)
    np.testing.assert_array_equal(v.data, a[1, :, 2])
    # ImageJ's page order is T, Z, C: page (t, z, c) = (t·3 + z)·4 + c
    assert keys == [(1 * 3 + k) * 4 + 2 for k in range(3)]


def test_rgb_samples_and_single_pages(tmp_path):
    rgb = np.random.default_rng(2).integers(0, 255, (3, 5, 6, 3)).astype(np.uint8)
    tifffile.imwrite(tmp_path / "rgb.tif", rgb, photometric="rgb", metadata={"spacing": 1.0})
    np.testing.assert_array_equal(io.load(tmp_path / "rgb.tif", channel=2).data, rgb[..., 2])
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "rgb.tif")
    one_line(str(e.value), "3 channels on axis S")
    page = values("float32", (5, 7))
    tifffile.imwrite(tmp_path / "page.tif", page)
    v = io.load(tmp_path / "page.tif")          # one slice: no z step to state, no warning
    assert v.dims == (7, 5, 1)
    np.testing.assert_array_equal(v.data[0], page)


def test_spacing_from_ome_xml_and_inch_resolution(tmp_path):
    a = values("uint16", (3, 4, 5))
    tifffile.imwrite(tmp_path / "a.ome.tif", a, ome=True,
                     metadata={"axes": "ZYX", "PhysicalSizeX": 0.5, "PhysicalSizeY": 0.25, "PhysicalSizeZ": 2.0})
    info = io.load_info(tmp_path / "a.ome.tif")
    np.testing.assert_allclose(info.spacing, (0.5e-3, 0.25e-3, 2e-3))      # µm → mm
    assert info.unit == "mm" and "OME" in info.spacing_from
    tifffile.imwrite(tmp_path / "dpi.tif", a, photometric="minisblack", resolution=(254.0, 127.0),
                     resolutionunit="INCH", metadata={"axes": "ZYX"})
    with pytest.warns(UserWarning, match="states no z spacing"):
        info = io.load_info(tmp_path / "dpi.tif")
    np.testing.assert_allclose(info.spacing, (0.1, 0.2, 1.0))
    assert info.unit == "mm" and info.spacing_from == "resolution tags (z: not stated, 1)"


@pytest.mark.parametrize("dtype", DTYPES)
def test_writer_is_read_by_tifffile_with_its_spacing(tmp_path, dtype):
    a = values(dtype)
    path = tmp_path / "out.tif"
    io.save(path, io.VolumeData(a, (0.5, 0.25, 3.0)))
    with tifffile.TiffFile(path) as t:
        np.testing.assert_array_equal(t.asarray(), a)
        page = t.pages[0]
        xres, yres = (page.tags[k].value for k in ("XResolution", "YResolution"))
        assert xres[0] / xres[1] == pytest.approx(2.0) and yres[0] / yres[1] == pytest.approx(4.0)
        if dtype in tiff.IMAGEJ_DTYPES:
            assert t.is_imagej and t.imagej_metadata["spacing"] == 3.0
        else:
            assert not t.is_imagej and t.shaped_metadata[0]["spacing"] == 3.0
    v = io.load(path)
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (0.5, 0.25, 3.0)


def test_broken_files_are_refused_in_one_line(tmp_path):
    a = values("uint16", (6, 40, 50))
    good = tmp_path / "good.tif"
    tifffile.imwrite(good, a, photometric="minisblack")
    data = good.read_bytes()
    zipped = tmp_path / "zipped.tif"
    tifffile.imwrite(zipped, a, photometric="minisblack", compression="zlib")
    zdata = zipped.read_bytes()
    cases = [
        (data[: len(data) // 2], "the file is truncated"),            # pages' chain cut
        (data[: len(data) - 100], "the file is truncated"),           # the last page's data cut
        (zdata[: len(zdata) - 300], "the file is truncated"),         # compressed data cut
        (data[:5], "not a readable TIFF file"),
        (b"", "not a readable TIFF file"),
        (b"II*\x00" + bytes(4), "TIFF file holds no image"),       # no first page
    ]
    for k, (content, verdict) in enumerate(cases):
        path = tmp_path / f"cut{k}.tif"
        path.write_bytes(content)
        for call in (io.load_info, io.load):
            with pytest.raises(ValueError) as e:
                call(path)
            one_line(str(e.value), f"cut{k}.tif", verdict)
    odd = tmp_path / "odd.tif"
    tifffile.imwrite(odd, np.zeros((2, 3, 4, 5), np.uint8), photometric="minisblack", metadata={"axes": "EZYX"})
    with pytest.raises(ValueError) as e:
        io.load(odd)
    one_line(str(e.value), "axes EZYX", "axis E is not one mitvol reads")


def test_marker_voxel_lands_where_the_camera_projects_it(tmp_path):
    """A hyperstack with the marker in channel 1 at time 1, and decoys in the other
    channel and time point; read through volumebox in a scene."""
    decoy = np.zeros_like(marker_volume())
    decoy[1, 1, 10] = 200
    stack = np.stack([np.stack([decoy, decoy], axis=1), np.stack([decoy, marker_volume()], axis=1)])
    path = tmp_path / "marker.tif"
    tifffile.imwrite(path, stack, imagej=True, resolution=(1 / SPACING[0], 1 / SPACING[1]),
                     metadata={"axes": "TZCYX", "spacing": SPACING[2], "unit": "mm"})
    shape = f"""<shape type="volumebox">
        <string name="filename" value="{path}"/>
        <integer name="channel" value="1"/><integer name="time" value="1"/>
        <float name="scale" value="{0.5 / 200}"/>
    </shape>"""
    img, _ = render(scene_xml(shape))
    w = 1.0 - img
    assert w.max() > 0.2
    rows, cols = np.mgrid[0:RES, 0:RES] + 0.5
    seen = np.array([np.sum(w * cols), np.sum(w * rows)]) / w.sum()
    extent = np.array(DIMS) * SPACING
    expected = np.array(project(-extent / 2 + (np.array(MARKER) + 0.5) * SPACING))
    assert np.linalg.norm(seen - expected) < 0.6, (seen, expected)
    for flip in np.eye(3, dtype=bool):          # a mirrored layout would put it elsewhere
        index = np.where(flip, np.array(DIMS) - 1 - np.array(MARKER), MARKER)
        assert np.linalg.norm(seen - np.array(project(-extent / 2 + (index + 0.5) * SPACING))) > 3.0


def test_convert_tiff_to_nrrd_and_back(tmp_path, capsys):
    a = values("int16")
    src = tmp_path / "in.tif"
    tifffile.imwrite(src, np.stack([a, -a], axis=1), imagej=True, resolution=(2.0, 4.0),
                     metadata={"axes": "ZCYX", "spacing": 3.0})
    assert main(["convert", str(src), str(tmp_path / "mid.nrrd"), "--channel", "1"]) == 0
    v = io.load(tmp_path / "mid.nrrd")
    np.testing.assert_array_equal(v.data, -a)
    assert v.spacing == (0.5, 0.25, 3.0)
    assert main(["convert", str(tmp_path / "mid.nrrd"), str(tmp_path / "back.tif")]) == 0
    np.testing.assert_array_equal(tifffile.imread(tmp_path / "back.tif"), -a)
    assert main(["convert", str(src), str(tmp_path / "x.npy")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "2 channels on axis C" in err, err


def test_a_header_claiming_a_trillion_voxels_is_refused_quickly(tmp_path):
    """A 150-byte TIFF whose one deflate page claims 10⁶ × 10⁶ pixels: refused before
    anything is allocated (tifffile would allocate the page, then fail to inflate it)."""
    payload = zlib.compress(bytes(16))
    side = 1_000_000
    tags = [(256, 4, side), (257, 4, side), (258, 3, 8), (259, 3, 8), (262, 3, 1), (273, 4, 0),
            (277, 3, 1), (278, 4, side), (279, 4, len(payload))]
    data_offset = 8 + 2 + 12 * len(tags) + 4
    ifd = struct.pack("<H", len(tags))
    for tag, kind, value in tags:
        value = data_offset if tag == 273 else value
        ifd += struct.pack("<HHI", tag, kind, 1) + (struct.pack("<HH", value, 0) if kind == 3 else struct.pack("<I", value))
    path = tmp_path / "huge.tif"
    path.write_bytes(b"II*\x00" + struct.pack("<I", 8) + ifd + struct.pack("<I", 0) + payload)
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # no spacing in the file: said, not tested here
            assert io.load_info(path).dims == (side, side, 1)
            with pytest.raises(ValueError) as e:
                io.load(path)
        elapsed = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    one_line(str(e.value), "huge.tif", "1×1000000×1000000 (z × y × x) uint8 voxels need 1000000000000 bytes",
             "more than this machine's memory")
    assert elapsed < 5.0 and peak < 32 << 20, (elapsed, peak)


@pytest.mark.parametrize("shape", [(13, 11, 1), (13, 1, 7), (1, 11, 7), (7, 1, 1), (1, 1, 5), (1, 1, 1)])
@pytest.mark.parametrize("dtype", [np.uint8, np.float64])         # an ImageJ hyperstack, a plain stack
def test_one_voxel_thin_volumes_round_trip_and_are_read_from_tifffile(tmp_path, shape, dtype):
    """A volume one row, one column or one slice thin, written by mitvol (tifffile took a
    trailing X of 1 for the samples axis and wrote an ImageJ stack as one page) and by
    tifffile itself (the reader gave a Y of 1 to the page count and lost it): voxel for
    voxel. A plain stack one column thin is still one page (tifffile's layout), read back
    right by its shaped description."""
    data = (np.arange(np.prod(shape)) % 200).astype(dtype).reshape(shape)
    ours = tmp_path / "ours.tif"
    io.save(ours, io.VolumeData(data, (0.5, 0.25, 2.0)))
    theirs = tmp_path / "theirs.tif"
    tifffile.imwrite(theirs, data, metadata={"axes": "ZYX"})
    if dtype == np.uint8:                                          # ImageJ: one page per z slice
        with tifffile.TiffFile(ours) as tif:
            assert len(tif.pages) == shape[0]
    for path in (ours, theirs):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")                        # tifffile's file states no z spacing
            got = io.load(path)
        assert got.data.shape == shape
        np.testing.assert_array_equal(got.data, data)
    np.testing.assert_allclose(io.load(ours).spacing, (0.5, 0.25, 2.0))
