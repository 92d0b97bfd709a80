"""The shading gradient read from the 27 voxels around a sample (``grid_gradient``):
against a float64 reference of the same stencil, against Mitsuba's own lookups, on a
linear field in closed form, and in rendered images."""

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import mitvol.media.classified as classified
import mitvol.transfer as transfer
from mitvol.io.scene_dict import classified_volume
from mitvol.geometry import box_to_index
from mitvol.shading.gradient import central_difference_gradient, grid_gradient, half_voxel, index_weights

T = mi.ScalarTransform4f


def unit(v):
    return (np.asarray(v, np.float64) / np.linalg.norm(v)).tolist()


def _np(x):
    return np.array(x, np.float64)


def reference_gradient(data, box, points):
    """float64: the central difference over one voxel along each grid axis of the
    texel-centred, edge-clamped trilinear interpolant, chained to world axes."""
    nz, ny, nx = data.shape
    res = np.array([nx, ny, nz])
    m = box_to_index(box, res)
    s = points @ m[:3, :3].T + m[:3, 3]

    def value(q):
        i0 = np.floor(q).astype(np.int64)
        f = q - i0
        out = np.zeros(len(q))
        for corner in range(8):
            bits = np.array([(corner >> k) & 1 for k in range(3)])
            idx = np.clip(i0 + bits, 0, res - 1)
            out += np.prod(np.where(bits, f, 1.0 - f), axis=1) * data[idx[:, 2], idx[:, 1], idx[:, 0]]
        return out

    g_s = np.stack([value(s + 0.5 * e) - value(s - 0.5 * e) for e in np.eye(3)], axis=1)
    return g_s @ m[:3, :3]


def fused(data, box, points):
    nz, ny, nx = data.shape
    to_index = mi.Matrix4f(box_to_index(box, (nx, ny, nz)).astype(np.float32))
    p = mi.Point3f(*[mi.Float(c) for c in points.astype(np.float32).T])
    return _np(grid_gradient(mi.Float(data.astype(np.float32).ravel()), (nx, ny, nz), to_index, p)).T


def box_points(box, n, rng, margin=1.1):
    """Points of the box ``box·[-1, 1]³`` and a little beyond it (where lookups clamp)."""
    local = rng.uniform(-margin, margin, (n, 3))
    return local @ np.asarray(box)[:3, :3].T + np.asarray(box)[:3, 3]


def test_index_weights_interpolate_and_difference():
    s = mi.Float(-0.75, -0.5, 0.0, 0.25, 0.5, 0.99, 1.0, 3.5, 7.25)
    j, value, diff = index_weights(s)
    j, value, diff = _np(j), np.array([_np(w) for w in value]), np.array([_np(w) for w in diff])
    sv = _np(s)
    np.testing.assert_array_equal(j, np.floor(sv - 0.5))
    # on a linear ramp c_k = k the value is s and the difference over one voxel is 1
    cols = j[None, :] + np.arange(3)[:, None]
    np.testing.assert_allclose((value * cols).sum(0), sv, atol=1e-6)
    np.testing.assert_allclose((diff * cols).sum(0), 1.0, atol=1e-6)
    np.testing.assert_allclose(value.sum(0), 1.0, atol=1e-7)
    np.testing.assert_allclose(diff.sum(0), 0.0, atol=1e-7)


@pytest.mark.parametrize("shape", [(3, 5, 7), (1, 4, 9), (13, 2, 1), (17, 11, 19), (1, 1, 1)])
@pytest.mark.parametrize("turned", [False, True])
def test_equals_the_float64_stencil_on_odd_grids_and_turned_boxes(shape, turned):
    rng = np.random.default_rng(sum(shape) + turned)
    data = rng.uniform(-2.0, 5.0, shape)
    box = T().translate([0.3, -0.2, 0.1]).scale([0.7, 0.4, 0.9])
    if turned:
        box = T().translate([0.3, -0.2, 0.1]).rotate(unit([1, 2, 0.5]), 37).scale([0.7, 0.4, 0.9])
    box = np.array(box.matrix, np.float64)
    points = box_points(box, 4000, rng)
    expected = reference_gradient(data, box, points)
    got = fused(data, box, points)
    scale = np.abs(data).max() * np.abs(box_to_index(box, shape[::-1])[:3, :3]).sum(0).max()
    assert np.abs(got - expected).max() <= 2e-5 * scale
    if min(shape) == 1:                     # no slope across a single voxel
        for axis in np.flatnonzero(np.array(shape[::-1]) == 1):
            along = box[:3, axis] / np.linalg.norm(box[:3, axis])
            assert np.abs(got @ along).max() <= 2e-5 * scale


def test_equals_mitsubas_six_lookups_on_an_axis_aligned_grid():
    rng = np.random.default_rng(3)
    data = rng.uniform(0.0, 1.0, (9, 14, 11)).astype(np.float32)
    box = np.array(T().translate([0.2, 0.1, -0.3]).scale([0.55, 0.7, 0.45]).matrix, np.float64)
    volume = mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                           "to_world": mi.ScalarTransform4f(box) @ T().translate(-1.0).scale(2.0)})
    points = box_points(box, 3000, rng, margin=1.2)
    p = mi.Point3f(*[mi.Float(c) for c in points.astype(np.float32).T])
    six = _np(central_difference_gradient(volume, p, half_voxel(volume))).T
    got = fused(data.astype(np.float64), box, points)
    assert np.abs(six).max() > 1.0
    np.testing.assert_allclose(got, six, atol=2e-5 * np.abs(six).max())


def test_a_linear_field_has_its_exact_gradient_in_a_turned_box():
    rng = np.random.default_rng(5)
    box = np.array(T().translate([1.0, 2.0, -0.5]).rotate(unit([0.3, -1, 2]), 61).scale([1.3, 0.6, 0.8]).matrix)
    shape = (7, 12, 5)
    a, b = np.array([0.7, -1.9, 2.6]), 0.4
    # the field a·w + b at the voxel centres
    k, j, i = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    s = np.stack([i, j, k], axis=-1).astype(np.float64)
    m = np.linalg.inv(box_to_index(box, shape[::-1]))
    world = s @ m[:3, :3].T + m[:3, 3]
    data = world @ a + b
    points = box_points(box, 2000, rng, margin=0.5)    # a voxel inside the faces: no clamping
    np.testing.assert_allclose(fused(data, box, points), np.broadcast_to(a, points.shape), atol=1e-4)


# ---------------------------------------------------------------------- in the marcher


def _scene(box, data, turn=T(), res=40):
    """A shaded blob in ``box`` with a light and a camera; ``turn`` turns all three."""
    tf = transfer.Piecewise(colour=[(0.0, (0.9, 0.6, 0.3)), (1.0, (0.3, 0.6, 0.9))],
                            opacity=[(0.0, 0.0), (0.3, 0.0), (1.0, 40.0)])
    volume = classified_volume(data, tf, to_world=turn @ box, value_range=(0.0, 1.0))
    volume["interior"]["shading"] = {"type": "blinn_phong", "k_a": 0.2, "k_d": 0.7, "k_s": 0.3, "shininess": 12.0}
    r = np.array(turn.matrix, np.float64)[:3, :3]
    eye, up, light = r @ [2.4, 1.7, 1.9], r @ [0.0, 0.0, 1.0], r @ [-0.4, -0.6, -0.7]
    return mi.load_dict({
        "type": "scene", "volume": volume,
        "integrator": {"type": "raymarch", "jitter": False},
        "light": {"type": "directional", "direction": light.tolist()},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(eye.tolist(), [0, 0, 0], up.tolist()),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
    })


def _blob(shape):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n) for n in shape], indexing="ij")
    return np.clip(1.2 - np.sqrt(x**2 + 1.3 * y**2 + 0.8 * z**2), 0.0, 1.0) + 0.05 * np.sin(9 * x) * np.cos(7 * z)


def test_shaded_images_equal_those_of_the_six_lookups(monkeypatch):
    """Axis-aligned, where both stencils are the same differences: the image of the
    fused gradient against the one with the medium's grid frame withheld (six lookups)."""
    data = _blob((23, 17, 29))
    box = T().translate([0.05, -0.1, 0.0]).scale([0.8, 0.6, 0.5])
    fast = _np(mi.render(_scene(box, data)))
    monkeypatch.setattr(classified.ClassifiedMedium, "grid_frame", lambda self, box_to_world: None)
    six = _np(mi.render(_scene(box, data)))
    assert np.abs(six[..., :3] - six[..., :3].mean()).max() > 0.2        # structure, not a flat image
    assert np.abs(fast - six).max() < 2e-4


def test_a_turned_box_is_shaded_close_to_the_axis_aligned_one():
    """The stencil follows the grid's axes, so a scene turned whole (box, camera and
    light) renders the same image; differences along the world axes (the six lookups)
    change with the turn, here by 1.2e-2 at most."""
    data = _blob((21, 19, 15))
    box = T().scale([0.8, 0.6, 0.5])
    a = _np(mi.render(_scene(box, data)))
    b = _np(mi.render(_scene(box, data, turn=T().rotate(unit([1, 1, 0.2]), 40))))
    assert np.abs(a[..., :3] - a[..., :3].mean()).max() > 0.2
    assert np.abs(a - b).max() < 1e-5


def test_the_mni152_scan_is_shaded_as_by_the_six_lookups(monkeypatch):
    """The real MRI (197×233×189, placed by its own affine): the 27-voxel gradient gives
    the image of the six lookups, the grid's axes being the world's there."""
    import os
    path = os.path.join(os.path.dirname(__file__), "..", "scenes", "first_run_mri.xml")
    scene = mi.load_file(path, res="64")
    assert scene.integrator().prepare_scene(scene) is None and scene.integrator()._volumes[0].to_grid is not None
    fast = _np(mi.render(scene))
    monkeypatch.setattr(classified.ClassifiedMedium, "grid_frame", lambda self, box_to_world: None)
    six = _np(mi.render(mi.load_file(path, res="64")))
    assert six[..., :3].max() > 0.5
    assert np.abs(fast - six).max() < 2e-4
