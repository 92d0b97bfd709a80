"""Zarr stores and OME-Zarr images (mitvol.io.zarr_store), against stores that zarr and
ome-zarr write themselves.

Independent truths: the arrays handed to zarr/ome-zarr, numpy's own slicing for bricks,
ome-zarr-models' validation of what mitvol writes, and the marker voxel's pixel from
the pinhole projection of tests/test_volume_plugins.py.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import tracemalloc
import warnings

import numpy as np
import pytest
import zarr  # the `zarr` extra; the test extra has it, and ome-zarr
from ome_zarr.format import FormatV04, FormatV05

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)     # ome-zarr's default Scaler, at import
    from ome_zarr.writer import write_multiscale

from mitvol import io
from mitvol.cli import main
from mitvol.io import zarr_store
from test_volume_plugins import DIMS, MARKER, RES, SPACING, marker_volume, project, render, scene_xml

AXES = [{"name": a, "type": "space", "unit": "micrometer"} for a in "zyx"]


def one_line(message: str, *parts):
    assert "\n" not in message, message
    for p in parts:
        assert p in message, (p, message)


def ome_image(path, levels, fmt, transforms, axes=AXES, chunks=(4, 4, 4)):
    """An OME-Zarr image written by ome-zarr itself (v2 store for 0.4, v3 for 0.5)."""
    group = zarr.open_group(str(path), mode="w", zarr_format=fmt.zarr_format)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # ome-zarr's own deprecation notes
        write_multiscale(levels, group, fmt=fmt, axes=axes, coordinate_transformations=transforms,
                         storage_options={"chunks": chunks})
    return path


def test_plain_v2_and_v3_arrays(tmp_path):
    a = (np.arange(5 * 6 * 7, dtype=np.int32).reshape(5, 6, 7) * 7919 % 65536 - 32768).astype(np.int16)
    v2 = zarr.create_array(str(tmp_path / "v2.zarr"), shape=a.shape, chunks=(2, 4, 3), dtype=">i2", zarr_format=2)
    v2[:] = a
    v3 = zarr.create_array(str(tmp_path / "v3.zarr"), shape=a.shape, chunks=(3, 3, 3), dtype="float32",
                           zarr_format=3, dimension_names=["z", "y", "x"])
    v3[:] = a.astype(np.float32) / 7
    for name, expected in (("v2.zarr", a), ("v3.zarr", a.astype(np.float32) / 7)):
        v = io.load(tmp_path / name)
        assert v.data.dtype == expected.dtype and v.data.dtype.isnative
        np.testing.assert_array_equal(v.data, expected)
        assert v.spacing == (1.0, 1.0, 1.0) and v.origin is None and v.axes is None
    info = io.load_info(tmp_path / "v2.zarr", spacing=(0.5, 1, 2))
    assert info.spacing == (0.5, 1.0, 2.0) and info.chunks == (2, 4, 3) and info.dims == (7, 6, 5)
    # a store given as a folder without the extension, or with a trailing slash
    shutil.copytree(tmp_path / "v3.zarr", tmp_path / "store")
    assert io.format_of(tmp_path / "store") == "zarr" and io.format_of(f"{tmp_path / 'v3.zarr'}/") == "zarr"
    np.testing.assert_array_equal(io.load(tmp_path / "store").data, a.astype(np.float32) / 7)


def test_axes_stored_x_y_z_are_read_by_name(tmp_path):
    a = np.random.default_rng(3).random((5, 4, 3)).astype(np.float32)       # (z, y, x)
    xyz = zarr.create_array(str(tmp_path / "xyz.zarr"), shape=(3, 4, 5), chunks=(2, 2, 2), dtype="float32",
                            zarr_format=3, dimension_names=["x", "y", "z"])
    xyz[:] = a.transpose(2, 1, 0)
    v = zarr_store.open_volume(tmp_path / "xyz.zarr")
    assert v.shape == (5, 4, 3) and v.chunks == (2, 2, 2)
    np.testing.assert_array_equal(v.read().data, a)
    np.testing.assert_array_equal(v.read_brick((1, 0, 1), halo=1), a[1:5, 0:3, 1:3])


@pytest.mark.parametrize("fmt", [FormatV04(), FormatV05()], ids=["ngff0.4", "ngff0.5"])
def test_ome_ngff_scale_translation_and_two_levels(tmp_path, fmt):
    a = np.random.default_rng(4).integers(0, 4000, (8, 10, 12)).astype(np.uint16)
    b = a[::2, ::2, ::2].copy()
    transforms = [[{"type": "scale", "scale": [2.0, 1.5, 1.0]}, {"type": "translation", "translation": [10.0, 20.0, 30.0]}],
                  [{"type": "scale", "scale": [4.0, 3.0, 2.0]}, {"type": "translation", "translation": [11.0, 20.75, 30.5]}]]
    path = ome_image(tmp_path / "img.ome.zarr", [a, b], fmt, transforms)
    for level, data, spacing, origin in ((0, a, (1.0, 1.5, 2.0), (30.0, 20.0, 10.0)),
                                         (1, b, (2.0, 3.0, 4.0), (30.5, 20.75, 11.0))):
        v = io.load(path, level=level)
        np.testing.assert_array_equal(v.data, data)
        assert v.spacing == spacing and v.origin == origin and v.axes is None
        info = io.load_info(path, level=level)
        assert (info.level, info.levels, info.unit) == (level, 2, "micrometer")
        assert info.spacing_from == f"OME-Zarr {fmt.version} coordinateTransformations of level {level}"
    with pytest.raises(ValueError) as e:
        io.load(path, level=2)
    one_line(str(e.value), "img.ome.zarr", "level = 2 is invalid", "2 level(s): expected 0 to 1")


def test_ome_time_and_channel_axes(tmp_path):
    a = np.random.default_rng(5).integers(0, 255, (2, 3, 4, 5, 6)).astype(np.uint8)       # t c z y x
    axes = [{"name": "t", "type": "time"}, {"name": "c", "type": "channel"}] + AXES
    path = ome_image(tmp_path / "tc.zarr", [a], FormatV05(),
                     [[{"type": "scale", "scale": [1.0, 1.0, 2.0, 0.5, 0.5]}]], axes=axes, chunks=(1, 1, 2, 2, 2))
    for t in range(2):
        for c in range(3):
            np.testing.assert_array_equal(io.load(path, time=t, channel=c).data, a[t, c])
    v = zarr_store.open_volume(path, time=1, channel=2)
    assert v.spacing == (0.5, 0.5, 2.0) and v.origin == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(v.read_brick((1, 2, 0), halo=1), a[1, 2, 1:4, 3:5, 0:3])
    for options, parts in [({}, ("axes t (2), c (3), z (4), y (5), x (6)", "2 time points", "time=")),
                           ({"time": 0}, ("hold 3 channels", "channel=")),
                           ({"channel": 3, "time": 0}, ("channel = 3 is invalid", "expected 0 to 2"))]:
        with pytest.raises(ValueError) as e:
            io.load(path, **options)
        one_line(str(e.value), "tc.zarr", *parts)


def test_read_brick_with_halo_matches_numpy_on_odd_sizes(tmp_path):
    a = np.random.default_rng(6).random((13, 11, 9)).astype(np.float32)
    z = zarr.create_array(str(tmp_path / "odd.zarr"), shape=a.shape, chunks=(4, 5, 3), dtype="float32", zarr_format=3)
    z[:] = a
    v = zarr_store.open_volume(tmp_path / "odd.zarr")
    assert v.brick_count() == (4, 3, 3)
    for halo in (0, 1, 2):
        for index in np.ndindex(*v.brick_count()):
            expected = a[max(index[0] * 4 - halo, 0):min((index[0] + 1) * 4 + halo, 13),
                         max(index[1] * 5 - halo, 0):min((index[1] + 1) * 5 + halo, 11),
                         max(index[2] * 3 - halo, 0):min((index[2] + 1) * 3 + halo, 9)]
            np.testing.assert_array_equal(v.read_brick(index, halo=halo), expected)
    # bricks of another size, a cube of 6: the last ones partial
    assert v.brick_count(6) == (3, 2, 2)
    np.testing.assert_array_equal(v.read_brick((2, 1, 1), brick=6, halo=1), a[11:13, 5:11, 5:9])
    for index in [(4, 0, 0), (0, -1, 0), (0, 0), (0.5, 0, 0)]:
        with pytest.raises(ValueError) as e:
            v.read_brick(index)
        one_line(str(e.value), "odd.zarr", "brick index", "expected (bz, by, bx)")
    with pytest.raises(ValueError, match="halo = -1 is invalid"):
        v.read_brick((0, 0, 0), halo=-1)


def test_a_trillion_voxels_stay_lazy_and_read_is_refused(tmp_path, capsys):
    path = tmp_path / "huge.zarr"
    huge = zarr.create_array(str(path), shape=(10_000, 10_000, 10_000), chunks=(100, 100, 100), dtype="uint8",
                             zarr_format=3, fill_value=0)
    block = np.arange(100 ** 3, dtype=np.int64).reshape(100, 100, 100).astype(np.uint8)
    huge[100:200, 0:100, 9900:10000] = block
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        info = io.load_info(path)
        assert info.dims == (10_000, 10_000, 10_000) and info.voxel_count == 10 ** 12
        v = zarr_store.open_volume(path)
        brick = v.read_brick((1, 0, 99), halo=1)            # one chunk and its halo, at the x edge
        assert brick.shape == (102, 101, 101)
        np.testing.assert_array_equal(brick[1:101, 0:100, 1:], block)
        assert not brick[0].any() and not brick[101].any() and not brick[:, 100].any()
        with pytest.raises(ValueError) as e:
            io.load(path)
        one_line(str(e.value), "huge.zarr", "10000×10000×10000 (z × y × x) uint8 voxels need 1000000000000 bytes",
                 "more than this machine's memory", "read_brick")
        elapsed = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert elapsed < 5.0, elapsed
    assert peak < 64 << 20, peak          # a few chunks, never the array
    assert main(["info", str(path), "--header-only"]) == 0
    assert "dims: 10000 × 10000 × 10000" in capsys.readouterr().out


def test_broken_stores_are_refused_in_one_line(tmp_path):
    a = np.zeros((4, 5, 6), np.uint8)
    cases = []
    v2 = zarr.create_array(str(tmp_path / "nozarray.zarr"), shape=a.shape, chunks=(2, 2, 2), dtype="uint8", zarr_format=2)
    v2[:] = 1
    os.remove(tmp_path / "nozarray.zarr" / ".zarray")
    cases.append(("nozarray.zarr", {}, "not a Zarr store: no .zarray or .zgroup (Zarr v2) and no zarr.json"))
    v3 = zarr.create_array(str(tmp_path / "nojson.zarr"), shape=a.shape, chunks=(2, 2, 2), dtype="uint8", zarr_format=3)
    v3[:] = 1
    os.remove(tmp_path / "nojson.zarr" / "zarr.json")
    cases.append(("nojson.zarr", {}, "not a Zarr store"))
    zarr.open_group(str(tmp_path / "group.zarr"), mode="w", zarr_format=3).create_array("a", shape=a.shape, dtype="uint8")
    cases.append(("group.zarr", {}, "group has no OME-Zarr 'multiscales' metadata"))
    (tmp_path / "json.zarr").mkdir()
    (tmp_path / "json.zarr" / "zarr.json").write_text("{ not json")
    cases.append(("json.zarr", {}, "Zarr metadata could not be read"))

    good = [[{"type": "scale", "scale": [1.0, 1.0, 1.0]}]]

    def broken(name, edit, fmt=FormatV05()):
        ome_image(tmp_path / name, [a], fmt, good)
        meta = tmp_path / name / ("zarr.json" if fmt.zarr_format == 3 else ".zattrs")
        doc = json.loads(meta.read_text())
        attrs = doc["attributes"]["ome"] if fmt.zarr_format == 3 else doc
        edit(attrs)
        meta.write_text(json.dumps(doc))

    def scale_length(m):
        m["multiscales"][0]["datasets"][0]["coordinateTransformations"][0]["scale"] = [1.0, 1.0]
    broken("scale.zarr", scale_length)
    cases.append(("scale.zarr", {}, "level 0 scale = [1.0, 1.0]: expected 3 finite numbers"))

    def axes_count(m):
        m["multiscales"][0]["axes"] = m["multiscales"][0]["axes"][1:]
        m["multiscales"][0]["datasets"][0]["coordinateTransformations"][0]["scale"] = [1.0, 1.0]
    broken("axes.zarr", axes_count)
    cases.append(("axes.zarr", {}, "has 3 dimensions (4, 5, 6), but the multiscales axes are 2"))

    def missing_path(m):
        m["multiscales"][0]["datasets"][0]["path"] = "nowhere"
    broken("path.zarr", missing_path)
    cases.append(("path.zarr", {}, "names the dataset path 'nowhere', but the store has no array there"))

    def order(m):
        ct = m["multiscales"][0]["datasets"][0]["coordinateTransformations"]
        ct.insert(0, {"type": "translation", "translation": [0.0, 0.0, 0.0]})
    broken("order.zarr", order)
    cases.append(("order.zarr", {}, "of types ['translation', 'scale']: expected ['scale'] or ['scale', 'translation']"))

    def negative(m):
        m["multiscales"][0]["datasets"][0]["coordinateTransformations"][0]["scale"] = [1.0, -1.0, 1.0]
    broken("negative.zarr", negative)
    cases.append(("negative.zarr", {}, "scale = [1.0, -1.0, 1.0]: expected values > 0"))

    def version(m):
        m["multiscales"][0]["version"] = "0.3"
    broken("version.zarr", version, FormatV04())
    cases.append(("version.zarr", {}, "OME-Zarr version '0.3' is not read: expected one of 0.4, 0.5"))

    def no_datasets(m):
        m["multiscales"][0]["datasets"] = []
    broken("empty.zarr", no_datasets)
    cases.append(("empty.zarr", {}, "datasets = []: expected a list of at least one level"))
    broken("fine.zarr", lambda m: None)
    cases.append(("fine.zarr", {"channel": 1}, "channel = 1 is invalid"))
    for name, options, part in cases:
        for call in (io.load_info, io.load):
            with pytest.raises(ValueError) as e:
                call(tmp_path / name, **options)
            one_line(str(e.value), name, part)



def test_a_corrupt_chunk_is_refused_and_the_others_stay_readable(tmp_path):
    z = zarr.create_array(str(tmp_path / "c.zarr"), shape=(4, 4, 4), chunks=(2, 2, 2), dtype="uint16", zarr_format=3)
    z[:] = 7
    (tmp_path / "c.zarr" / "c" / "0" / "0" / "0").write_bytes(b"garbage")
    with pytest.raises(ValueError) as e:
        io.load(tmp_path / "c.zarr")
    one_line(str(e.value), "c.zarr", "Zarr chunk data could not be decoded")
    v = zarr_store.open_volume(tmp_path / "c.zarr")
    np.testing.assert_array_equal(v.read_brick((1, 1, 1), halo=0), np.full((2, 2, 2), 7, np.uint16))


def test_marker_voxel_lands_where_its_translation_says(tmp_path):
    """An OME-NGFF 0.5 image with scale and translation, placed with anchor = file: the
    marker's world position is translation + index × scale, projected independently."""
    translation = -np.array(DIMS) * SPACING / 2 + np.array(SPACING) / 2 + np.array([3.0, 4.0, -1.0])   # across the view
    path = ome_image(tmp_path / "marker.zarr", [marker_volume()], FormatV05(),
                     [[{"type": "scale", "scale": list(SPACING[::-1])},
                       {"type": "translation", "translation": list(translation[::-1])}]])
    shape = f"""<shape type="volumebox">
        <string name="filename" value="{path}"/><string name="anchor" value="file"/>
        <float name="scale" value="{0.5 / 200}"/>
    </shape>"""
    img, _ = render(scene_xml(shape))
    w = 1.0 - img
    assert w.max() > 0.2
    rows, cols = np.mgrid[0:RES, 0:RES] + 0.5
    seen = np.array([np.sum(w * cols), np.sum(w * rows)]) / w.sum()
    expected = np.array(project(translation + np.array(MARKER) * SPACING))
    assert np.linalg.norm(seen - expected) < 0.6, (seen, expected)
    # the centred box (translation ignored) and any mirrored layout put it elsewhere
    centred = -np.array(DIMS) * SPACING / 2 + (np.array(MARKER) + 0.5) * SPACING
    assert np.linalg.norm(seen - np.array(project(centred))) > 3.0
    for flip in np.eye(3, dtype=bool):
        index = np.where(flip, np.array(DIMS) - 1 - np.array(MARKER), MARKER)
        assert np.linalg.norm(seen - np.array(project(translation + index * SPACING))) > 3.0


def test_writer_gives_valid_ome_ngff_0_5(tmp_path):
    from ome_zarr_models.v05 import Image

    a = np.random.default_rng(7).integers(-1000, 3000, (9, 7, 5)).astype(np.int16)
    path = tmp_path / "out.zarr"
    io.save(path, io.VolumeData(a, (0.5, 0.75, 2.0), origin=(-3.0, 4.0, 5.5)))
    group = zarr.open_group(str(path), mode="r")
    image = Image.from_zarr(group)                       # ome-zarr-models' own validation
    ms = image.attributes.ome.multiscales[0]
    assert [ax.name for ax in ms.axes] == ["z", "y", "x"]
    scale, translation = ms.datasets[0].coordinateTransformations
    assert list(scale.scale) == [2.0, 0.75, 0.5] and list(translation.translation) == [5.5, 4.0, -3.0]
    assert group.metadata.zarr_format == 3
    np.testing.assert_array_equal(group[ms.datasets[0].path][:], a)
    v = io.load(path)
    assert v.spacing == (0.5, 0.75, 2.0) and v.origin == (-3.0, 4.0, 5.5)
    # replaced in place; a folder that is not a store is never replaced
    io.save(path, io.VolumeData(a[:3], (1, 1, 1)))
    assert io.load(path).dims == (5, 7, 3)
    (tmp_path / "photos.zarr").mkdir()
    (tmp_path / "photos.zarr" / "keep.jpg").write_bytes(b"x")
    with pytest.raises(ValueError) as e:
        io.save(tmp_path / "photos.zarr", io.VolumeData(a, (1, 1, 1)))
    one_line(str(e.value), "photos.zarr", "exists and is not a Zarr store")
    assert os.listdir(tmp_path / "photos.zarr") == ["keep.jpg"]
    assert sorted(p for p in os.listdir(tmp_path) if p.startswith(".")) == []     # no temporary left


def test_convert_between_nrrd_zarr_and_tiff(tmp_path):
    a = np.random.default_rng(8).integers(0, 60000, (6, 5, 4)).astype(np.uint16)
    io.save(tmp_path / "a.nrrd", io.VolumeData(a, (0.5, 1.0, 2.0), origin=(1.0, 2.0, 3.0)))
    assert main(["convert", str(tmp_path / "a.nrrd"), str(tmp_path / "a.zarr")]) == 0
    v = io.load(tmp_path / "a.zarr")
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (0.5, 1.0, 2.0) and v.origin == (1.0, 2.0, 3.0)
    assert main(["convert", str(tmp_path / "a.zarr"), str(tmp_path / "a.tif")]) == 0
    assert main(["convert", str(tmp_path / "a.tif"), str(tmp_path / "b.zarr")]) == 0
    v = io.load(tmp_path / "b.zarr")
    np.testing.assert_array_equal(v.data, a)
    assert v.spacing == (0.5, 1.0, 2.0)
