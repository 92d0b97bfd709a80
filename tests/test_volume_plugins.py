"""The ``datavolume`` and ``volumebox`` plugins, and placement, seen in rendered images.

Positions are predicted independently of Mitsuba and of mitvol's placement code:
a voxel's world position from ``index``, ``dims`` and ``spacing`` by hand, and its
pixel by a pinhole projection written here from the camera's look-at and field
of view.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest

import mitsuba as mi

from mitvol import io
from mitvol.geometry import box_edge_lengths, cube_to_world
from mitvol.media import voxel_resolution

RES = 64
DIMS = (12, 10, 8)                    # X, Y, Z
SPACING = (1.0, 1.5, 2.0)
MARKER = (2, 7, 5)                    # near the (x-, y+, z+) corner
EYE = np.array([30.0, -22.0, 18.0])
FOV = 40.0


def project(p, eye=EYE, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov=FOV, res=RES):
    """Pixel ``(column, row)`` of world point ``p`` for a pinhole camera: image
    right = forward × up, rows grow downwards, ``fov`` across the width."""
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    q = np.asarray(p, float) - eye
    t = np.tan(np.radians(fov) / 2.0)
    return (res / 2 * (1 + (q @ r) / (q @ f) / t), res / 2 * (1 - (q @ u) / (q @ f) / t))


def sensor_xml(eye=EYE, fov=FOV, res=RES, kind="perspective", extra=""):
    return f"""
    <sensor type="{kind}">
        {f'<float name="fov" value="{fov}"/>' if kind == "perspective" else ""}
        <transform name="to_world">
            {extra}
            <lookat origin="{eye[0]}, {eye[1]}, {eye[2]}" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="{res}"/><integer name="height" value="{res}"/>
            <rfilter type="box"/>
        </film>
    </sensor>"""


def scene_xml(shape, integrator='<integrator type="raymarch"><boolean name="jitter" value="false"/></integrator>',
              sensor=None):
    return f"""<scene version="3.0.0">
    <default name="spp" value="1"/>
    {integrator}
    {sensor or sensor_xml()}
    {shape}
    <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
    </scene>"""


def render(xml, spp=1, **kw):
    scene = mi.load_string(xml, spp=str(spp), **kw)
    return np.array(mi.render(scene, seed=0))[..., 0], scene


def marker_volume():
    a = np.zeros(DIMS[::-1], np.uint8)
    a[MARKER[2], MARKER[1], MARKER[0]] = 200
    return a


def write_marker(tmp_path, fmt):
    a = marker_volume()
    x, y, z = DIMS
    if fmt == "raw":
        path = tmp_path / f"marker_{x}x{y}x{z}_uint8.raw"
        a.tofile(path)
        return path, f'<vector name="spacing" value="{SPACING[0]}, {SPACING[1]}, {SPACING[2]}"/>'
    if fmt == "npy":
        path = tmp_path / "marker.npy"
        np.save(path, a)
        return path, f'<vector name="spacing" value="{SPACING[0]}, {SPACING[1]}, {SPACING[2]}"/>'
    path = tmp_path / f"marker.{fmt}"
    io.save(path, io.VolumeData(a, SPACING))       # .nrrd and .vol carry the spacing
    return path, ""


@pytest.mark.parametrize("fmt", ["raw", "nrrd", "vol", "npy"])
def test_marker_voxel_appears_where_the_camera_projects_it(tmp_path, fmt):
    path, spacing = write_marker(tmp_path, fmt)
    shape = f"""<shape type="volumebox">
        <string name="filename" value="{path}"/>{spacing}
        <float name="scale" value="{0.5 / 200}"/>
    </shape>"""
    img, _ = render(scene_xml(shape))
    w = 1.0 - img                                  # absorbed fraction per pixel
    assert w.max() > 0.2 and w.min() > -1e-6
    rows, cols = np.mgrid[0:RES, 0:RES] + 0.5
    seen = np.array([np.sum(w * cols), np.sum(w * rows)]) / w.sum()

    # Voxel (i, j, k) of a centred box: -extent/2 + (index + 1/2)·spacing.
    extent = np.array(DIMS) * SPACING
    centre = -extent / 2 + (np.array(MARKER) + 0.5) * SPACING
    expected = np.array(project(centre))
    assert np.linalg.norm(seen - expected) < 0.6, (seen, expected)
    # Any mirrored or transposed layout would put it elsewhere.
    for flip in np.eye(3, dtype=bool):
        index = np.where(flip, np.array(DIMS) - 1 - np.array(MARKER), MARKER)
        mirrored = project(-extent / 2 + (index + 0.5) * SPACING)
        assert np.linalg.norm(seen - mirrored) > 3.0


def test_datavolume_in_a_cube_matches_volumebox(tmp_path):
    """A hand-written cube of ``scale(extent/2)`` around a ``datavolume`` renders the
    same image as ``volumebox``: the documented contract between the two."""
    path, spacing = write_marker(tmp_path, "raw")
    half = np.array(DIMS) * SPACING / 2
    cube = f"""<shape type="cube">
        <transform name="to_world"><scale value="{half[0]}, {half[1]}, {half[2]}"/></transform>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="datavolume" name="sigma_t"><string name="filename" value="{path}"/>{spacing}</volume>
            <float name="scale" value="{0.5 / 200}"/>
            <rgb name="albedo" value="0"/>
        </medium>
    </shape>"""
    box = f"""<shape type="volumebox" id="vb"><string name="filename" value="{path}"/>{spacing}
        <float name="scale" value="{0.5 / 200}"/></shape>"""
    a, _ = render(scene_xml(cube))
    b, scene = render(scene_xml(box))
    assert (1 - a).max() > 0.2
    np.testing.assert_allclose(a, b, atol=1e-5)
    params = mi.traverse(scene)
    assert params["vb.interior_medium.sigma_t.data"].shape == (8, 10, 12, 1)


def test_anisotropic_spacing_gives_a_box_twice_as_deep(tmp_path):
    a = np.ones((8, 8, 8), np.uint8)
    path = tmp_path / "ones_8x8x8_uint8.raw"
    a.tofile(path)

    def footprint(spacing):
        # Orthographic view along -x; scaling the camera frame first, the image spans
        # y and z over [-10, 10].
        shape = f"""<shape type="volumebox" id="box"><string name="filename" value="{path}"/>
            <vector name="spacing" value="{spacing}"/><float name="scale" value="20"/></shape>"""
        sensor = sensor_xml(eye=(40.0, 0.0, 0.0), kind="orthographic", extra='<scale value="10, 10, 1"/>')
        img, scene = render(scene_xml(shape, sensor=sensor))
        covered = img < 0.5
        box = cube_to_world(scene.shapes()[0])
        return covered.any(axis=0).sum(), covered.any(axis=1).sum(), box_edge_lengths(box)

    px_per_unit = RES / 20.0
    width, height, edges = footprint("1, 1, 2")
    np.testing.assert_allclose(edges, (8.0, 8.0, 16.0), rtol=1e-5)
    assert abs(width - 8 * px_per_unit) <= 1.0 and abs(height - 16 * px_per_unit) <= 1.0
    width, height, edges = footprint("1, 1, 1")
    np.testing.assert_allclose(edges, (8.0, 8.0, 8.0), rtol=1e-5)
    assert abs(width - height) <= 1.0


def test_box_transform_for_every_anchor():
    dims, spacing = (4, 6, 10), (0.5, 1.0, 0.25)
    extent = np.array(dims) * spacing
    centred = io.box_to_world(dims, spacing)
    np.testing.assert_allclose(centred[:3, 3], 0.0)
    np.testing.assert_allclose(box_edge_lengths(centred), extent)
    corner = io.box_to_world(dims, spacing, anchor="corner")
    np.testing.assert_allclose(corner @ [-1, -1, -1, 1], [0, 0, 0, 1])
    # anchor = file: voxel (0, 0, 0)'s centre at the origin, index axes along `axes`.
    axes = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    origin = (5.0, 6.0, 7.0)
    placed = io.box_to_world(dims, spacing, "file", origin, axes)
    np.testing.assert_allclose(io.voxel_center(placed, dims, (0, 0, 0)), origin)
    # One voxel along x moves 0.5 along world +y (the first column of axes).
    np.testing.assert_allclose(io.voxel_center(placed, dims, (1, 0, 0)), (5.0, 6.5, 7.0))
    np.testing.assert_allclose(io.voxel_center(placed, dims, (0, 1, 0)), (4.0, 6.0, 7.0))
    # The grid fills the box: its [0, 1]³ corners land on the box's [-1, 1]³ corners.
    g = io.grid_to_world(placed)
    np.testing.assert_allclose(g @ [0, 0, 0, 1], placed @ [-1, -1, -1, 1])
    np.testing.assert_allclose(g @ [1, 1, 1, 1], placed @ [1, 1, 1, 1])
    with pytest.raises(ValueError, match="anchor = 'file' needs the file's origin"):
        io.box_to_world(dims, spacing, "file")
    with pytest.raises(ValueError, match="anchor = 'middle' is invalid"):
        io.box_to_world(dims, spacing, "middle")


def test_volpath_and_raymarch_agree_on_a_datavolume(tmp_path):
    """Transmittance of an absorbing sphere read from a file: Mitsuba's volpath
    (unbiased, noisy) against raymarch (fine steps), image means."""
    from mitvol.volumes.procedural import sphere
    path = tmp_path / "ball.nrrd"
    io.save(path, io.VolumeData(sphere(16), (0.125, 0.125, 0.125)))
    shape = f"""<shape type="volumebox"><string name="filename" value="{path}"/>
        <float name="scale" value="1.5"/></shape>"""
    sensor = sensor_xml(eye=(3.0, 2.0, 1.5), fov=30, res=16)
    rm, _ = render(scene_xml(shape, sensor=sensor, integrator=
                             '<integrator type="raymarch"><boolean name="jitter" value="false"/>'
                             '<float name="step_size" value="0.005"/></integrator>'))
    vp, _ = render(scene_xml(shape, sensor=sensor, integrator=
                             '<integrator type="volpath"><integer name="max_depth" value="64"/></integrator>'),
                   spp=256)
    assert 0.05 < rm.min() < 0.6 and rm.max() > 0.99     # the ball is seen, with a clear edge
    noise = 1.0 / np.sqrt(256 * rm.size)                  # binary estimates: std <= 0.5/sqrt(n)
    assert abs(rm.mean() - vp.mean()) < 4 * noise, (rm.mean(), vp.mean())


def test_scene_file_resolves_the_volume_next_to_it(tmp_path):
    (tmp_path / "data").mkdir()
    np.save(tmp_path / "data" / "m.npy", marker_volume())
    xml = scene_xml('<shape type="volumebox" id="v"><string name="filename" value="data/m.npy"/>'
                    '<float name="scale" value="0.01"/></shape>')
    (tmp_path / "scene.xml").write_text(xml)
    scene = mi.load_file(str(tmp_path / "scene.xml"), spp="1")
    medium = scene.shapes()[0].interior_medium()
    assert voxel_resolution(medium) == DIMS
    np.testing.assert_allclose(box_edge_lengths(cube_to_world(scene.shapes()[0])), DIMS)


def test_volumebox_with_its_own_medium_reads_only_the_header(tmp_path, monkeypatch):
    path, spacing = write_marker(tmp_path, "raw")
    calls = []
    real = io.raw.read

    @functools.wraps(real)          # keeps the signature that io.load checks options against
    def counting(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(io.raw, "read", counting)
    shape = f"""<shape type="volumebox" id="vb"><string name="filename" value="{path}"/>{spacing}
        <medium type="heterogeneous" name="interior">
            <volume type="datavolume" name="sigma_t"><string name="filename" value="{path}"/>{spacing}</volume>
        </medium></shape>"""
    scene = mi.load_string(scene_xml(shape), spp="1")
    assert len(calls) == 1                          # the datavolume's, not the box's
    np.testing.assert_allclose(box_edge_lengths(cube_to_world(scene.shapes()[0])),
                               np.array(DIMS) * SPACING, rtol=1e-6)


@pytest.mark.parametrize("params, match", [
    ("", 'datavolume: exactly one of "filename" .* and "dataset" .* is required'),
    ('<string name="filename" value="$f"/><string name="dataset" value="mni152_t1"/>',
     'datavolume: exactly one of "filename"'),
    ('<string name="dataset" value="bonsai"/>', "dataset = 'bonsai' is not known: expected one of mni152_t1"),
    ('<string name="filename" value="nowhere.raw"/>', 'filename = "nowhere.raw" was not found'),
    ('<string name="filename" value="$f"/><string name="dims" value="1x2"/>',
     "dims = '1x2' is invalid: expected three numbers"),
    ('<string name="filename" value="$f"/><string name="normalize" value="log"/>',
     'normalize = "log" is invalid: expected one of none, dtype, minmax'),
    ('<string name="filename" value="$f"/><string name="dtype" value="uint8"/>',
     "option\\(s\\) dtype not understood by the .npy reader"),
    ('<string name="filename" value="$f"/><float name="bogus" value="1"/>',
     '(?s)unreferenced property.*"bogus"'),
])
def test_datavolume_bad_parameters(tmp_path, params, match):
    np.save(tmp_path / "m.npy", marker_volume())
    xml = f'<volume version="3.0.0" type="datavolume">{params}</volume>'
    xml = xml.replace("$f", str(tmp_path / "m.npy"))
    with pytest.raises(Exception, match=match):     # Mitsuba re-raises a plugin's error as RuntimeError
        mi.load_string(xml)


def test_datavolume_normalize(tmp_path):
    a = np.array([0, 51, 255, 102], np.uint8).reshape(1, 2, 2)
    np.save(tmp_path / "n.npy", a)
    for mode, expected in [("none", a), ("dtype", a / 255.0), ("minmax", a / 255.0)]:
        v = mi.load_dict({"type": "datavolume", "filename": str(tmp_path / "n.npy"), "normalize": mode})
        np.testing.assert_allclose(np.array(mi.traverse(v)["data"]).ravel(), expected.ravel(), rtol=1e-6)
    b = (a.astype(np.int16) - 100)
    np.save(tmp_path / "s.npy", b)
    v = mi.load_dict({"type": "datavolume", "filename": str(tmp_path / "s.npy"), "normalize": "minmax"})
    np.testing.assert_allclose(np.array(mi.traverse(v)["data"]).ravel(), (b.ravel() + 100) / 255.0, rtol=1e-6)
    with pytest.raises(RuntimeError, match="normalize = 'dtype' needs unsigned integer voxels, found int16"):
        mi.load_dict({"type": "datavolume", "filename": str(tmp_path / "s.npy"), "normalize": "dtype"})


@pytest.mark.parametrize("dtype", [np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.uint64, np.int64, bool])
def test_integer_voxels_convert_to_finite_float32_without_a_finiteness_pass(dtype):
    # Integers take the fast path (no non-finite check): the extremes of every type
    # must still come out finite and equal to float32(float64(v)), with no warning
    from mitvol.io.scene_dict import normalized
    info = np.iinfo(dtype) if dtype is not bool else None
    values = np.array([0, 1] if info is None else [info.min, info.max, 0, 1], dtype).reshape(1, 1, -1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = normalized(values, "none", "x.npy")
    assert out.dtype == np.float32 and np.all(np.isfinite(out))
    np.testing.assert_array_equal(out, values.astype(np.float64).astype(np.float32))
