"""The DICOM series reader against series written by pydicom (tests/dicomtools.py).

Truths, each independent of mitvol's reader: the stored values and tags the test
writes; world positions computed in float64 from those tags by DICOM's own formula
(then LPS → RAS, x and y negated); pixels from a pinhole projection written here; JPEG
pixels as Pillow decodes the same bytes.
"""

from __future__ import annotations

import io as _io
import os
import shutil
import time
import tracemalloc

import mitsuba as mi
import numpy as np
import pydicom
import pytest
from pydicom import uid
from pydicom.encaps import encapsulate

from dicomtools import (AXIAL, CORONAL, SAGITTAL, decimal, ds_string, enhanced_ct, image_dataset,
                        oblique, save, world, write_series)
from mitvol import io
from mitvol.cli import main
from mitvol.volumes.procedural import ct_like
from test_volume_plugins import RES, project

ORIENTATIONS = {"axial": AXIAL, "coronal": CORONAL, "sagittal": SAGITTAL, "oblique": oblique()}
PIXEL_SPACING = (0.8, 0.6)                 # DICOM order: between rows (y), between columns (x)


@pytest.fixture(scope="module")
def tree():
    """Stored values of a CT-like scan (the procedural potted tree), 10 slices of 14×18:
    HU = stored − 1024 from −1000 (air) up, 12 bits stored."""
    v = ct_like(24)[:10, 3:17, 2:20]
    return (np.round(v * 2000.0) + 24).astype(np.uint16)


def placed(v):
    return io.box_to_world(v.dims, v.spacing, "file", v.origin, v.axes)


def check_placement(v, positions, orientation, pixel_spacing=PIXEL_SPACING, order=None):
    """Every corner voxel (and one inside) where DICOM's formula puts it, in float64.
    ``order[k]``: which written slice the volume's slice k must be."""
    box = placed(v)
    X, Y, Z = v.dims
    order = range(Z) if order is None else order
    for i, j, k in [(0, 0, 0), (X - 1, 0, 0), (0, Y - 1, 0), (0, 0, Z - 1), (X - 1, Y - 1, Z - 1), (3, 5, Z // 2)]:
        expected = world(positions[order[k]], orientation, pixel_spacing, i, j)
        np.testing.assert_allclose(io.voxel_center(box, v.dims, (i, j, k)), expected, rtol=0, atol=1e-9)


# ----------------------------------------------------------------- orientations


@pytest.mark.parametrize("name", list(ORIENTATIONS))
@pytest.mark.parametrize("descending", [False, True])
def test_series_in_every_orientation_is_placed_and_valued_by_its_tags(tmp_path, tree, name, descending):
    orientation = ORIENTATIONS[name]
    normal = np.cross(*orientation)
    step = -1.25 * normal if descending else 1.25 * normal    # written from the far end: the order is the reader's
    positions, paths = write_series(tmp_path / "s", tree, orientation=orientation, step=step)
    # Neither the file names nor InstanceNumber follow the positions.
    numbers = [int(pydicom.dcmread(p, stop_before_pixels=True).InstanceNumber) for p in paths]
    assert sorted(paths) != paths and sorted(numbers) != numbers and sorted(numbers, reverse=True) != numbers
    v = io.load(tmp_path / "s", format="dicom")
    order = list(range(len(tree)))[::-1] if descending else list(range(len(tree)))
    assert v.data.dtype == np.int16 and v.dims == (18, 14, 10)
    np.testing.assert_array_equal(v.data, tree[order].astype(np.int32) - 1024)   # HU, exact
    # Spacing: PixelSpacing's (row, column) as (sy, sx); z from the positions, not SliceThickness (9).
    np.testing.assert_allclose(v.spacing, (0.6, 0.8, 1.25), rtol=1e-12)   # to the 16-character strings'
    # rounding
    check_placement(v, positions, orientation, order=order)
    info = io.load_info(tmp_path / "s")
    assert (info.dims, info.spacing, info.origin, info.dtype_name) == (v.dims, v.spacing, v.origin, "int16")
    np.testing.assert_array_equal(info.axes, v.axes)


# -------------------------------------------------------------- marker renders

MARKER = (2, 7, 5)                          # (column i, row j, slice k) near a corner
MARKER_DIMS = (12, 10, 8)                   # X, Y, Z


def marker_stored(index=MARKER, dims=MARKER_DIMS):
    a = np.zeros(dims[::-1], np.uint16)
    a[index[2], index[1], index[0]] = 200
    return a


def render_marker(path, centre, options=""):
    eye = centre + np.array([30.0, -22.0, 18.0])
    xml = f"""<scene version="3.0.0">
        <integrator type="raymarch"><boolean name="jitter" value="false"/></integrator>
        <sensor type="perspective">
            <float name="fov" value="40"/>
            <transform name="to_world"><lookat origin="{eye[0]}, {eye[1]}, {eye[2]}"
                target="{centre[0]}, {centre[1]}, {centre[2]}" up="0, 0, 1"/></transform>
            <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
            <film type="hdrfilm"><integer name="width" value="{RES}"/><integer name="height" value="{RES}"/>
                <rfilter type="box"/></film>
        </sensor>
        <shape type="volumebox">
            <string name="filename" value="{path}"/><string name="format" value="dicom"/>
            <string name="anchor" value="file"/><float name="scale" value="{0.5 / 200}"/>{options}
        </shape>
        <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
    </scene>"""
    img = np.array(mi.render(mi.load_string(xml), seed=0))[..., 0]
    w = 1.0 - img
    assert w.max() > 0.1 and w.min() > -1e-6
    rows, cols = np.mgrid[0:RES, 0:RES] + 0.5
    return np.array([np.sum(w * cols), np.sum(w * rows)]) / w.sum(), eye


def marker_case(tmp_path, name):
    """``(path, plugin options, marker's world position, the box's centre, a mirrored
    marker position)`` for one case, all from the tags written."""
    stored = marker_stored()
    spacing = (1.5, 1.0)                    # rows 1.5 apart, columns 1.0: x 1.0, y 1.5
    X, Y, Z = MARKER_DIMS
    i, j, k = MARKER
    options = ""
    if name == "enhanced":
        orientation = oblique(0.6, 0.3, -0.2)
        normal = np.cross(*orientation)
        positions = [np.array([10.0, -20.0, 30.0]) + 2.0 * s * normal for s in range(Z)]
        order = [3, 0, 7, 5, 1, 6, 2, 4]
        ds = enhanced_ct(stored, positions, orientation, spacing, slope=1, intercept=0, order=order)
        path = tmp_path / "enhanced.dcm"
        save(ds, path)
        positions = [np.array([float(ds_string(c)) for c in p]) for p in positions]
    else:
        if name == "tilt":
            # A gantry tilted by 20° about x: the slice plane tilts, the table steps along z;
            # the positions move 0.5 column widths along the row each slice as well.
            a = np.radians(20.0)
            orientation = ((1.0, 0.0, 0.0), (0.0, np.cos(a), -np.sin(a)))
            step = np.array([0.5, 0.0, 2.0])
            options = '<boolean name="resample" value="true"/>'
        else:
            orientation = ORIENTATIONS[name]
            step = 2.0 * np.cross(*orientation)
        positions, _ = write_series(tmp_path / name, stored, orientation=orientation, step=step,
                                    pixel_spacing=spacing, origin=(10.0, -20.0, 30.0), intercept=0)
        path = tmp_path / name
    marker = world(positions[k], orientation, spacing, i, j)
    corners = [world(positions[kk], orientation, spacing, ii, jj)
               for ii in (0, X - 1) for jj in (0, Y - 1) for kk in (0, Z - 1)]
    mirrored = [world(positions[k], orientation, spacing, X - 1 - i, j),
                world(positions[k], orientation, spacing, i, Y - 1 - j),
                world(positions[Z - 1 - k], orientation, spacing, i, j)]
    return path, options, marker, np.mean(corners, axis=0), mirrored


@pytest.mark.parametrize("name", ["axial", "coronal", "sagittal", "oblique", "tilt", "enhanced"])
def test_marker_voxel_renders_where_its_tags_project_it(tmp_path, name):
    path, options, marker, centre, mirrored = marker_case(tmp_path, name)
    seen, eye = render_marker(path, centre, options)
    expected = project(marker, eye, centre)
    assert np.linalg.norm(seen - expected) < 0.6, (seen, expected)
    for m in mirrored:                      # a flipped axis would put it elsewhere
        assert np.linalg.norm(seen - project(m, eye, centre)) > 3.0


# -------------------------------------------------------------------- rescale


def test_hounsfield_units_int16_when_exact_else_float32(tmp_path, tree):
    # Integer slope and intercept, results in int16: int16, exact.
    write_series(tmp_path / "a", tree, slope=2, intercept=-2048)
    v = io.load(tmp_path / "a")
    assert v.data.dtype == np.int16
    np.testing.assert_array_equal(v.data, tree.astype(np.int64) * 2 - 2048)
    # A fractional slope: float32, the float64 rescale rounded once.
    write_series(tmp_path / "b", tree, slope=0.5, intercept=-1000.25)
    v = io.load(tmp_path / "b")
    assert v.data.dtype == np.float32
    np.testing.assert_array_equal(v.data, (tree * 0.5 - 1000.25).astype(np.float32))
    # Integers beyond int16 (16 bits stored, no rescale): float32, still exact.
    big = tree.astype(np.uint32) * 40 + 1000
    assert big.max() > 32767
    write_series(tmp_path / "c", big.astype(np.uint16), bits_stored=16, slope=1, intercept=0)
    v = io.load(tmp_path / "c")
    assert v.data.dtype == np.float32
    np.testing.assert_array_equal(v.data, big.astype(np.float32))
    # The headers alone cannot tell: read_info says int16 for every integer rescale.
    assert io.load_info(tmp_path / "c").dtype_name == "int16"
    assert io.load_info(tmp_path / "b").dtype_name == "float32"
    # 16 bits stored, unsigned, intercept -1024: BitsStored allows 64511, the values fit.
    write_series(tmp_path / "d", tree, bits_stored=16)
    assert io.load(tmp_path / "d").data.dtype == np.int16
    assert io.load_info(tmp_path / "d").dtype_name == "int16"
    # Signed 16-bit, 12 stored, with junk above the high bit (old overlays): sign-extended.
    signed = tree.astype(np.int16) - 2048
    junk = (signed.view(np.uint16) & 0x0FFF) | 0x5000
    write_series(tmp_path / "e", junk.view(np.int16), signed=True, bits_stored=12, slope=1, intercept=0)
    np.testing.assert_array_equal(io.load(tmp_path / "e").data, signed)


def test_rescale_per_slice(tmp_path, tree):
    folder = tmp_path / "s"
    positions, paths = write_series(folder, tree)
    slopes = [1.0 + 0.25 * (k % 3) for k in range(len(tree))]
    for k, p in enumerate(paths):
        ds = pydicom.dcmread(p)
        ds.RescaleSlope = ds_string(slopes[k])
        ds.save_as(p)
    v = io.load(folder)
    expected = np.stack([tree[k] * slopes[k] - 1024.0 for k in range(len(tree))]).astype(np.float32)
    np.testing.assert_array_equal(v.data, expected)


# ---------------------------------------------------------------- irregularity


def one_line(error) -> str:
    text = str(error.value)
    assert "\n" not in text, text
    return text


def test_gap_refused_with_its_positions_then_resampled(tmp_path, tree):
    positions, paths = write_series(tmp_path / "s", tree, origin=(0.0, 0.0, 100.0))
    os.remove(paths[4])                     # slice at z = 105 missing: 103.75 and 106.25 neighbour it
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "s")
    text = one_line(e)
    assert "gap in the series" in text and "at 103.75 mm" in text and "at 106.25 mm" in text
    assert "2.5 mm apart" in text and "expected spacing (the median step) is 1.25 mm" in text
    assert "1 slice(s) missing" in text and "resample=True" in text
    with pytest.raises(ValueError, match="gap in the series"):
        io.load_info(tmp_path / "s")
    v = io.load(tmp_path / "s", resample=True)
    assert v.data.dtype == np.float32 and v.dims == (18, 14, 10)
    assert v.spacing[2] == pytest.approx(1.25, rel=1e-12)
    hu = tree.astype(np.float32) - 1024
    kept = [k for k in range(10) if k != 4]
    np.testing.assert_array_equal(v.data[kept], hu[kept])
    np.testing.assert_allclose(v.data[4], (hu[3] + hu[5]) / 2, rtol=0, atol=1e-3)   # linear along the normal
    check_placement(v, positions, AXIAL)
    assert io.load_info(tmp_path / "s", resample=True).dims == v.dims


def test_irregular_spacing_refused_then_resampled(tmp_path, tree):
    z = np.array([0.0, 1.0, 2.0, 3.0, 4.5, 6.0, 7.0, 8.0, 9.0, 10.0])
    positions = [np.array([5.0, 5.0, zk]) for zk in z]
    write_series(tmp_path / "s", tree, positions=positions)
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "s")
    text = one_line(e)
    assert "at 3 mm" in text and "at 4.5 mm" in text and "1.5 mm apart" in text and "is 1 mm" in text
    assert "irregular spacing" in text
    v = io.load(tmp_path / "s", resample=True)
    assert v.dims[2] == 11 and v.spacing[2] == pytest.approx(1.0)
    hu = tree.astype(np.float64) - 1024
    np.testing.assert_allclose(v.data[4], hu[3] + (hu[4] - hu[3]) / 1.5, atol=1e-3)     # 4 mm: 2/3 of the way
    np.testing.assert_array_equal(v.data[6], hu[5].astype(np.float32))


def test_gantry_tilt_refused_by_name_then_resampled(tmp_path, tree):
    a = np.radians(15.0)
    orientation = ((1.0, 0.0, 0.0), (0.0, np.cos(a), -np.sin(a)))
    step = np.array([0.0, 0.0, 1.25])       # the table moves along z, the slices are tilted
    positions, _ = write_series(tmp_path / "s", tree, orientation=orientation, step=step)
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "s")
    text = one_line(e)
    assert "gantry tilt" in text and "a tilt of 15°" in text and "resample=True" in text
    # Exactly one row per slice in-plane: the resampled slices are the acquired ones, moved.
    col = np.array(orientation[1])
    normal = np.cross(*orientation)
    step = 1.1 * normal + 0.8 * col         # one row (0.8 mm) down the column per slice
    positions, _ = write_series(tmp_path / "t", tree, orientation=orientation, step=step)
    with pytest.raises(ValueError, match="gantry tilt"):
        io.load_info(tmp_path / "t")
    v = io.load(tmp_path / "t", resample=True)
    assert v.dims == (18, 14 + 9, 10) and v.spacing == pytest.approx((0.6, 0.8, 1.1))
    hu = tree.astype(np.float32) - 1024
    for k in range(10):
        np.testing.assert_array_equal(v.data[k, k:k + 14], hu[k])
        assert np.all(v.data[k, :k] == hu.min()) and np.all(v.data[k, k + 14:] == hu.min())
    # Voxel (i, j + k, k) of the grid is pixel (i, j) of slice k, where its tags put it.
    box = placed(v)
    for i, j, k in [(0, 0, 0), (17, 13, 9), (4, 6, 5)]:
        np.testing.assert_allclose(io.voxel_center(box, v.dims, (i, j + k, k)),
                                   world(positions[k], orientation, PIXEL_SPACING, i, j), atol=1e-9)


# --------------------------------------------------------------------- series


def test_two_series_in_one_folder_are_named_then_chosen(tmp_path, tree):
    folder = tmp_path / "s"
    write_series(folder, tree, description="CT tree", number=2, series="1.2.826.0.1.3680043.8.498.1")
    os.makedirs(folder / "bone")            # another series, in a sub-folder and beside
    write_series(folder / "bone", tree[:7], description="CT bone", number=5, series="1.2.826.0.1.3680043.8.498.2",
                 seed=1)
    with pytest.raises(ValueError) as e:
        io.load(folder)
    text = one_line(e)
    assert "holds 2 image series" in text
    assert "1.2.826.0.1.3680043.8.498.1 'CT tree' (series 2), 10 slice(s)" in text
    assert "1.2.826.0.1.3680043.8.498.2 'CT bone' (series 5), 7 slice(s)" in text
    assert io.load(folder, series="1.2.826.0.1.3680043.8.498.2").dims == (18, 14, 7)
    assert io.load(folder, series="2").dims == (18, 14, 10)
    assert io.load(folder, series=5).dims == (18, 14, 7)
    with pytest.raises(ValueError) as e:
        io.load(folder, series="9")
    assert one_line(e).startswith("series = '9' is invalid for ") and "'CT bone'" in str(e.value)


def test_a_single_slice_takes_its_depth_from_the_thickness_tags(tmp_path, tree):
    positions, paths = write_series(tmp_path / "s", tree[:1], thickness=3.5)
    v = io.load(paths[0])
    assert v.dims == (18, 14, 1) and v.spacing == pytest.approx((0.6, 0.8, 3.5))
    check_placement(v, positions, AXIAL)
    edit(paths[0], lambda ds: setattr(ds, "SpacingBetweenSlices", "2.25"))   # preferred to SliceThickness
    assert io.load(tmp_path / "s").spacing[2] == pytest.approx(2.25)


@pytest.mark.parametrize("shape", [(3, 7, 13), (5, 1, 7), (5, 11, 1), (2, 1, 1)])
def test_prime_and_length_one_sizes_read_in_place(tmp_path, shape):
    """Odd sizes and a single row or column (files shuffled by write_series): every voxel
    where it was stored, and placed by the tags."""
    stored = np.arange(np.prod(shape), dtype=np.uint16).reshape(shape)
    positions, _ = write_series(tmp_path / "s", stored, intercept=0)
    v = io.load(tmp_path / "s")
    assert v.dims == shape[::-1]
    np.testing.assert_array_equal(v.data, stored)
    check_placement(v, positions, AXIAL)


def test_list_of_files_and_dicomdir(tmp_path, tree):
    from pydicom.fileset import FileSet
    positions, paths = write_series(tmp_path / "s", tree)
    v = io.load(paths[::-1])                # a list: the same volume
    np.testing.assert_array_equal(v.data, tree.astype(np.int16) - 1024)
    fs = FileSet()
    for p in paths:
        ds = pydicom.dcmread(p)
        ds.StudyDate, ds.StudyTime, ds.StudyID, ds.AccessionNumber = "20260101", "120000", "1", ""
        ds.ReferringPhysicianName = ""
        fs.add(ds)
    fs.write(tmp_path / "cd")
    assert (tmp_path / "cd" / "DICOMDIR").is_file()
    w = io.load(tmp_path / "cd" / "DICOMDIR")
    np.testing.assert_array_equal(w.data, v.data)
    check_placement(w, positions, AXIAL)
    assert io.load(tmp_path / "cd").dims == v.dims    # the folder, DICOMDIR passed over


# ----------------------------------------------------------------- syntaxes


@pytest.mark.parametrize("syntax", [uid.RLELossless, uid.DeflatedExplicitVRLittleEndian,
                                    uid.ImplicitVRLittleEndian, uid.ExplicitVRBigEndian])
def test_lossless_syntaxes_read_exactly(tmp_path, tree, syntax):
    positions, paths = write_series(tmp_path / "s", tree, syntax=syntax, orientation=CORONAL)
    assert pydicom.dcmread(paths[0], stop_before_pixels=True).file_meta.TransferSyntaxUID == syntax
    v = io.load(tmp_path / "s")
    np.testing.assert_array_equal(v.data, tree.astype(np.int16) - 1024)
    check_placement(v, positions, CORONAL)


def test_jpeg_baseline_through_the_extra_matches_pillow(tmp_path, tree):
    from PIL import Image
    planes = (tree // 16).astype(np.uint8)           # 8 bits for baseline JPEG
    study, series = uid.generate_uid(), uid.generate_uid()
    expected = []
    for k, plane in enumerate(planes):
        buf = _io.BytesIO()
        Image.fromarray(plane).save(buf, "JPEG", quality=95)
        expected.append(np.array(Image.open(_io.BytesIO(buf.getvalue()))))
        ds = image_dataset(plane, series=series, study=study, position=(0, 0, 2.0 * k), orientation=AXIAL,
                           bits=8, bits_stored=8, slope=1, intercept=0)
        ds.PixelData = encapsulate([buf.getvalue()])
        ds["PixelData"].VR = "OB"
        ds.file_meta.TransferSyntaxUID = uid.JPEGBaseline8Bit
        ds.save_as(tmp_path / f"j{k}.dcm", enforce_file_format=True)
    v = io.load(tmp_path, format="dicom")
    assert v.data.dtype == np.int16 and v.spacing[2] == pytest.approx(2.0)
    # pydicom decodes with pylibjpeg's libjpeg, Pillow with libjpeg-turbo: IDCTs may differ by a level.
    assert np.abs(v.data - np.array(expected, np.int16)).max() <= 1


def test_enhanced_multiframe(tmp_path, tree):
    orientation = SAGITTAL
    normal = np.cross(*orientation)
    positions = [np.array([30.0, -5.0, 12.0]) + 1.5 * k * normal for k in range(10)]
    order = [4, 9, 0, 2, 7, 1, 8, 3, 6, 5]           # frames stored out of position order
    ds = enhanced_ct(tree, positions, orientation, PIXEL_SPACING, slope=1, intercept=-1024, order=order)
    save(ds, tmp_path / "mf.dcm")
    v = io.load(tmp_path / "mf.dcm")
    np.testing.assert_array_equal(v.data, tree.astype(np.int16) - 1024)
    assert v.spacing == pytest.approx((0.6, 0.8, 1.5))
    check_placement(v, [np.array([float(ds_string(c)) for c in p]) for p in positions], orientation)
    assert io.load_info(tmp_path / "mf.dcm").dims == (18, 14, 10)
    # A frame without its position, and fewer per-frame items than frames: refused by name.
    edit(tmp_path / "mf.dcm", lambda ds: delattr(ds.PerFrameFunctionalGroupsSequence[3], "PlanePositionSequence"))
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "mf.dcm")
    assert "mf.dcm frame 4: DICOM tag PlanePositionSequence > ImagePositionPatient is missing" in one_line(e)
    edit(tmp_path / "mf.dcm", lambda ds: ds.PerFrameFunctionalGroupsSequence.pop(3))
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "mf.dcm")
    assert "PerFrameFunctionalGroupsSequence holds 9 item(s), but NumberOfFrames = 10" in one_line(e)


# ------------------------------------------------------------------ refusals


def small(tmp_path, n=3, **kw):
    stored = np.arange(n * 4 * 5, dtype=np.uint16).reshape(n, 4, 5)
    return write_series(tmp_path / "s", stored, **kw)[1]


def edit(path, change):
    ds = pydicom.dcmread(path)
    change(ds)
    ds.save_as(path)


def _delete(keyword):
    return lambda ds: delattr(ds, keyword)


def _set(keyword, value):
    return lambda ds: setattr(ds, keyword, value)


def _encapsulated(syntax):
    def change(ds):
        ds.PixelData = encapsulate([b"\xff\x4f\xff\x51" + bytes(60)])
        ds["PixelData"].VR = "OB"
        ds.file_meta.TransferSyntaxUID = syntax
    return change


@pytest.mark.parametrize("change, piece", [
    (_delete("ImagePositionPatient"), "DICOM tag ImagePositionPatient (0020,0032) is missing: expected the position"),
    (_delete("ImageOrientationPatient"), "DICOM tag ImageOrientationPatient (0020,0037) is missing"),
    (_delete("PixelSpacing"), "DICOM tag PixelSpacing (0028,0030) is missing"),
    (_delete("Rows"), "DICOM tag Rows (0028,0010) is missing"),
    (_delete("BitsStored"), "DICOM tag BitsStored (0028,0101) is missing"),
    (_delete("PixelData"), "DICOM tag PixelData (7FE0,0010) is missing"),
    (_delete("SeriesInstanceUID"), "DICOM tag SeriesInstanceUID (0020,000E) is missing"),
    (_set("ImageOrientationPatient", decimal([1, 0, 0, 0.3, 1, 0])),
     "ImageOrientationPatient is 1\\0\\0\\0.3\\1\\0: expected two orthogonal unit vectors"),
    (_set("ImagePositionPatient", ["1", "2"]), "ImagePositionPatient is 1\\2: expected three numbers"),
    (_set("PixelSpacing", ["0", "1"]), "PixelSpacing is 0\\1: expected two spacings > 0"),
    (_set("SamplesPerPixel", 3), "SamplesPerPixel is 3: expected 1 (a greyscale image"),
    (_set("BitsAllocated", 12), "BitsAllocated is 12: expected 8, 16 or 32"),
    (_set("PhotometricInterpretation", "PALETTE COLOR"), "PhotometricInterpretation is 'PALETTE COLOR': "
     "expected MONOCHROME2 or MONOCHROME1"),
    (_set("RescaleSlope", "0"), "RescaleSlope is '0': expected a number other than 0"),
    (_set("Rows", 8), "PixelData holds 40 bytes, but NumberOfFrames = 1 of 5x8 pixels of 16 bits need 80 bytes"),
    (_set("ImageOrientationPatient", decimal([0, 1, 0, 0, 0, -1])),
     "expected one orientation per series (is a localizer image in it?)"),
    (_set("ImagePositionPatient", decimal([-40.0, 25.0, 110.0])), "both at 110 mm along the slice normal"),
    (_encapsulated(uid.HTJ2KLossless),
     "transfer syntax 'High-Throughput JPEG 2000 Image Compression (Lossless Only)' (1.2.840.10008.1.2.4.201) "
     "needs a decoder that is not installed: expected one of pydicom's plugins for it (pylibjpeg"),
    (_encapsulated(uid.MPEG2MPML), "transfer syntax 'MPEG2 Main Profile / Main Level' (1.2.840.10008.1.2.4.100) "
     "has no pixel data decoder in pydicom"),
])
def test_broken_slice_is_refused_by_name_in_one_line(tmp_path, change, piece):
    paths = small(tmp_path)
    edit(paths[-1], change)                 # the last slice: one position from the first
    for call in (io.load, io.load_info):
        with pytest.raises(ValueError) as e:
            call(tmp_path / "s")
        assert piece in one_line(e), str(e.value)


def test_header_claiming_1e5_frames_is_refused_quickly_without_allocating(tmp_path):
    stored = np.zeros((2, 512, 512), np.uint16)
    positions = [np.array([0.0, 0.0, float(k)]) for k in range(2)]
    ds = enhanced_ct(stored, positions, AXIAL, (1, 1), slope=1, intercept=0, frames=100_000)
    save(ds, tmp_path / "bomb.dcm")
    rle = enhanced_ct(stored, positions, AXIAL, (1, 1), slope=1, intercept=0)
    save(rle, tmp_path / "bomb_rle.dcm", uid.RLELossless)
    edit(tmp_path / "bomb_rle.dcm", _set("NumberOfFrames", 100_000))
    for name, piece in [("bomb.dcm", "PixelData holds 1048576 bytes (1.0 MiB), but NumberOfFrames = 100000 of "
                         "512x512 pixels of 16 bits need 52428800000 bytes (48.8 GiB)"),
                        ("bomb_rle.dcm", "encapsulated PixelData holds 2 fragment(s), but NumberOfFrames = 100000")]:
        for call in (io.load, io.load_info):
            tracemalloc.start()
            t0 = time.perf_counter()
            with pytest.raises(ValueError) as e:
                call(tmp_path / name)
            elapsed = time.perf_counter() - t0
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            assert piece in one_line(e), str(e.value)
            assert elapsed < 2.0 and peak < 32 << 20, (elapsed, peak)


def test_deflated_file_inflates_only_to_its_limit(tmp_path, monkeypatch):
    # 64 KiB of zeros deflate to a few hundred bytes; the limit stops the inflation there.
    stored = np.zeros((1, 128, 256), np.uint16)
    write_series(tmp_path / "s", stored, syntax=uid.DeflatedExplicitVRLittleEndian)
    from mitvol.io import dicom
    monkeypatch.setattr(dicom, "DEFLATE_LIMIT", 32 << 10)
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "s")
    assert "deflated dataset inflates to more than 32768 bytes (32.0 KiB)" in one_line(e)
    monkeypatch.setattr(dicom, "DEFLATE_LIMIT", 1 << 20)
    assert io.load(tmp_path / "s").dims == (256, 128, 1)


def test_refusals_of_the_source(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "README").write_text("not DICOM")
    cases = [
        (tmp_path / "empty", "the folder is empty: expected the files of a DICOM series"),
        (tmp_path / "text", "holds no DICOM image (1 file(s) looked at, 1 not DICOM)"),
        (tmp_path / "text" / "README", "not a DICOM file: expected the 'DICM' marker at byte 128"),
        (tmp_path / "nowhere", "no such file or folder"),
    ]
    for path, piece in cases:
        with pytest.raises((ValueError, FileNotFoundError)) as e:
            io.load(path, format="dicom")
        assert piece in one_line(e), str(e.value)
    paths = small(tmp_path)
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "s", resample="yes")
    assert one_line(e) == "resample = 'yes' is invalid: expected True or False"
    with pytest.raises(ValueError) as e:
        io.save(tmp_path / "out.dcm", io.load(paths))
    assert "mitvol does not write DICOM" in one_line(e)
    # ... and names every extension mitvol does write, no more
    listed = one_line(e).split("expected one of ")[1].removesuffix(" to write to").split(", ")
    writable = [ext for key, module in io.FORMATS.items() if key != "dicom" for ext in module.EXTENSIONS
                if ext != ".nhdr"]                        # detached NRRD headers are read only
    assert sorted(listed) == sorted(writable)


def test_truncated_pixel_data_is_refused(tmp_path):
    paths = small(tmp_path)
    target = sorted(paths)[0]
    data = open(target, "rb").read()
    open(target, "wb").write(data[:-10])
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "s")
    assert "the file is truncated" in one_line(e) and target in str(e.value)


# ------------------------------------------------------------ plugins and CLI


def test_datavolume_and_volumebox_read_a_dicom_folder(tmp_path, tree):
    folder = tmp_path / "s"
    write_series(folder, tree, number=4)
    write_series(folder / "other", tree[:3], number=6, seed=2)
    grid = mi.load_dict({"type": "datavolume", "filename": str(folder), "format": "dicom", "series": "4",
                         "anchor": "file"})
    data = np.array(mi.traverse(grid)["data"])
    np.testing.assert_array_equal(data[..., 0], tree.astype(np.float32) - 1024)
    with pytest.raises(RuntimeError, match="holds 2 image series"):
        mi.load_dict({"type": "volumebox", "filename": str(folder)})
    np.save(tmp_path / "m.npy", tree)
    with pytest.raises(RuntimeError, match=r"option\(s\) series not understood by the .npy reader"):
        mi.load_dict({"type": "datavolume", "filename": str(tmp_path / "m.npy"), "series": "4"})


def test_convert_reads_a_series_and_keeps_its_placement(tmp_path, tree, capsys):
    positions, _ = write_series(tmp_path / "s", tree, orientation=oblique())
    shutil.copytree(tmp_path / "s", tmp_path / "gap")
    os.remove(sorted((tmp_path / "gap").iterdir())[0])
    assert main(["convert", str(tmp_path / "s"), str(tmp_path / "ct.nrrd")]) == 0
    back = io.load(tmp_path / "ct.nrrd")
    np.testing.assert_array_equal(back.data, tree.astype(np.int16) - 1024)
    check_placement(back, positions, oblique())
    assert main(["convert", str(tmp_path / "s"), "--info"]) == 0
    assert "18x14x10 int16" in capsys.readouterr().out
    assert main(["convert", str(tmp_path / "gap"), str(tmp_path / "gap.nrrd")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mitvol: convert: ") and "\n" not in err and "1 slice(s) missing" in err
    assert not (tmp_path / "gap.nrrd").exists()
    assert main(["convert", str(tmp_path / "gap"), str(tmp_path / "gap.nrrd"), "--resample"]) == 0
    assert io.load(tmp_path / "gap.nrrd").dims == (18, 14, 10)


def test_progress_callback_counts_every_frame(tmp_path, tree, monkeypatch):
    write_series(tmp_path / "s", tree)
    seen = []
    v = io.load(tmp_path / "s", progress=seen.append)
    assert len(seen) == 10 and sum(seen) == v.data.nbytes
    # Without a callback, a series over 100 slices gets tqdm bars (headers, then slices).
    from mitvol.io import dicom
    bars = []
    real = dicom._bar

    def recording(total, desc, unit):
        bars.append((total, unit))
        return real(total, desc, unit)

    monkeypatch.setattr(dicom, "_bar", recording)
    io.load(tmp_path / "s")
    assert bars == []
    write_series(tmp_path / "long", np.zeros((101, 2, 3), np.uint16))
    io.load(tmp_path / "long")
    assert bars == [(101, "file"), (101, "slice")]
